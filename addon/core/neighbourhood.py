"""The cells around a camera whose nodes the blended warp needs (DESIGN.md, "Farm request flow").

The viewer blends, per fragment, the nodes serving the eight level-L lattice corners around it
(blend.py), so it needs the serving node of every level-L cell near what it sees. One batch asks
for them as a clipmap: the level-L cells whose centres lie within AROUND_CELLS cell diagonals of
the camera, then the level L - 1 cells within twice that radius, and so on up to the root, so
that far surfaces are served by coarser nodes (a level-L cell beyond the finest ring takes the
answer for its nearest answered ancestor) and each ring holds about the same number of cells.
The farm answers it (farm/maptree.py, MapTree.around), and the bake prebakes the scene
camera's rings so that its first frame is complete (planning.py).
"""

from __future__ import annotations

import numpy as np

from . import octree as oct

#: Radius of the finest ring, in level-L cell diagonals. Within NEAR_NODE_SIZES (maptree.py) a
#: queued node stays wanted while its visitor is near.
AROUND_CELLS = 1.5

#: At most this many cells a ring, the nearest first (a flat, wide bounds box at a deep level).
MAX_RING_CELLS = 512


def ring(tree: oct.Octree, position, level: int, radius: float) -> np.ndarray:
    """Keys of the level-``level`` cells whose centres are within ``radius`` of ``position``,
    nearest first, at most MAX_RING_CELLS; (n,) int64."""
    p = np.asarray(position, dtype=np.float64).reshape(3)
    n = 1 << level
    cell = tree.size / n
    # The index box around the sphere, then the exact test on the centres.
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.where(cell > 0, np.floor((p - radius - tree.min) / np.where(cell > 0, cell, 1)), 0)
        hi = np.where(cell > 0, np.floor((p + radius - tree.min) / np.where(cell > 0, cell, 1)), 0)
    lo = np.clip(lo, 0, n - 1).astype(np.int64)
    hi = np.clip(hi, 0, n - 1).astype(np.int64)
    axes = [np.arange(lo[a], hi[a] + 1) for a in range(3)]
    ijk = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    centres = tree.min + (ijk + 0.5) * cell
    dist = np.linalg.norm(centres - p, axis=1)
    keep = dist <= radius
    # The cell holding the camera is always in, whatever the radius.
    here = tree.locate(p.reshape(1, 3), level)[0]
    if here[0] != oct.OUTSIDE:
        keep |= np.all(ijk == here, axis=1)
    ijk, dist = ijk[keep], dist[keep]
    order = np.argsort(dist, kind="stable")[:MAX_RING_CELLS]
    return oct.encode_keys(level, ijk[order])


def around(tree: oct.Octree, position, level: int, cells: float = AROUND_CELLS) -> list[np.ndarray]:
    """The clipmap of rings (module docstring): [keys of level ``level``, of level - 1, ..., of
    the root], the radius doubling a level."""
    level = max(0, min(int(level), tree.depth))
    diag = float(np.linalg.norm(tree.size)) / (1 << level)
    return [ring(tree, position, lv, cells * diag * 2.0 ** (level - lv))
            for lv in range(level, -1, -1)]
