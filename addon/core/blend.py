"""The blended warp: each point's GI from the nodes around it (DESIGN.md, "Warping in the viewer").

The single-node warp (warp.py) takes a fragment's GI from the camera's node, whose texels are
coarse far from it: on the classroom that caps the frame at SSIM 0.79 against Cycles. Here, per
surface point P with normal n:

1. **The nodes around P.** The K nearest capture points (tolerances.NEAREST_NODES) among the
   nodes the viewer holds, each weighted by kernel_weights' (1 - (d / r)^2)^2, r the distance
   to the (K + 1)-th, normalised to sum to 1. DESIGN.md words this step as DDGI's: the eight
   lattice points of level L around P and the node serving each (the deepest with maps on the
   cell's root path), with trilinear weights. On an octree baked where it matters, most
   corners are served by one coarse ancestor, so that blend was often one node; on the
   classroom the nearest nodes give the frame 0.878 / 0.862 against Cycles where the corners
   gave 0.860 / 0.845 (the file's sun / turned; numpy). The lattice stays what the farm is
   asked for and prebakes (lattice_corners, serving_keys); corner_weights is the corners'
   blend, for the benchmarks that compare the two.
2. **Each node's cube at P.** Bilinear taps as in warp.sample_cube, each accepted to the degree
   its stored depth matches P's: whole within warp.depth_tolerance, fading linearly to nothing at
   SOFT_DEPTH_SCALE times it. The cube's acceptance of P is the bilinear weight its accepted taps
   carry (0 .. 1), its GI their renormalised mean.
3. **Blend.** weight = kernel x wrap x acceptance, wrap = ((dot(normalize(c - P), n) + 1) /
   2)^2 + WRAP_FLOOR with c the node's capture point (where it saw from: the side of the surface
   it is on); GI = the weighted mean over the nodes. This is DDGI's structure with a per-texel
   depth test in place of its distance moments. DDGI's floor of 0.2 (DESIGN.md's example) is
   0 here: a node behind P's surface saw the surface's other side, which the depth test accepts
   where a wall is thinner than its tolerance (tolerances.WRAP_FLOOR). A node fading in (the
   viewer's fade, 0 .. 1) counts its distance as distance / fade, so it joins the K nearest
   continuously.
4. **Fallback.** Where the nodes' weights sum to less than FALLBACK_WEIGHT (none accepts P, or
   only nodes that see it from behind or askance): the single-node warp of the paper's ranked
   references, its hole fill and the parent cube (warp.warp), weighted by what the nodes lack
   of FALLBACK_WEIGHT, so that a point goes over to it continuously. Each of its parts and the
   threshold are measured on the three benchmark walks in tests/bench/results/fallback.md.

The paper's equation 1 names a node by (level, i, j, k) packed into one number that collides
across levels; nodes here are octree.py's locational codes, which do not.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from . import octree as oct
from . import warp
from .tolerances import FALLBACK_WEIGHT, NEAREST_NODES, SOFT_DEPTH_SCALE, WRAP_FLOOR

#: Code of the per-pixel "used" map beside warp.py's: GI blended from the nodes around P.
BLENDED = 5

#: kernel_weights' radius over the farthest node's distance where the set holds no more than K
#: nodes (a room of a few nodes): the farthest then weighs (1 - 1 / 1.1^2)^2 = 3% of a node at
#: P. With 2 (a kernel nearly flat over the set) a node behind a 10 cm wall lent its face 4% of
#: its GI, with 1.5 3.2%, with 1.1 under 2% (tests/core/test_blend.py's thin wall, eight
#: nodes).
SMALL_SET_RADIUS = 1.1

#: Points a chunk in nearest_weights (its distances are points x nodes).
_CHUNK = 1 << 15

#: The eight corners of a lattice cell, (8, 3) int64 offsets, x fastest (the shader's order).
CORNER_OFFSETS = np.array([(c & 1, (c >> 1) & 1, (c >> 2) & 1) for c in range(8)], np.int64)


def lattice_corners(tree: oct.Octree, level: int, points):
    """Cells at ``level`` of the eight lattice points around each point, and their trilinear
    weights on the nominal lattice (cell centres).

    points : (m, 3) float64 finite
    Returns (cells (m, 8) int64 node keys of level ``level``, tri (m, 8) float64 summing to 1).
    Along an axis of zero thickness there is one cell and its corners coincide.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = 1 << level
    cell = tree.size / n
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(cell > 0, (p - tree.min) / np.where(cell > 0, cell, 1.0) - 0.5, 0.0)
    base = np.floor(u)
    frac = u - base
    base = base.astype(np.int64)
    idx = np.clip(base[:, None, :] + CORNER_OFFSETS[None], 0, n - 1)       # (m, 8, 3)
    tri = np.prod(np.where(CORNER_OFFSETS[None] == 1, frac[:, None, :], 1 - frac[:, None, :]),
                  axis=2)
    cells = oct.encode_keys(level, idx.reshape(-1, 3)).reshape(-1, 8)
    return cells, tri


def serving_keys(cells, has_maps) -> np.ndarray:
    """The node serving each cell: the deepest node on its root path with maps, 0 for none.

    cells : (...) int64 node keys
    has_maps : callable key -> bool, or a container of keys with maps
    """
    test = has_maps if callable(has_maps) else has_maps.__contains__
    cells = np.asarray(cells, dtype=np.int64)
    found = {}
    for cell in np.unique(cells):
        key = int(cell)
        while key and not test(key):
            key = oct.parent_key(key) if key > 1 else 0
        found[int(cell)] = key
    return np.vectorize(found.__getitem__, otypes=[np.int64])(cells) if cells.size \
        else cells.copy()


def soft_acceptance(stored, z, tol) -> np.ndarray:
    """How far a tap is accepted: 1 within ``tol`` of ``z``, 0 beyond SOFT_DEPTH_SCALE x tol."""
    with np.errstate(invalid="ignore"):
        a = (SOFT_DEPTH_SCALE * tol - np.abs(np.asarray(stored, np.float64) - z)) \
            / ((SOFT_DEPTH_SCALE - 1.0) * tol)
    return np.clip(np.nan_to_num(a, nan=0.0, neginf=0.0), 0.0, 1.0)


def sample_cube_soft(ref: warp.RefCube, points):
    """warp.sample_cube with the depth test made soft (module docstring, step 2).

    points : (m, 3) float64 finite
    Returns (gi (m, 3) float64, acceptance (m,) float64 in 0 .. 1).
    """
    n = ref.resolution
    face, row, col, z, nonzero = warp._locate(ref, points)
    v, u = row - 0.5, col - 0.5
    r0, c0 = np.floor(v), np.floor(u)
    fv, fu = v - r0, u - c0
    r0, c0 = r0.astype(np.int64), c0.astype(np.int64)
    tol = warp.depth_tolerance(z, n)
    total = np.zeros((len(face), 3))
    weight = np.zeros(len(face))
    for dr, dc, w in ((0, 0, (1 - fv) * (1 - fu)), (0, 1, (1 - fv) * fu),
                      (1, 0, fv * (1 - fu)), (1, 1, fv * fu)):
        rr, cc = np.clip(r0 + dr, 0, n - 1), np.clip(c0 + dc, 0, n - 1)
        w = w * soft_acceptance(ref.depth[face, rr, cc], z, tol) * nonzero
        total += w[:, None] * ref.gi[face, rr, cc]
        weight += w
    ok = weight > 0
    total[ok] /= weight[ok, None]
    return total, weight


def wrap_weight(centres, points, normals) -> np.ndarray:
    """The blend's wrap term of nodes at ``centres`` for points with ``normals`` (broadcast,
    (..., 3)); 1 where a normal is not given (zero or NaN)."""
    to = np.asarray(centres, np.float64) - np.asarray(points, np.float64)
    to = to / np.maximum(np.linalg.norm(to, axis=-1, keepdims=True), 1e-12)
    n = np.nan_to_num(np.asarray(normals, np.float64))
    cos = np.sum(to * n, axis=-1)
    w = ((cos + 1.0) * 0.5) ** 2 + WRAP_FLOOR
    return np.where(np.any(n != 0, axis=-1), w, 1.0)


def corner_weights(points, normals, tree: oct.Octree, level: int,
                   cubes: Mapping[int, warp.RefCube]):
    """Per point and lattice corner: the serving node, its blend weight and its GI at the point.

    points : (m, 3) float64 finite; normals : (m, 3) unit normals or None (no wrap term)
    cubes : node key -> RefCube, the nodes with maps (ancestors serve what is not there)
    Returns (keys (m, 8) int64, 0 where no node serves; weights (m, 8) float64; gi (m, 8, 3)).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.zeros_like(p) if normals is None else np.asarray(normals, np.float64).reshape(-1, 3)
    cells, tri = lattice_corners(tree, level, p)
    keys = serving_keys(cells, cubes)
    weights = np.zeros(keys.shape)
    gi = np.zeros(keys.shape + (3,))
    # One sampling per node and point, shared by the corners it serves (vectorised over the
    # points; the loop is over the few nodes the points' corners name).
    for key in np.unique(keys[keys != 0]):
        ref = cubes[int(key)]
        rows = np.flatnonzero(np.any(keys == key, axis=1))
        values, accept = sample_cube_soft(ref, p[rows])
        wrap = wrap_weight(ref.centre, p[rows], normals[rows])
        mine = keys[rows] == key
        weights[rows[:, None], np.arange(8)] += np.where(mine, tri[rows] * (wrap * accept)[:, None], 0)
        gi[rows[:, None], np.arange(8)] = np.where(mine[..., None], values[:, None, :],
                                                    gi[rows[:, None], np.arange(8)])
    return keys, weights, gi


def kernel_weights(distances, k: int = NEAREST_NODES):
    """Step 1's kernel over each point's nodes: which K are nearest and how much each weighs.

    distances : (m, n) float64, each point's distance to each node's capture point (inf: not a
        candidate)
    Returns (order (m, K') int64 column indices nearest first, K' = min(K, n);
    kernel (m, K') float64 summing to 1 over a row, or 0 where no node is a candidate).

    The kernel is (1 - (d / r)^2)^2 with r the distance to the (K + 1)-th nearest node (where
    there are no more than K, SMALL_SET_RADIUS times the farthest's): a node weighs nothing as
    it stops being one of the K nearest, so the GI is continuous as P moves, and its radius
    follows the nodes' own spacing (a leaf's neighbourhood near the camera, a level-1 node's
    across the room). The paper warps each view from one node, and DDGI blends the eight probes
    of a regular grid; an octree's nodes are neither, and the lattice's eight corners were often
    served by one coarse node alone (tolerances.NEAREST_NODES has the figures).
    """
    d = np.asarray(distances, np.float64)
    m, n = d.shape
    kk = min(k, n)
    if n == 0:
        return np.zeros((m, 0), np.int64), np.zeros((m, 0))
    order = np.argsort(d, axis=1, kind="stable")
    near = np.take_along_axis(d, order[:, :kk + 1], axis=1)
    finite = np.isfinite(near[:, :kk])
    far = np.where(finite, near[:, :kk], 0.0).max(axis=1)
    radius = near[:, kk] if n > kk else np.full(m, np.inf)
    radius = np.where(np.isfinite(radius), radius, SMALL_SET_RADIUS * far)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.where(finite, near[:, :kk] / radius[:, None], 1.0)
    kernel = np.where(finite, np.clip(1.0 - q * q, 0.0, 1.0) ** 2, 0.0)
    total = kernel.sum(axis=1, keepdims=True)
    kernel = np.divide(kernel, total, out=np.zeros_like(kernel), where=total > 0)
    return order[:, :kk], kernel


def nearest_weights(points, normals, cubes: Mapping[int, warp.RefCube],
                    k: int = NEAREST_NODES, fades: Mapping[int, float] | None = None):
    """Per point and each of its K nearest nodes: the node, its blend weight and its GI at the
    point (module docstring, steps 1 to 3).

    points : (m, 3) float64 finite; normals : (m, 3) unit normals or None (no wrap term)
    cubes : node key -> RefCube, every node the blend may take (the viewer's resident set)
    fades : node key -> 0 .. 1 for a node entering the set (the viewer fades it in): its
        distance counts as distance / fade, so it joins the K nearest continuously
    Returns (keys (m, K) int64, 0 where none; weights (m, K) float64; gi (m, K, 3)).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.zeros_like(p) if normals is None else np.asarray(normals, np.float64).reshape(-1, 3)
    node_keys = np.array(sorted(cubes), dtype=np.int64)
    keys = np.zeros((len(p), k), np.int64)
    weights = np.zeros((len(p), k))
    gi = np.zeros((len(p), k, 3))
    if not len(node_keys) or not len(p):
        return keys, weights, gi
    centres = np.array([cubes[int(key)].centre for key in node_keys], np.float64)
    fade = np.array([1.0 if fades is None else float(fades.get(int(key), 1.0))
                     for key in node_keys])
    with np.errstate(divide="ignore"):
        scale = np.where(fade > 0, 1.0 / np.clip(fade, 0.0, 1.0), np.inf)
    kk = min(k, len(node_keys))
    order = np.zeros((len(p), kk), np.int64)
    kernel = np.zeros((len(p), kk))
    for at in range(0, len(p), _CHUNK):  # (points x nodes) distances a chunk at a time
        part = slice(at, at + _CHUNK)
        dist = np.linalg.norm(p[part, None, :] - centres[None], axis=-1) * scale[None]
        order[part], kernel[part] = kernel_weights(dist, k)
    keys[:, :kk] = np.where(kernel > 0, node_keys[order], 0)
    # One sampling per node and point (vectorised over the points; the loop is over the nodes).
    for j in np.unique(order[kernel > 0]):
        ref = cubes[int(node_keys[j])]
        rows, slots = np.nonzero((order == j) & (kernel > 0))
        values, accept = sample_cube_soft(ref, p[rows])
        wrap = wrap_weight(ref.centre, p[rows], normals[rows])
        weights[rows, slots] = kernel[rows, slots] * wrap * accept
        gi[rows, slots] = values
    return keys, weights, gi


def blended_warp(positions, normals, cubes: Mapping[int, warp.RefCube], refs=(),
                 fallback: warp.RefCube | None = None, fill: bool = True,
                 fades: Mapping[int, float] | None = None, k: int = NEAREST_NODES):
    """The blended warp of a target view (module docstring).

    Parameters
    ----------
    positions : (H, W, 3) float64, NaN or inf where the pixel sees nothing
    normals : (H, W, 3) float64 unit surface normals, or None (no wrap term)
    cubes : node key -> RefCube, the nodes the blend may take (the viewer's resident set)
    refs, fallback, fill : step 4's fallback (fallback_warp), which fills in where the nodes'
        weights sum to less than FALLBACK_WEIGHT (and stands alone where they sum to 0); fill
        False leaves its hole fill out (bench_fallback)
    fades, k : nearest_weights'

    Returns
    -------
    gi : (H, W, 3) float32
    used : (H, W) int8, BLENDED where the nodes gave the GI, else fallback_warp's codes
    """
    return blend_with_fallback(
        positions, lambda p, nrm: nearest_weights(p, nrm, cubes, k, fades)[1:], normals, refs,
        fallback, fill)


def blend_with_fallback(positions, node_weights, normals=None, refs=(),
                        fallback: warp.RefCube | None = None, fill: bool = True,
                        threshold: float | None = None):
    """Steps 3 and 4 for a target view: the weighted mean of each pixel's nodes, and the
    fallback filling in what their weights lack of ``threshold`` (FALLBACK_WEIGHT by default).

    node_weights : callable (points (m, 3), normals (m, 3) or None) -> (weights (m, c),
        gi (m, c, 3)): which nodes blend and how much each weighs (nearest_weights; the
        benchmarks' lattice blend, corner_weights)
    The rest as blended_warp's. Returns (gi (H, W, 3) float32, used (H, W) int8).
    """
    threshold = FALLBACK_WEIGHT if threshold is None else threshold
    positions = np.asarray(positions, dtype=np.float64)
    shape = positions.shape[:-1]
    p = positions.reshape(-1, 3)
    visible = np.all(np.isfinite(p), axis=1)
    gi = np.zeros((len(p), 3))
    used = np.full(len(p), warp.BACKGROUND, dtype=np.int8)
    rows = np.flatnonzero(visible)
    nrm = None if normals is None else np.asarray(normals, np.float64).reshape(-1, 3)[rows]
    weights, values = node_weights(p[rows], nrm)
    total = weights.sum(axis=1)
    summed = np.einsum("mc,mck->mk", weights, values)
    ok = (total >= threshold) & (total > 0)
    gi[rows[ok]] = summed[ok] / total[ok, None]
    used[rows[ok]] = BLENDED
    short = np.flatnonzero(~ok)
    if len(short):
        # The fallback fills in what the nodes lack of the threshold (step 4), so a point
        # goes over to it continuously; where it finds nothing, the nodes' GI stands alone.
        fb_gi, fb_used = fallback_warp(p[rows[short]], refs, fallback, fill)
        found = fb_used != warp.HOLE
        w = total[short]
        fb_w = np.where(found, threshold - w, 0.0)
        mixed = (summed[short] + fb_w[:, None] * fb_gi) / np.maximum(w + fb_w, 1e-30)[:, None]
        gi[rows[short]] = np.where((w + fb_w > 0)[:, None], mixed, 0.0)
        used[rows[short]] = np.where(found | (w <= 0), fb_used, BLENDED)
    return gi.reshape(shape + (3,)).astype(np.float32), used.reshape(shape)


def fallback_warp(points, refs=(), fallback: warp.RefCube | None = None, fill: bool = True):
    """Step 4's fallback at ``points`` (m, 3): warp.warp of the ranked ``refs``, its hole fill
    and the ``fallback`` cube (the parent) untested. Without ``fill``: the nearest of the refs
    that accepts the point, else the parent untested (the hole fill alone left out).

    Returns (gi (m, 3) float64, used (m,) int8: the rank used, warp.FILLED, warp.FALLBACK or
    warp.HOLE).
    """
    gi, used = warp.warp(points.reshape(-1, 1, 3), refs, fill=fill, fallback=fallback)
    gi, used = gi.reshape(-1, 3).astype(np.float64), used.reshape(-1)
    if not fill and fallback is not None:
        hole = np.flatnonzero(used == warp.HOLE)
        values, ok = warp.sample_cube(fallback, points[hole], depth_test=False)
        gi[hole[ok]] = values[ok]
        used[hole[ok]] = warp.FALLBACK
    return gi, used
