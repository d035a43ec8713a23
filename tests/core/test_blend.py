"""The blended warp (addon/core/blend.py) on analytic rooms: trimesh ray casts for depth."""

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose, assert_array_equal

from addon.core import blend, cube, warp
from addon.core import octree as oct
from addon.core.tolerances import FALLBACK_WEIGHT, NEAREST_NODES, SOFT_DEPTH_SCALE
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
    """With one node (the root) the blend is warp.warp's GI where the taps are firmly in or out
    of the depth test, and warp.warp itself where the node rejects P."""
    mesh = room_with_pillar()
    ref = textured_cube(mesh, (0.0, 0.0, 0.0), 32, seed=1)
    cam = warp.Camera(np.array([0.0, -1.2, 0.0]), warp.look_at_rotation((1, 0.25, 0)),
                      np.radians(70), 96, 64)
    positions = view_positions(mesh, cam)
    gi, used = blend.blended_warp(positions, None, {1: ref}, refs=[ref], fill=True)
    expected, expected_used = warp.warp(positions, [ref], fill=True)
    seen = np.all(np.isfinite(positions), axis=-1)
    total = np.zeros(seen.shape)
    total[seen] = blend.nearest_weights(positions[seen], None, {1: ref})[1].sum(axis=1)
    whole, none = seen & (total >= FALLBACK_WEIGHT), seen & (total == 0)
    single = expected_used == 0
    # The node's GI alone where it weighs enough; where they weigh nothing, warp.warp's.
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
    """Walking the floor in steps of a texel's footprint across every leaf boundary of a
    depth-2 tree whose leaves each have a bias of up to 50%, and past every point where one of
    the K nearest nodes gives way to another: the blend changes by at most 3% a step, where the
    single-node warp (the leaf holding P) jumps by more than 10%.

    The bound: a node leaves the K nearest where its kernel weight is 0, and a step of s moves
    q = d / r by at most s (1 + q) / r <= 2 s / r, so a kernel weight (1 - q^2)^2, whose slope is
    at most 1.54, by at most 3.1 s / r. With r at least the leaves' spacing (the 13th nearest of
    a lattice of leaves is further than one cell) and s = cell / 40 (the texels' footprint on
    the floor, 16 px faces 1.5 m above it), the weights, normalised, move by a few percent of
    their sum at most, and the nodes' GI is within 50% of each other: under 2.5% a step, plus
    the field's own change, under 0.5%."""
    mesh = open_room()
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 2)
    cubes = leaf_cubes(mesh, tree, 16)
    cell = tree.size / 4
    points, normals = walk_floor((-3.7, -2.6, -2.0 + 1e-6), (3.6, 2.7, -2.0 + 1e-6), cell[0] / 40)
    gi, used = blend.blended_warp(points[:, None], normals[:, None], cubes)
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


def test_a_node_that_does_not_see_the_point_gets_no_weight():
    """Behind the pillar: a node whose sight of P is blocked gives no weight; the nodes that
    see P share it."""
    mesh = room_with_pillar()
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 2)
    rng = np.random.default_rng(3)
    cubes = {int(k): textured_cube(mesh, tree.node_centre(int(k)), 32, seed=int(k))
             for k in tree.level_keys(2)}
    # Points on the pillar's east face (x = 1.8): the nodes west of it (x = 1) see its other
    # side, those east of it (x = 3) see the points.
    points = np.column_stack([np.full(400, 1.8 + 1e-6), rng.uniform(-0.28, 0.28, 400),
                              rng.uniform(-1.5, 1.5, 400)])
    normals = np.tile((1.0, 0.0, 0.0), (400, 1))
    keys, weights, _ = blend.nearest_weights(points, normals, cubes)
    assert (keys > 0).all()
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


def test_the_nearest_nodes_weigh_by_the_kernel_at_their_capture_points():
    """The K nearest capture points, wherever a node's was moved (off geometry), and a missing
    leaf's ancestor among them: weight = kernel x wrap x acceptance, the kernel (1 - (d / r)^2)^2
    with r the (K + 1)-th distance, normalised; checked against a loop over the nodes."""
    mesh = open_room()
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 2)
    skipped = int(oct.encode_key(2, 1, 1, 0))
    cubes = leaf_cubes(mesh, tree, 16, skip={skipped})
    rng = np.random.default_rng(7)
    for key in list(cubes)[::5]:  # every fifth capture point moved
        cubes[key] = field_cube(mesh, cubes[key].centre + rng.uniform(-0.4, 0.4, 3), 16)
    parent = oct.parent_key(skipped)
    cubes[parent] = field_cube(mesh, tree.node_centre(parent) + (0.1, -0.2, 0.3), 16, 2.0)
    points = np.column_stack([rng.uniform(-3.5, 3.5, 300), rng.uniform(-2.5, 2.5, 300),
                              np.full(300, -2.0 + 1e-6)])
    normals = np.tile((0.0, 0.0, 1.0), (300, 1))
    keys, weights, gi = blend.nearest_weights(points, normals, cubes)
    k = NEAREST_NODES
    assert keys.shape == (300, k)
    ordered = sorted(cubes)
    centres = np.array([cubes[key].centre for key in ordered])
    assert parent in keys  # the ancestor is a node like any other
    for i, p in enumerate(points[:40]):
        d = np.linalg.norm(centres - p, axis=1)
        near = np.argsort(d)
        assert set(keys[i]) == {ordered[j] for j in near[:k]}
        r = d[near[k]]
        kernel = {ordered[j]: (1 - (d[j] / r) ** 2) ** 2 for j in near[:k]}
        total = sum(kernel.values())
        for c, key in enumerate(keys[i]):
            ref = cubes[int(key)]
            value, accept = blend.sample_cube_soft(ref, p[None])
            wrap = blend.wrap_weight(ref.centre, p[None], normals[i][None])
            assert_allclose(weights[i, c], kernel[int(key)] / total * wrap[0] * accept[0],
                            rtol=1e-9, atol=1e-12)
            assert_allclose(gi[i, c], value[0])


def test_the_kernel_is_continuous_and_sums_to_one():
    """kernel_weights: a node weighs nothing where it stops being one of the K nearest, the
    weights sum to 1, and with no more than K nodes the radius is SMALL_SET_RADIUS x the
    farthest."""
    rng = np.random.default_rng(2)
    centres = rng.uniform(-1, 1, (20, 3))
    path = np.linspace((-1.0, -1.0, 0.0), (1.0, 1.0, 0.0), 4001)
    d = np.linalg.norm(path[:, None] - centres[None], axis=-1)
    order, kernel = blend.kernel_weights(d, 4)
    assert_allclose(kernel.sum(axis=1), 1.0)
    dense = np.zeros((len(path), 20))
    np.put_along_axis(dense, order, kernel, axis=1)
    assert np.abs(np.diff(dense, axis=0)).max() < 0.02  # no jump where the nearest four change
    assert (np.diff(order[:, 0]) != 0).any()  # and they do change along the path
    few_order, few = blend.kernel_weights(d[:, :3], 4)
    assert few_order.shape == (len(path), 3)
    far = d[:, :3].max(axis=1, keepdims=True)
    q = np.take_along_axis(d[:, :3], few_order, 1) / (blend.SMALL_SET_RADIUS * far)
    expect = (1 - q ** 2) ** 2
    assert_allclose(few, expect / expect.sum(axis=1, keepdims=True))
    _, none = blend.kernel_weights(np.full((2, 3), np.inf), 4)
    assert (none == 0).all()


def test_a_node_fading_in_joins_the_blend_continuously():
    """A node entering the set (the viewer fades it in) counts its distance as distance / fade:
    at fade 0 the blend is as without it, at 1 as with it, and in between it moves smoothly."""
    mesh = open_room()
    tree = oct.Octree(ROOM_MIN, ROOM_MAX, 2)
    cubes = leaf_cubes(mesh, tree, 16)
    newcomer = int(oct.encode_key(2, 1, 1, 0))
    others = {k: c for k, c in cubes.items() if k != newcomer}
    lo, hi = tree.node_box(newcomer)
    rng = np.random.default_rng(4)
    points = np.column_stack([rng.uniform(lo[0], hi[0], 100), rng.uniform(lo[1], hi[1], 100),
                              np.full(100, -2.0 + 1e-6)])[:, None]
    normals = np.tile((0.0, 0.0, 1.0), (100, 1, 1))
    without, _ = blend.blended_warp(points, normals, others)
    with_it, _ = blend.blended_warp(points, normals, cubes)
    assert np.abs(with_it - without).max() > 0.05  # the newcomer matters here
    fades = np.linspace(0.0, 1.0, 201)
    steps = [blend.blended_warp(points, normals, cubes, fades={newcomer: f})[0] for f in fades]
    assert_allclose(steps[0], without, rtol=1e-6)
    assert_allclose(steps[-1], with_it, rtol=1e-6)
    change = np.abs(np.diff(np.array(steps), axis=0)).max()
    assert change < 0.05 * np.abs(with_it - without).max()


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
    blind, _ = blend.blended_warp(points[:, None], None, cubes)
    assert (blind[:, 0, 1] / lit).mean() > 0.3  # without normals the west nodes are let in
    gi, used = blend.blended_warp(points[:, None], normals[:, None], cubes)
    assert (used == blend.BLENDED).all()
    assert (gi[:, 0, 1] / lit).max() < 0.02


def test_the_fallback_fills_in_where_the_nodes_weigh_little():
    """The only node (the root, its capture point moved east of the wall) sees the wall's west
    face from behind: its depth test accepts, its wrap term gives it a weight near 0. The
    paper's reference in the west room then gives the GI, not that node (the east room's 0)."""
    mesh = two_rooms()
    behind = field_cube(mesh, (2.0, 0.5, 0.3), 16, 0.0)
    seeing = field_cube(mesh, (-2.0, 0.0, 0.0), 16, 1.0)
    rng = np.random.default_rng(6)
    points = np.column_stack([np.full(100, 0.3 - 1e-6), rng.uniform(-1.0, 1.0, 100),
                              rng.uniform(-1.0, 1.0, 100)])
    normals = np.tile((-1.0, 0.0, 0.0), (100, 1))
    _, weights, _ = blend.nearest_weights(points, normals, {1: behind})
    total = weights.sum(axis=1)
    assert (total > 0).all() and (total < FALLBACK_WEIGHT).all()
    gi, used = blend.blended_warp(points[:, None], normals[:, None], {1: behind},
                                  refs=[seeing], fill=False)
    assert (used == 0).all()  # the reference's code
    ratio = gi[:, 0, 1] / field(points)[:, 1]
    assert_allclose(ratio, 1.0 - total / FALLBACK_WEIGHT, rtol=2e-3)  # bilinear texels


def test_soft_acceptance_fades_across_the_tolerance():
    tol = np.array(0.1)
    a = blend.soft_acceptance(np.array([1.0, 1.1, 1.15, 1.0 + SOFT_DEPTH_SCALE * 0.1, np.inf]),
                              1.0, tol)
    assert_allclose(a, [1.0, 1.0, 0.5, 0.0, 0.0], atol=1e-9)


def test_where_no_node_accepts_the_paper_references_answer():
    """A point no node sees (the only node is behind a wall to it) falls back to warp.warp of
    the references given, with its codes."""
    mesh = room_with_pillar()
    blind = textured_cube(mesh, (3.0, 0.0, 0.0), 64, seed=1)   # east of the pillar
    seeing = textured_cube(mesh, (-2.0, 0.0, 0.0), 16, seed=2)
    p = np.array([[[0.5, 0.0, 0.0]]])  # on the pillar's west face: hidden from the blind node
    p[0, 0, 0] = 1.2 - 1e-6
    gi, used = blend.blended_warp(p, None, {1: blind}, refs=[seeing], fill=False)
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
