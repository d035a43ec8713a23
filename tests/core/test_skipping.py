"""Skipping decisions from cheap evidence: capture candidates, ray statistics, probe differences."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from addon.core import skipping, warp
from addon.core.tolerances import MIN_SURFACE_DISTANCE

N = 16


def room_cube(centre, half=2.0, n=N):
    """Depth of a cube at ``centre`` inside the axis-aligned room [-half, half]^3 and a GI that
    varies with the wall point seen (so parallax matters)."""
    centre = np.asarray(centre, np.float64)
    from addon.core import cube
    depth = np.zeros((6, n, n))
    gi = np.zeros((6, n, n, 3))
    for f in range(6):
        d = cube.pixel_directions(f, n)  # forward component 1: the ray parameter is planar depth
        with np.errstate(divide="ignore"):
            t = np.where(d > 0, (half - centre) / d, np.where(d < 0, (-half - centre) / d, np.inf))
        depth[f] = t.min(axis=-1)  # the nearest wall along the ray
        p = centre + d * depth[f][..., None]
        gi[f] = 0.5 + 0.4 * np.sin(p[..., :1] * 2.0 + p[..., 1:2] * 1.3) + 0.1 * np.array([1, 0, -1])
    return gi, depth


def test_candidates_fill_the_box_nearest_the_centre_first():
    pts = skipping.capture_candidates((0, 0, 0), (2, 4, 6), steps=4)
    assert pts.shape == (64, 3)
    assert np.all(pts > 0) and np.all(pts < (2, 4, 6))  # strictly inside: none on a face
    dist = np.linalg.norm(pts - (1, 2, 3), axis=1)
    assert np.all(np.diff(dist) >= 0)
    assert_allclose(skipping.capture_candidates((0, 0, 0), (2, 4, 6), steps=4), pts)


def test_ray_stats_count_back_faces_and_the_nearest_front_face():
    hit = np.array([[True, True, False, True]])
    back = np.array([[True, False, False, False]])
    dist = np.array([[0.1, 2.0, np.nan, 0.5]])
    ratio, nearest = skipping.ray_stats(hit, back, dist)
    assert_allclose(ratio, [0.25])
    assert_allclose(nearest, [0.5])  # the back face at 0.1 does not count
    ratio, nearest = skipping.ray_stats(np.zeros((1, 4), bool), np.zeros((1, 4), bool),
                                        np.full((1, 4), np.inf))
    assert ratio[0] == 0 and nearest[0] == np.inf  # open sky all around: valid


@pytest.mark.parametrize("ratio, nearest, valid", [
    (0.0, 10.0, True), (0.26, 10.0, False), (0.25, 10.0, True),
    (0.0, 0.9 * MIN_SURFACE_DISTANCE, False), (0.0, 1.1 * MIN_SURFACE_DISTANCE, True),
])
def test_valid_capture(ratio, nearest, valid):
    assert skipping.valid_capture([ratio], [nearest], (1.0, 2.0, 3.0))[0] == valid


def test_block_means_average_squares_per_face():
    gi = np.arange(6 * 8 * 8 * 3, dtype=np.float64).reshape(6, 8, 8, 3)
    b = skipping.block_means(gi, 4)
    assert b.shape == (6, 2, 2, 3)
    assert_allclose(b[2, 1, 0], gi[2, 4:, :4].mean(axis=(0, 1)))
    with pytest.raises(ValueError, match="multiple"):
        skipping.block_means(np.zeros((6, 6, 6, 3)), 4)


def test_difference_is_relative_and_ignores_zero_mean_noise():
    rng = np.random.default_rng(1)
    gi, _ = room_cube((0.0, 0.0, 0.0))
    assert skipping.gi_difference(gi, gi) == 0.0
    assert_allclose(skipping.gi_difference(2 * gi, gi), skipping.gi_difference(20 * gi, 10 * gi))
    assert skipping.gi_difference(2 * gi, gi) > 0.5
    noisy = gi * (1 + 0.2 * rng.standard_normal(gi.shape))  # 20% per texel
    assert skipping.gi_difference(noisy, gi) < 0.06  # block means cancel most of it
    dark = np.zeros_like(gi)
    assert skipping.gi_difference(dark, dark) == 0.0


def test_cube_positions_land_on_the_walls():
    c = (0.3, -0.2, 0.5)
    _, depth = room_cube(c)
    depth[1, 0, 0] = np.inf
    p = skipping.cube_positions(c, depth)
    assert np.isnan(p[1, 0, 0]).all()
    assert_allclose(np.abs(p[0]).max(axis=-1), 2.0)  # every texel lands on a wall of the room
    assert_allclose(p[0, 8, 8, 0], 2.0)              # +X face, middle: the wall x = 2


def test_a_cube_predicts_itself_and_a_near_point_better_than_a_far_one():
    gi, depth = room_cube((0, 0, 0))
    ref = warp.RefCube(np.zeros(3), gi.astype(np.float32), depth.astype(np.float32))
    assert skipping.split_error(ref, (0, 0, 0), gi, depth) < 1e-3
    # In a convex room the walls are seen from everywhere: the warp predicts other points well
    # (the GI is a function of the wall point), up to resampling.
    for c in [(0.2, 0.1, 0.0), (1.0, -0.8, 0.5)]:
        gi_c, depth_c = room_cube(c)
        assert skipping.split_error(ref, c, gi_c, depth_c) < 0.05
    # A point whose GI differs (a light the parent does not see) is not predicted.
    gi_c, depth_c = room_cube((0.2, 0.1, 0.0))
    assert skipping.split_error(ref, (0.2, 0.1, 0.0), 1.5 * gi_c, depth_c) > 0.2


def test_disoccluded_texels_count_as_error():
    gi, depth = room_cube((0, 0, 0))
    ref = warp.RefCube(np.zeros(3), gi.astype(np.float32), depth.astype(np.float32))
    c = (0.5, 0.0, 0.0)
    gi_c, depth_c = room_cube(c)
    depth_c[0] *= 0.3  # a bright obstacle the reference never saw fills the child's +X face
    gi_c[0] = 1.5
    predicted, holes = skipping.predict_from(ref, c, depth_c)
    assert holes > 0.1
    assert skipping.split_error(ref, c, gi_c, depth_c) > 0.2


def test_the_noise_aware_difference_sees_through_the_probes_own_noise():
    rng = np.random.default_rng(7)
    gi, _ = room_cube((0.0, 0.0, 0.0))
    # Noise at the block scale (what a denoised 16-sample probe leaves): a blotch per block.
    blotches = lambda: np.kron(0.25 * rng.standard_normal((6, 4, 4, 1)), np.ones((1, 4, 4, 1)))
    a, b = gi * (1 + blotches()), gi * (1 + blotches())
    plain = skipping.gi_difference(gi, a)
    corrected = skipping.noise_corrected_difference(gi, a, b)
    assert plain > 0.15            # one probe: its noise reads as a miss
    assert corrected < 0.5 * plain  # two: most of it is known to be noise
    # A real miss (a third more light everywhere) stays one, within the noise's share.
    real = skipping.noise_corrected_difference(gi / 1.35, a, b)
    assert_allclose(real, skipping.gi_difference(gi / 1.35, gi), atol=0.06)
    # Identical probes have no spread: the test is gi_difference against them.
    assert_allclose(skipping.noise_corrected_difference(2 * gi, gi, gi),
                    skipping.gi_difference(2 * gi, gi))
    dark = np.zeros_like(gi)
    assert skipping.noise_corrected_difference(dark, dark, dark) == 0.0


def test_split_error_with_a_second_probe_judges_through_its_noise():
    rng = np.random.default_rng(3)
    gi, depth = room_cube((0, 0, 0))
    ref = warp.RefCube(np.zeros(3), gi.astype(np.float32), depth.astype(np.float32))
    c = (0.2, 0.1, 0.0)
    gi_c, depth_c = room_cube(c)
    noisy = lambda: gi_c * (1 + np.kron(0.3 * rng.standard_normal((6, 4, 4, 1)),
                                        np.ones((1, 4, 4, 1))))
    a, b = noisy(), noisy()
    one = skipping.split_error(ref, c, a, depth_c)
    two = skipping.split_error(ref, c, a, depth_c, probe_again=b)
    assert one > 0.2 > two  # a split the noise alone would have forced, and does not


# -- decide: the probe decisions of one task, its probes from a callback ----------------------

ROOM_TREE = ((-2.0, -2.0, -2.0), (2.0, 2.0, 2.0), 2)


def room_task(key, **fields):
    from addon.core import render_task as rt
    return rt.RenderTask(key, "b" * 16, {"lamp": {"energy": 1.0}}, "{}", ROOM_TREE, **fields)


def room_reference(key=1, centre=(0.0, 0.0, 0.0), scale=1.0):
    from addon.core import render_task as rt
    from addon.core.exr import CubeMaps
    gi, depth = room_cube(centre)
    data, _ = rt.encode_maps(CubeMaps((scale * gi).astype(np.float16), depth.astype(np.float32)))
    return rt.Reference(key, tuple(centre), data)


class Probes:
    """A render_probe callback: the room's cube at any point, ``gain`` times brighter than
    under the light state ``dim``; it records every call."""

    def __init__(self, gain=1.0, dim=None):
        self.gain, self.dim, self.calls = gain, dim, []

    def __call__(self, point, seed=0, lights=None, alone=None):
        from addon.core.exr import CubeMaps
        self.calls.append((tuple(np.round(point, 6)), seed, lights) + ((alone,) if alone else ()))
        gi, depth = room_cube(point)
        gi = gi * (self.gain if lights is None or lights != self.dim else 1.0)
        return CubeMaps(gi.astype(np.float32), depth.astype(np.float32))


def test_decide_carries_maps_over_when_the_old_and_new_light_agree():
    from addon.core import render_task as rt
    old = {"lamp": {"energy": 2.0}}
    task = room_task(9, previous_light="a" * 16, previous_lights=old, change_tolerance=0.05)
    same = Probes()
    outcome, change, why = skipping.decide(task, (0.5, 0.5, 0.5), same, lambda k: None, {})
    assert outcome == rt.CARRIED_OVER and change < 1e-6 and why is None
    assert [c[2] for c in same.calls] == [old, None]  # under the old state, then the task's
    # The new light adds a third: a re-render.
    brighter = Probes(gain=1.33, dim=old)
    assert skipping.decide(task, (0.5, 0.5, 0.5), brighter, lambda k: None, {}) is None


def test_with_bases_a_light_change_probes_each_moved_lights_basis_alone():
    """Maps with GI bases: the probes render the basis of each light whose placement changed
    (that light alone, before and after: the rest's noise stays out), and its change at the
    light's intensity is measured against the node's whole GI (composed from the previous
    maps' bases): a basis that changes by a third matters beside a dim total, not beside a
    bright one."""
    from addon.core import render_task as rt
    from addon.core.exr import CubeMaps
    from addon.core.settings import BakeSettings
    gi, depth = room_cube((0.5, 0.5, 0.5))
    gi, depth = gi.astype(np.float32), depth.astype(np.float32)
    layers = {"rest": 0.1 * gi, "lamp": gi, "sun": gi}
    previous, _ = rt.encode_maps(CubeMaps(gi, depth, None, layers))
    lamp = {"location": [0.0, 0.0, 1.0], "energy": 20.0}
    old = {"lamp": lamp, "sun": {"rotation": [0.0, 0.0, 0.0], "energy": 3.0}}

    def task(sun_energy):
        new = {"lamp": {**lamp, "location": [0.5, 0.0, 1.0]},
               "sun": {**old["sun"], "energy": sun_energy}}
        return rt.RenderTask(9, "b" * 16, new, BakeSettings(bases=True).to_json(), ROOM_TREE,
                             previous_light="a" * 16, previous_lights=old,
                             change_tolerance=0.05, previous_maps=previous)

    same = Probes()
    outcome, change, _ = skipping.decide(task(9.0), (0.5, 0.5, 0.5), same, lambda k: None, {})
    assert outcome == rt.CARRIED_OVER and change < 1e-6
    # The lamp moved, the sun only brightened (an intensity): the lamp's basis alone, twice.
    assert [(c[2], c[3:]) for c in same.calls] == [(None, ("lamp",)), (old, ("lamp",))]
    # The lamp's basis a third brighter after the move: 20 x 0.33 beside a total of 29: render.
    moved = Probes(gain=1.33, dim=old)
    assert skipping.decide(task(9.0), (0.5, 0.5, 0.5), moved, lambda k: None, {}) is None
    # ... beside a sun of 900: a change no visitor sees, carried over.
    outcome, change, _ = skipping.decide(task(900.0), (0.5, 0.5, 0.5), moved, lambda k: None, {})
    assert outcome == rt.CARRIED_OVER and 0 < change < 0.05


def test_decide_skips_a_node_its_ancestor_predicts_with_its_children():
    from addon.core import octree as oct, render_task as rt
    key = oct.children_keys(1)[7]  # the (+,+,+) child of the root: level 1 of depth 2
    task = room_task(key, split_tolerance=0.1, ancestor=room_reference())
    probes, cache = Probes(), {}
    outcome, error, why = skipping.decide(task, (1.0, 1.0, 1.0), probes,
                                          lambda k: oct.Octree(*ROOM_TREE).node_centre(k), cache)
    assert outcome == rt.NOT_NEEDED and error < 0.1 and "node 1 predicts" in why
    assert len(probes.calls) == 9 and all(seed == 0 for _, seed, _ in probes.calls)  # + 8 kids
    # The probes are kept: deciding again (a child's task of the same bake) renders nothing new.
    skipping.decide(task, (1.0, 1.0, 1.0), probes,
                    lambda k: oct.Octree(*ROOM_TREE).node_centre(k), cache)
    assert len(probes.calls) == 9


def test_decide_renders_what_its_ancestor_misses_and_asks_a_second_probe_first():
    from addon.core import octree as oct
    key = oct.children_keys(1)[0]
    # The ancestor saw a third less light than the node does: no seed's noise explains that.
    task = room_task(key, split_tolerance=0.1, ancestor=room_reference(scale=0.67))
    probes = Probes()
    assert skipping.decide(task, (-1.0, -1.0, -1.0), probes, lambda k: None, {}) is None
    assert [seed for _, seed, _ in probes.calls] == [0, 1]  # the node's own probe, and again
    # Without an ancestor, or a tolerance, nothing is probed: the node is rendered.
    assert skipping.decide(room_task(key), (0, 0, 0), probes, lambda k: None, {}) is None
    assert len(probes.calls) == 2


def test_decide_looks_past_a_child_with_no_capture_point():
    from addon.core import octree as oct, render_task as rt
    key = oct.children_keys(1)[7]
    task = room_task(key, split_tolerance=0.1, ancestor=room_reference())
    probes = Probes()
    outcome, _, _ = skipping.decide(task, (1.0, 1.0, 1.0), probes, lambda k: None, {})
    assert outcome == rt.NOT_NEEDED and len(probes.calls) == 1  # children inside solid: none
