"""Bake planning: which nodes to prebake, and which capture points are inside solid geometry."""

from __future__ import annotations

import numpy as np

from . import neighbourhood
from . import octree as oct
from .tolerances import VALIDITY_RAYS


def plan_prebake(tree: oct.Octree, levels: int, start_points=(), rings: bool = True) -> list[int]:
    """Keys to prebake, coarse to fine: every node of levels 0 .. ``levels``, and the path from
    the root to the leaf of each start point (the paper prebakes the start leaf and its parent;
    we take the whole path so the viewer never starts without a map).

    ``rings``: also the cells around each start point that the blended warp's first frame
    there needs (neighbourhood.around at the leaf level, with their root paths): the scene
    camera's first frame is then complete as the farm's batch would make it, each lattice
    corner served by the ring of its distance (a far corner by a coarser node, by design; an
    adaptive bake leaves them to its split test). Not every corner at the leaf level: on the
    classroom that would take 442 nodes where the rings take 100, for 0.839 against 0.827
    (tests/bench/results/classroom_gi.md, "More of the tree").

    Start points outside the bounds are ignored (a scene camera may stand outside the tree).
    """
    levels = min(int(levels), tree.depth)
    if levels < 0:
        raise ValueError("levels must be >= 0")
    keys = set()
    for level in range(levels + 1):
        keys.update(int(k) for k in tree.level_keys(level))
    pts = np.asarray(start_points, dtype=np.float64).reshape(-1, 3)
    for p, leaf in zip(pts, tree.locate_keys(pts) if len(pts) else []):
        if not leaf:
            continue
        keys.update(oct.path_keys(int(leaf)))
        if rings:
            for ring in neighbourhood.around(tree, p, tree.depth):
                for cell in ring.tolist():
                    keys.update(oct.path_keys(cell))
    return sorted(keys, key=lambda k: (oct.key_level(k), k))


def sphere_directions(n: int = VALIDITY_RAYS) -> np.ndarray:
    """``n`` unit directions spread evenly over the sphere (Fibonacci lattice), (n, 3) float64."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
