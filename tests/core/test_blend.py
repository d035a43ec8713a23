"""The blended warp (addon/core/blend.py) on analytic rooms: trimesh ray casts for depth."""

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose, assert_array_equal

from addon.core import blend, cube, warp
from addon.core import octree as oct
from addon.core.tolerances import FALLBACK_WEIGHT, SOFT_DEPTH_SCALE
from support.geometry import cube_depth, first_hits, view_positions

from helpers import room_with_pillar, textured_cube

ROOM_MIN, ROOM_MAX = (-4.0, -3.0, -2.0), (4.0, 3.0, 2.0)  # room_with_pillar's walls


def open_room():
    """The 8 x 6 x 4 m room of room_with_pillar without its pillar (inward faces)."""
    room = trimesh.creation.box(extents=(8, 6, 4))
    room.invert()
    return room


def field(points):
    """A smooth GI over the room's surfaces, (m, 3)."""
    x, y, z = np.asarray(points).T
    g = 1.0 + 0.3 * np.sin(0.7 * x) * np.cos(0.5 * y) + 0.1 * z
    return np.stack([g, 0.8 * g, 0.6 * g], axis=-1)


def field_cube(mesh, centre, n, scale=1.0):
    """A cube whose GI is ``scale`` x field() at the surface each texel sees: nodes that see one
    point alike, up to ``scale`` (a node's own bias, which a seam would show)."""
    centre = np.asarray(centre, float)
    depth = cube_depth(mesh, centre, n)
    gi = np.zeros((6, n, n, 3), np.float32)
    for f in range(6):
        pts = centre + cube.pixel_directions(f, n) * np.where(np.isfinite(depth[f]), depth[f], 0)[..., None]
        gi[f] = scale * field(pts.reshape(-1, 3)).reshape(n, n, 3)
    return warp.RefCube(centre, gi, depth)


def leaf_cubes(mesh, tree, n, seed=0, skip=()):
    """A field cube at every leaf's centre, each with its own scale in 1 .. 1.5."""
    rng = np.random.default_rng(seed)
    keys = [int(k) for k in tree.level_keys(tree.depth) if int(k) not in skip]
    return {k: field_cube(mesh, tree.node_centre(k), n, rng.uniform(1.0, 1.5)) for k in keys}


def test_one_node_is_the_single_node_warp():
    """With one node (the root) every corner is it: the blend is warp.warp's GI where the taps
    are firmly in or out of the depth test, and warp.warp itself where the node rejects P."""
    mesh = room_with_pillar()
    ref = textured_cube(mesh, (0.0, 0.0, 0.0), 32, seed=1)
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 0)
    cam = warp.Camera(np.array([0.0, -1.2, 0.0]), warp.look_at_rotation((1, 0.25, 0)),
                      np.radians(70), 96, 64)
    positions = view_positions(mesh, cam)
    gi, used = blend.blended_warp(positions, None, tree, 0, {1: ref}, refs=[ref], fill=True)
    expected, expected_used = warp.warp(positions, [ref], fill=True)
    seen = np.all(np.isfinite(positions), axis=-1)
    total = np.zeros(seen.shape)
    total[seen] = blend.corner_weights(positions[seen], None, tree, 0, {1: ref})[1].sum(axis=1)
    whole, none = seen & (total >= FALLBACK_WEIGHT), seen & (total == 0)
    single = expected_used == 0
    # The corners' GI alone where they weigh enough; where they weigh nothing, warp.warp's.
    assert (used[whole] == blend.BLENDED).all()
    assert_array_equal(used[none], expected_used[none])
    assert_allclose(gi[none], expected[none], rtol=1e-6)
    # In between warp.warp fills in (its code); all warp.warp accepts, the blend takes.
    between = seen & ~whole & ~none
    assert_array_equal(used[between], expected_used[between])
    assert not (single & none).any()
    # Accepted in the soft band only: the rims of the disocclusion behind the pillar, which
    # warp.warp's hole fill takes from the texels beside them; a quarter of those at most.
    extra = (used == blend.BLENDED) & ~single
    assert (expected_used[extra] == warp.FILLED).all()
    assert extra.sum() <= 0.25 * (expected_used == warp.FILLED).sum()
    # Where it accepts, the blend is the same bilinear GI but where a tap is in the soft band.
    close = np.all(np.isclose(gi, expected, rtol=1e-5), axis=-1)
    assert close[single].mean() > 0.98


def walk_floor(start, end, step):
    """Points along a line on the room's floor, (m, 3), and their normals."""
    count = int(np.ceil(np.linalg.norm(np.subtract(end, start)) / step)) + 1
    t = np.linspace(0.0, 1.0, count)[:, None]
    points = (1 - t) * np.array(start) + t * np.array(end)
    return points, np.tile((0.0, 0.0, 1.0), (count, 1))


def test_no_seams_across_lattice_faces_and_node_boundaries(artifacts):
    """Walking the floor in steps of a texel's footprint across every lattice face and leaf
    boundary of a depth-2 tree whose leaves each have a bias of up to 50%: the blend changes by
    at most 3% a step, where the single-node warp (the leaf holding P) jumps by more than 10%.

    The bound: a step of s moves each corner's trilinear weight by at most s / cell per axis;
    with the nodes' GI within 50% of each other and two axes moving, that is below
    2 x 0.5 x 2 s / cell = 2.5% for s = cell / 40 (the texels' footprint on the floor, 16 px
    faces 1.5 m above it), plus the field's own change, under 0.5% a step."""
    mesh = open_room()
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 2)
    cubes = leaf_cubes(mesh, tree, 16)
    cell = tree.size / 4
    points, normals = walk_floor((-3.7, -2.6, -2.0 + 1e-6), (3.6, 2.7, -2.0 + 1e-6), cell[0] / 40)
    gi, used = blend.blended_warp(points[:, None], normals[:, None], tree, 2, cubes)
    assert (used == blend.BLENDED).all()
    g = gi[:, 0, 1].astype(np.float64)
    step = np.abs(np.diff(g)) / g[:-1]
    assert step.max() < 0.03, f"largest change a step {step.max():.4f}"
    leaves = tree.locate_keys(points)
    single = np.array([warp.warp(p[None, None], [cubes[int(k)]], fill=False)[0][0, 0, 1]
                       for p, k in zip(points, leaves)], np.float64)
    jumps = np.abs(np.diff(single)) / single[:-1]
    assert jumps.max() > 0.10  # the seams the blend removes: the test sees them
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(single, label="the leaf holding P (warp.warp)")
    ax.plot(g, label="blended (blend.blended_warp)")
    ax.set_xlabel("step along the floor")
    ax.set_ylabel("GI (green)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(artifacts / "blend_floor_walk.png")
    plt.close(fig)


def test_a_corner_that_does_not_see_the_point_gets_no_weight():
    """Behind the pillar: a node whose sight of P is blocked gives no weight; the nodes that
    see P share it."""
    mesh = room_with_pillar()
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 2)
    rng = np.random.default_rng(3)
    cubes = {int(k): textured_cube(mesh, tree.node_centre(int(k)), 32, seed=int(k))
             for k in tree.level_keys(2)}
    # Points on the pillar's east face (x = 1.8): the corners west of it (x = 1) see its other
    # side, those east of it (x = 3) see the points.
    points = np.column_stack([np.full(400, 1.8 + 1e-6), rng.uniform(-0.28, 0.28, 400),
                              rng.uniform(-1.5, 1.5, 400)])
    normals = np.tile((1.0, 0.0, 0.0), (400, 1))
    keys, weights, _ = blend.corner_weights(points, normals, tree, 2, cubes)
    centres = np.array([[cubes[int(k)].centre for k in row] for row in keys])
    d = points[:, None] - centres
    hits = first_hits(mesh, centres.reshape(-1, 3), d.reshape(-1, 3)).reshape(d.shape)
    # Blocked well in front of P (by more than the soft depth test's reach, so that no bilinear
    # tap beside a silhouette sees P's surface at its depth).
    hidden = np.linalg.norm(hits - centres, axis=-1) < 0.75 * np.linalg.norm(d, axis=-1)
    assert hidden.sum() > 200 and (~hidden).sum() > 200  # the case has both kinds
    # None, but for a bilinear tap beside a silhouette (a texel's width, as in warp.warp):
    # then a sliver of the point's weight.
    share = weights / weights.sum(axis=1, keepdims=True)
    assert np.mean(weights[hidden] == 0) > 0.98 and share[hidden].max() < 0.01
    assert np.mean(weights[~hidden] > 0) > 0.95


def test_a_skipped_leaf_is_served_by_its_ancestor():
    """A leaf without maps (skipped, or not rendered yet): its corners are the parent's, sampled
    at the parent's capture point; the other corners keep their leaves."""
    mesh = open_room()
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 2)
    skipped = int(oct.encode_key(2, 1, 1, 0))
    parent = oct.parent_key(skipped)
    cubes = leaf_cubes(mesh, tree, 16, skip={skipped})
    cubes[parent] = field_cube(mesh, tree.node_centre(parent) + (0.1, -0.2, 0.3), 16, 2.0)
    lo, hi = tree.node_box(skipped)
    rng = np.random.default_rng(5)
    points = np.column_stack([rng.uniform(lo[0], hi[0], 200), rng.uniform(lo[1], hi[1], 200),
                              np.full(200, -2.0 + 1e-6)])
    cells, _ = blend.lattice_corners(tree, 2, points)
    keys, weights, gi = blend.corner_weights(points, None, tree, 2, cubes)
    assert_array_equal(keys[cells == skipped], parent)
    assert_array_equal(keys[cells != skipped], cells[cells != skipped])
    expected, accept = blend.sample_cube_soft(cubes[parent], points)
    rows, cols = np.nonzero(cells == skipped)
    assert len(rows) > 100
    assert_allclose(gi[rows, cols], expected[rows])
    assert_allclose(weights[rows, cols] > 0, accept[rows] > 0)


def test_moved_capture_points_weigh_by_the_nominal_lattice():
    """Moving a node's capture point off its cell's centre changes where it samples from, never
    its trilinear weight: the corners and weights are the lattice's."""
    mesh = open_room()
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 1)
    nominal = leaf_cubes(mesh, tree, 16)
    moved = {k: field_cube(mesh, c.centre + (0.4, -0.3, 0.2), 16, 1.0) for k, c in nominal.items()}
    rng = np.random.default_rng(7)
    points = np.column_stack([rng.uniform(-3.5, 3.5, 300), rng.uniform(-2.5, 2.5, 300),
                              np.full(300, -2.0 + 1e-6)])
    normals = np.tile((0.0, 0.0, 1.0), (300, 1))
    cells, tri = blend.lattice_corners(tree, 1, points)
    assert_allclose(tri.sum(axis=1), 1.0)
    for cubes in (nominal, moved):
        keys, weights, _ = blend.corner_weights(points, normals, tree, 1, cubes)
        assert_array_equal(keys, cells)
        for c in range(8):
            ref = [cubes[int(k)] for k in keys[:, c]]
            centres = np.array([r.centre for r in ref])
            accept = np.array([blend.sample_cube_soft(r, p[None])[1][0] for r, p in zip(ref, points)])
            expected = tri[:, c] * blend.wrap_weight(centres, points, normals) * accept
            assert_allclose(weights[:, c], expected, atol=1e-12)


def test_the_trilinear_weights_are_the_lattice_cell_centres():
    tree = oct.Octree((0, 0, 0), (4, 4, 2), 1)  # cells 2 x 2 x 1, centres 1 and 3 (z: 0.5, 1.5)
    cells, tri = blend.lattice_corners(tree, 1, np.array([[1.0, 1.0, 0.5], [2.0, 1.5, 1.0],
                                                          [0.2, 3.9, 1.9]]))
    assert_allclose(tri[0], np.eye(8)[0])  # on a centre: that corner alone
    ijk = np.array([oct.decode_key(int(k))[1:] for k in cells[1]])
    assert_array_equal(ijk, blend.CORNER_OFFSETS)
    assert_allclose(tri[1], [0.5 * 0.75 * 0.5, 0.5 * 0.75 * 0.5, 0.5 * 0.25 * 0.5,
                             0.5 * 0.25 * 0.5] * 2)
    # Beyond the outermost centres the corners are clamped onto them (weights still sum to 1).
    assert_allclose(tri[2].sum(), 1.0)
    assert {oct.decode_key(int(k))[1:] for k in cells[2]} == {(0, 1, 1)}


def two_rooms():
    """open_room() parted by a 10 cm wall at x = 0.3 .. 0.4."""
    wall = trimesh.creation.box(extents=(0.1, 6.0, 4.0))
    wall.apply_translation((0.35, 0.0, 0.0))
    return trimesh.util.concatenate([open_room(), wall])


def test_a_node_behind_a_thin_wall_lends_it_almost_nothing():
    """Two rooms of one 8 x 6 x 4 m box share a 10 cm wall (x = 0.3 .. 0.4): the west room's
    nodes hold GI 1, the east room's GI 0. On the wall's east face the west nodes' depth test
    accepts (the wall is thinner than its tolerance there), so only the wrap term keeps their
    light out: with DDGI's floor of 0.2 it let 13% through; ours lets at most 2%."""
    mesh = two_rooms()
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 1)
    cubes = {int(k): field_cube(mesh, tree.node_centre(int(k)), 16,
                                1.0 if tree.node_centre(int(k))[0] < 0 else 0.0)
             for k in tree.level_keys(1)}
    rng = np.random.default_rng(5)
    points = np.column_stack([np.full(200, 0.4 + 1e-6), rng.uniform(-2.0, 2.0, 200),
                              rng.uniform(-1.5, 1.5, 200)])
    normals = np.tile((1.0, 0.0, 0.0), (200, 1))
    lit = field(points)[:, 1]
    blind, _ = blend.blended_warp(points[:, None], None, tree, 1, cubes)
    assert (blind[:, 0, 1] / lit).mean() > 0.3  # without normals the west nodes are let in
    gi, used = blend.blended_warp(points[:, None], normals[:, None], tree, 1, cubes)
    assert (used == blend.BLENDED).all()
    assert (gi[:, 0, 1] / lit).max() < 0.02


def test_the_fallback_fills_in_where_the_corners_weigh_little():
    """The only node (the root, its capture point moved east of the wall) sees the wall's west
    face from behind: its depth test accepts, its wrap term gives it a weight near 0. The
    paper's reference in the west room then gives the GI, not that node (the east room's 0)."""
    mesh = two_rooms()
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 0)
    behind = field_cube(mesh, (2.0, 0.5, 0.3), 16, 0.0)
    seeing = field_cube(mesh, (-2.0, 0.0, 0.0), 16, 1.0)
    rng = np.random.default_rng(6)
    points = np.column_stack([np.full(100, 0.3 - 1e-6), rng.uniform(-1.0, 1.0, 100),
                              rng.uniform(-1.0, 1.0, 100)])
    normals = np.tile((-1.0, 0.0, 0.0), (100, 1))
    _, weights, _ = blend.corner_weights(points, normals, tree, 0, {1: behind})
    total = weights.sum(axis=1)
    assert (total > 0).all() and (total < 0.2 * FALLBACK_WEIGHT).all()
    gi, used = blend.blended_warp(points[:, None], normals[:, None], tree, 0, {1: behind},
                                  refs=[seeing], fill=False)
    assert (used == 0).all()  # the reference's code
    ratio = gi[:, 0, 1] / field(points)[:, 1]
    assert_allclose(ratio, 1.0 - total / FALLBACK_WEIGHT, rtol=2e-3)  # bilinear texels


def test_soft_acceptance_fades_across_the_tolerance():
    tol = np.array(0.1)
    a = blend.soft_acceptance(np.array([1.0, 1.1, 1.15, 1.0 + SOFT_DEPTH_SCALE * 0.1, np.inf]),
                              1.0, tol)
    assert_allclose(a, [1.0, 1.0, 0.5, 0.0, 0.0], atol=1e-9)


def test_where_no_corner_accepts_the_paper_references_answer():
    """A point no corner sees (the only node is behind a wall to it) falls back to warp.warp of
    the references given, with its codes."""
    mesh = room_with_pillar()
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 0)
    blind = textured_cube(mesh, (3.0, 0.0, 0.0), 64, seed=1)   # east of the pillar
    seeing = textured_cube(mesh, (-2.0, 0.0, 0.0), 16, seed=2)
    p = np.array([[[0.5, 0.0, 0.0]]])  # on the pillar's west face: hidden from the blind node
    p[0, 0, 0] = 1.2 - 1e-6
    gi, used = blend.blended_warp(p, None, tree, 0, {1: blind}, refs=[seeing], fill=False)
    expected, expected_used = warp.warp(p, [seeing], fill=False)
    assert used[0, 0] == 0 == expected_used[0, 0]
    assert_allclose(gi, expected)


@pytest.mark.parametrize("level", [0, 1, 3])
def test_serving_walks_up_to_the_deepest_node_with_maps(level):
    tree = oct.Octree((0, 0, 0), (1, 1, 1), 3)
    cell = int(tree.locate_keys(np.array([[0.3, 0.6, 0.2]]), level)[0])
    path = oct.path_keys(cell)
    for have in range(len(path)):
        got = blend.serving_keys(np.array([cell]), set(path[:have + 1]))
        assert got[0] == path[have]
    assert blend.serving_keys(np.array([cell]), set())[0] == 0


def test_the_prebake_completes_the_scene_cameras_first_frame():
    """Prebaked with the camera's rings, every lattice corner of the camera's first frame is
    served by a node of the level it asks for: the finest ring's cells by their own leaves,
    the rest by the coarser rings' nodes (neighbourhood.around), never by a fallback."""
    from addon.core import neighbourhood, planning
    tree = oct.Octree((-4.6, -6.1, -0.05), (4.6, 6.1, 3.15), 3)  # the classroom's bounds box
    camera = np.array([3.4, -5.2, 1.3])
    baked = set(planning.plan_prebake(tree, 1, [camera]))
    plain = set(planning.plan_prebake(tree, 1, [camera], rings=False))
    assert plain < baked and len(baked) < 8 ** 3 // 4  # a neighbourhood, not the tree
    rings = neighbourhood.around(tree, camera, 3)
    assert {int(k) for r in rings for k in r} <= baked
    # Points the camera sees near it (within the finest ring's radius, less a cell) have all
    # eight corners served by leaves.
    rng = np.random.default_rng(0)
    near = camera + rng.uniform(-1.0, 1.0, (500, 3)) * [1.2, 1.2, 0.6]
    near = near[np.all((near > tree.min) & (near < tree.min + tree.size), axis=1)]
    cells, _ = blend.lattice_corners(tree, 3, near)
    keys = blend.serving_keys(cells, baked)
    assert np.mean(keys == cells) > 0.95
    assert np.all(keys > 0)
