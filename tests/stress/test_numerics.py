"""Numerical stress: node boundaries at every level in float64 and float32, degenerate and
extreme bounds, cube edges and corners, cameras on cube centres and face planes, large depth
ranges, bad values in maps, keys at the deepest level."""

import subprocess

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from addon.core import cube, octree as oct, warp
from addon.core.exr import CubeMaps, read_cube_exr, write_cube_exr
from addon.core.tolerances import MAX_LEVEL
from farm import encoding

from support import transport
from helpers import ROOT

TREE = oct.Octree((-1.0, -2.0, 0.0), (3.0, 2.0, 1.0), 10)


def boundary_points(tree, level, dtype):
    """Every boundary of ``level`` on each axis, exactly and one ulp either side, in dtype."""
    idx = np.arange((1 << level) + 1)
    pts = []
    for axis in range(3):
        b = tree.boundary(level, np.repeat(idx[:, None], 3, axis=1))[:, axis].astype(dtype)
        for q in (b, np.nextafter(b, dtype(-np.inf)), np.nextafter(b, dtype(np.inf))):
            p = np.tile(np.asarray(tree.node_centre(1), dtype), (len(q), 1))
            p[:, axis] = q
            pts.append(p)
    return np.concatenate(pts).astype(np.float64)


def in_box(tree, key, p):
    lo, hi = tree.node_box(key)
    top = np.array(tree.bounds_max)
    return bool(np.all(lo <= p) and np.all((p < hi) | ((p == hi) & (hi == top))))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("level", range(1, 11))
def test_boundary_points_fall_in_exactly_the_cell_whose_box_holds_them(level, dtype):
    pts = boundary_points(TREE, level, dtype)
    keys = TREE.locate_keys(pts, level)
    inside = np.all((pts >= TREE.min) & (pts <= np.array(TREE.bounds_max)), axis=1)
    assert_array_equal(keys == 0, ~inside)
    for p, k in zip(pts[inside][::7], keys[inside][::7]):
        assert in_box(TREE, int(k), p)
        neighbours = [n for n in oct.neighbour_keys(int(k)) if in_box(TREE, n, p)]
        assert neighbours == [], "a point is in two cells"


def test_float32_viewer_positions_stay_within_the_hysteresis_band():
    """A float32 position (the viewer) may land in the cell next to the float64 one (the farm),
    but never farther from the farm's cell than the viewer's hysteresis band (2% of a node)."""
    from_js = (ROOT / "viewer" / "src" / "gi" / "client.js").read_text()
    hysteresis = float(from_js.split("export const HYSTERESIS = ")[1].split(";")[0])
    for level in (4, 7, 10):
        pts = boundary_points(TREE, level, np.float64)
        f32 = pts.astype(np.float32).astype(np.float64)
        k64, k32 = TREE.locate_keys(pts, level), TREE.locate_keys(f32, level)
        for p32, a, b in zip(f32, k64, k32):
            if a and b and a != b:
                lo, hi = TREE.node_box(int(a))
                margin = hysteresis * (hi - lo).max()
                assert np.all(p32 >= lo - margin) and np.all(p32 <= hi + margin)


def test_js_and_python_locate_agree_on_boundaries(tmp_path):
    level = 10
    pts = boundary_points(TREE, level, np.float64)[::5]
    expected = TREE.locate_keys(pts, level).tolist()
    script = tmp_path / "locate.mjs"
    script.write_text(
        f"import {{ Octree }} from '{(ROOT / 'viewer/src/core/octree.js').as_uri()}';\n"
        f"const t = new Octree({list(TREE.bounds_min)}, {list(TREE.bounds_max)}, {level});\n"
        f"const pts = {pts.tolist()};\n"
        "console.log(JSON.stringify(pts.map((p) => t.locateKey(p))));\n")
    out = subprocess.run(["node", str(script)], capture_output=True, text=True, check=True)
    assert [int(k) for k in out.stdout.strip()[1:-1].split(",")] == expected


@pytest.mark.parametrize("lo, hi", [
    ((0.0, 0.0, 5.0), (1.0, 1.0, 5.0)),          # zero thickness on one axis
    ((0.0, 0.0, 0.0), (1e-4, 2e-4, 1e-4)),       # tiny
    ((-5e4, -5e4, 0.0), (5e4, 5e4, 1e5)),        # huge
    ((1e6, 1e6, 1e6), (1e6 + 10, 1e6 + 7, 1e6 + 3)),  # far from the origin
])
def test_extreme_bounds_locate_consistently(lo, hi):
    tree = oct.Octree(lo, hi, 8)
    rng = np.random.default_rng(3)
    pts = rng.uniform(lo, hi, size=(2000, 3))
    pts[:10] = hi
    pts[10:20] = lo
    keys = tree.locate_keys(pts)
    assert np.all(keys > 0)
    for p, k in zip(pts[::50], keys[::50]):
        assert in_box(tree, int(k), p)
        assert tree.locate_point_key(p) == int(k)


def test_keys_round_trip_at_the_deepest_level():
    n = 1 << MAX_LEVEL
    rng = np.random.default_rng(4)
    ijk = rng.integers(0, n, size=(1000, 3))
    ijk[0], ijk[1] = (0, 0, 0), (n - 1, n - 1, n - 1)
    keys = oct.encode_keys(MAX_LEVEL, ijk)
    assert keys.max() < 2 ** 53  # exact in a JavaScript Number
    for k, (i, j, kk) in zip(keys[:100], ijk[:100]):
        assert oct.decode_key(int(k)) == (MAX_LEVEL, i, j, kk)
        assert oct.path_keys(int(k))[-1] == int(k) and len(oct.path_keys(int(k))) == MAX_LEVEL + 1


def test_directions_on_cube_edges_and_corners_pick_the_first_axis():
    edges = np.array([[1, 1, 0], [1, 0, 1], [0, 1, 1], [-1, -1, -1], [1, -1, 0], [0, -1, -1]],
                     dtype=np.float64)
    face, row, col = cube.direction_to_texel(edges, 8)
    assert face.tolist() == [0, 0, 2, 1, 0, 3]
    assert np.all((row >= 0) & (row <= 8) & (col >= 0) & (col <= 8))
    back = cube.texel_to_direction(face, row, col, 8)
    assert_allclose(back / np.linalg.norm(back, axis=1)[:, None],
                    edges / np.linalg.norm(edges, axis=1)[:, None], atol=1e-12)


def flat_room_cube(centre, n=16, z_far=1e3):
    """A cube seeing walls at planar depth 1 (and one face at z_far), GI = face index + 1."""
    gi = np.repeat(np.arange(1, 7, dtype=np.float32)[:, None, None, None], n, 1)
    gi = np.broadcast_to(gi, (6, n, n, 1)).repeat(3, axis=-1).copy()
    depth = np.ones((6, n, n), np.float32)
    depth[0] = z_far
    return warp.RefCube(np.asarray(centre, float), gi, depth)


def test_points_at_the_cube_centre_or_on_a_face_plane_do_not_break_the_warp():
    ref = flat_room_cube((0.0, 0.0, 0.0))
    pts = np.array([[[0.0, 0.0, 0.0],      # exactly at the centre: no direction
                     [0.0, 1.0, 0.0],      # on the +Y face's axis
                     [1.0, 1.0, 0.5],      # on the plane between +X and +Y
                     [-1.0, 0.0, 0.0]]])   # behind a +X camera, seen by -X
    gi, used = warp.warp(pts, [ref])
    assert np.all(np.isfinite(gi))
    assert used[0, 0] == warp.HOLE
    assert used[0, 1] == 0 and gi[0, 1, 0] == 3.0   # +Y is face 2, GI 3
    assert used[0, 3] == 0 and gi[0, 3, 0] == 2.0   # -X is face 1, GI 2


@pytest.mark.parametrize("z", [1e-3, 1.0, 1e3])
def test_depth_test_holds_over_a_near_far_ratio_of_1e6(z):
    n = 32
    ref = flat_room_cube((0.0, 0.0, 0.0), n=n, z_far=z)
    p = np.array([[[z, 0.1 * z, -0.2 * z]]])
    gi, used = warp.warp(p, [ref], fill=False)
    assert used[0, 0] == 0 and gi[0, 0, 0] == 1.0
    off = p * (1 + 3 * warp.depth_tolerance(1.0, n))  # beyond the tolerance: rejected
    _, used_off = warp.warp(off, [ref], fill=False)
    assert used_off[0, 0] == warp.HOLE


def test_bad_values_in_maps_are_sanitised_counted_and_never_served(tmp_path):
    n = 8
    gi = np.ones((6, n, n, 3), np.float32)
    gi[0, 0, 0] = (np.nan, np.inf, -np.inf)
    gi[1, 1, 1] = (-3.0, 7e4, 1e30)
    depth = np.ones((6, n, n), np.float32)
    depth[2, 2, 2], depth[3, 3, 3] = np.nan, -1.0
    report = write_cube_exr(tmp_path / "m.exr", CubeMaps(gi, depth))
    assert (report.nan, report.infinite, report.negative, report.above_half) == (1, 2, 1, 2)
    maps = read_cube_exr(tmp_path / "m.exr")
    assert np.all(np.isfinite(maps.gi)) and maps.gi.min() >= 0
    assert maps.depth[2, 2, 2] == np.inf and maps.depth[3, 3, 3] == np.inf
    for name in encoding.ENCODINGS:
        back = transport.decode(encoding.encode(maps, name), name)
        assert np.all(np.isfinite(back.gi)) and back.gi.min() >= 0
