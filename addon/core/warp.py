"""The numpy reference warp: GI cubes warped onto a target view's surface points.

This is the reference the viewer's shaders and the benchmarks are held to (DESIGN.md, "Warping in
the viewer"). For a surface point P and each reference cube, best first:

1. d = P - centre; the face is d's major axis (ties: x before y before z); z = d . forward.
2. Bilinear taps at continuous texel coordinates (cube.py's convention), clamped to the face's
   edge texels (seams are not crossed: a tap beyond the edge reuses the edge texel).
3. A tap is accepted when its stored depth matches z within depth_tolerance(z, N); the GI is the
   bilinear average over accepted taps, renormalised.
4. Of the references that accept P, the one whose capture point is nearest to P gives its GI
   (ties: the better ranked). It sees P's surface at the finest texel footprint and with the
   least parallax; equation 3's ranking judges references by the camera, not by the point
   shaded (measured on the demo walk: GI SSIM 0.930 -> 0.938 at depth 3 against first-accept in
   rank order; tests/bench/results/warp_quality.md). The shader tests a reference only when it
   is nearer than the best accepted so far, so a point costs what it did when the best ranked
   reference is also the nearest.

Points no reference accepts are holes. Hole fill (paper section 4.2, "texture sampling") looks in
square rings of growing radius around the point's texel in the best cube and averages the texels
that pass a looser depth test; then, if a fallback cube (the parent) is given, samples it without
a depth test; what remains is a hole.

The viewer's GI is the blended warp (blend.py: the nodes around each point, blended); this
single-node warp is its fallback where no node around a point sees it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import cube
from .tolerances import DEPTH_REL_TOL, DEPTH_TEXEL_TOL, HOLE_FILL_RADIUS

#: Codes of the per-pixel "used" map beside the reference's rank (0, 1, 2).
FILLED = 3        # filled from texels around the point in the best cube
FALLBACK = 4      # sampled from the fallback (parent) cube without a depth test
HOLE = -1         # nothing could be found
BACKGROUND = -2   # the target pixel sees no surface

#: Hole fill accepts texels whose depth is this many times the normal tolerance away.
HOLE_FILL_TOL_SCALE = 4.0


@dataclass(frozen=True)
class RefCube:
    """One node's cube group.

    centre : (3,) float64, the capture point
    gi : (6, N, N, 3) float, indirect light per face in FACE_NAMES order
    depth : (6, N, N) float, planar depth per face, +inf for background
    """

    centre: np.ndarray
    gi: np.ndarray
    depth: np.ndarray

    @property
    def resolution(self) -> int:
        return int(self.depth.shape[-1])


@dataclass(frozen=True)
class Camera:
    """A pinhole target camera in Blender world space.

    position : (3,) float64
    rotation : (3, 3) world-from-camera; columns are the camera's right, up and backward axes
        (a Blender camera looks down its local -Z)
    fov_x : horizontal field of view in radians
    width, height : image size in pixels
    """

    position: np.ndarray
    rotation: np.ndarray
    fov_x: float
    width: int
    height: int

    @property
    def forward(self) -> np.ndarray:
        return -np.asarray(self.rotation, dtype=np.float64)[:, 2]

    def rays(self) -> np.ndarray:
        """World directions through pixel centres, (H, W, 3), forward component 1 (row 0 top)."""
        t = np.tan(0.5 * self.fov_x)
        x = ((np.arange(self.width) + 0.5) * (2.0 / self.width) - 1.0) * t
        y = (1.0 - (np.arange(self.height) + 0.5) * (2.0 / self.height)) * t * self.height / self.width
        local = np.stack(np.broadcast_arrays(x[None, :], y[:, None], -1.0), axis=-1)
        return local @ np.asarray(self.rotation, dtype=np.float64).T

    def positions_from_depth(self, depth) -> np.ndarray:
        """World positions (H, W, 3) from planar depth (H, W); non-finite depth gives NaN."""
        depth = np.asarray(depth, dtype=np.float64)
        p = self.position + self.rays() * depth[..., None]
        p[~np.isfinite(depth)] = np.nan
        return p


def look_at_rotation(forward, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World-from-camera rotation of a camera looking along ``forward`` with ``up`` roughly up."""
    f = np.asarray(forward, dtype=np.float64)
    f = f / np.linalg.norm(f)
    r = np.cross(f, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(r) < 1e-12:
        r = np.cross(f, (0.0, 1.0, 0.0))
    r /= np.linalg.norm(r)
    return np.stack([r, np.cross(r, f), -f], axis=1)


def depth_tolerance(z, n: int) -> np.ndarray:
    """Largest accepted |stored depth - depth| at planar depth z on an N x N face."""
    z = np.abs(np.asarray(z, dtype=np.float64))
    return DEPTH_REL_TOL * z + DEPTH_TEXEL_TOL * (2.0 * z / n)


def _locate(ref: RefCube, points: np.ndarray):
    """Face, continuous row/col and planar depth of points (m, 3) in one cube."""
    d = points - np.asarray(ref.centre, dtype=np.float64)
    face, y, x = cube.direction_to_face(d)
    nonzero = face >= 0
    # A point exactly at the centre has no direction; give it harmless coordinates, it is
    # rejected through ``nonzero``.
    row, col = cube.face_coords_to_texel(np.where(nonzero, y, 0.0), np.where(nonzero, x, 0.0),
                                         ref.resolution)
    z = np.abs(d[np.arange(len(d)), np.clip(face, 0, 5) // 2])
    return np.clip(face, 0, 5), row, col, z, nonzero


def sample_cube(ref: RefCube, points: np.ndarray, depth_test: bool = True):
    """Depth-tested bilinear GI of one cube at points.

    points : (m, 3) float64 finite
    Returns (gi (m, 3) float64, accepted (m,) bool).
    """
    n = ref.resolution
    face, row, col, z, nonzero = _locate(ref, points)
    v, u = row - 0.5, col - 0.5
    r0, c0 = np.floor(v), np.floor(u)
    fv, fu = v - r0, u - c0
    r0, c0 = r0.astype(np.int64), c0.astype(np.int64)
    tol = depth_tolerance(z, n)
    total = np.zeros((len(points), 3))
    weight = np.zeros(len(points))
    for dr, dc, w in ((0, 0, (1 - fv) * (1 - fu)), (0, 1, (1 - fv) * fu),
                      (1, 0, fv * (1 - fu)), (1, 1, fv * fu)):
        rr, cc = np.clip(r0 + dr, 0, n - 1), np.clip(c0 + dc, 0, n - 1)
        ok = nonzero
        if depth_test:
            with np.errstate(invalid="ignore"):
                ok = ok & (np.abs(ref.depth[face, rr, cc] - z) <= tol)
        w = np.where(ok, w, 0.0)
        total += w[:, None] * ref.gi[face, rr, cc]
        weight += w
    accepted = weight > 0
    total[accepted] /= weight[accepted, None]
    return total, accepted


def fill_from_neighbourhood(ref: RefCube, points: np.ndarray, radius: int = HOLE_FILL_RADIUS):
    """Average GI of texels in the nearest square ring (radius 1 .. ``radius``) that pass a
    depth test HOLE_FILL_TOL_SCALE times looser. Returns (gi (m, 3), found (m,) bool)."""
    n = ref.resolution
    face, row, col, z, nonzero = _locate(ref, points)
    r0 = np.clip(np.floor(row).astype(np.int64), 0, n - 1)
    c0 = np.clip(np.floor(col).astype(np.int64), 0, n - 1)
    tol = HOLE_FILL_TOL_SCALE * depth_tolerance(z, n)
    gi = np.zeros((len(points), 3))
    found = np.zeros(len(points), dtype=bool)
    for rad in range(1, radius + 1):
        total = np.zeros((len(points), 3))
        count = np.zeros(len(points))
        for dr in range(-rad, rad + 1):
            for dc in range(-rad, rad + 1):
                if max(abs(dr), abs(dc)) != rad:
                    continue  # ring only: inner texels were tried at a smaller radius
                rr, cc = r0 + dr, c0 + dc
                inside = (rr >= 0) & (rr < n) & (cc >= 0) & (cc < n) & nonzero
                rr, cc = np.clip(rr, 0, n - 1), np.clip(cc, 0, n - 1)
                with np.errstate(invalid="ignore"):
                    ok = inside & (np.abs(ref.depth[face, rr, cc] - z) <= tol)
                total += np.where(ok[:, None], ref.gi[face, rr, cc], 0.0)
                count += ok
        new = (count > 0) & ~found
        gi[new] = total[new] / count[new, None]
        found |= new
    return gi, found


def warp(positions, refs, fill: bool = True, fallback: RefCube | None = None):
    """Warp ranked reference cubes onto a target view.

    Parameters
    ----------
    positions : (H, W, 3) float64
        World position of the surface each target pixel sees; NaN or inf where it sees nothing.
    refs : sequence of RefCube, best first (see similarity.rank_references), at most 3 used:
        per point the nearest accepting one (module docstring, step 4); hole fill uses the first
    fill : bool
        Fill holes from the best cube's neighbourhood (and the fallback cube).
    fallback : RefCube, optional
        Sampled without a depth test for holes that the neighbourhood does not fill (the parent).

    Returns
    -------
    gi : (H, W, 3) float32, the warped indirect light (0 in holes and background)
    used : (H, W) int8, rank of the reference used, FILLED, FALLBACK, HOLE or BACKGROUND
    """
    positions = np.asarray(positions, dtype=np.float64)
    shape = positions.shape[:-1]
    p = positions.reshape(-1, 3)
    gi = np.zeros((len(p), 3))
    used = np.full(len(p), HOLE, dtype=np.int8)
    visible = np.all(np.isfinite(p), axis=1)
    used[~visible] = BACKGROUND
    pending = np.flatnonzero(visible)
    best = np.full(len(pending), np.inf)
    for rank, ref in enumerate(list(refs)[:3]):
        if not len(pending):
            break
        dist = np.linalg.norm(p[pending] - np.asarray(ref.centre, np.float64), axis=1)
        nearer = np.flatnonzero(dist < best)  # ties stay with the better ranked reference
        values, ok = sample_cube(ref, p[pending[nearer]])
        take = nearer[ok]
        gi[pending[take]] = values[ok]
        used[pending[take]] = rank
        best[take] = dist[take]
    pending = pending[used[pending] == HOLE]
    if fill and len(refs) and len(pending):
        values, ok = fill_from_neighbourhood(refs[0], p[pending])
        gi[pending[ok]] = values[ok]
        used[pending[ok]] = FILLED
        pending = pending[~ok]
    if fill and fallback is not None and len(pending):
        values, ok = sample_cube(fallback, p[pending], depth_test=False)
        gi[pending[ok]] = values[ok]
        used[pending[ok]] = FALLBACK
    return gi.reshape(shape + (3,)).astype(np.float32), used.reshape(shape)
