"""The numpy reference warp on analytic scenes (trimesh ray casts for depth and target views)."""

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose, assert_array_equal

from addon.core import cube, warp
from addon.core.similarity import rank_references
from support.geometry import first_hits, view_positions

from helpers import room_with_pillar, textured_cube


@pytest.mark.parametrize("face", range(6))
def test_camera_at_cube_centre_reproduces_the_face_exactly(face):
    mesh, n = room_with_pillar(), 24
    ref = textured_cube(mesh, (0.0, 0.5, 0.2), n)
    cam = warp.Camera(ref.centre, cube.camera_rotation(face), np.pi / 2, n, n)
    positions = view_positions(mesh, cam)
    gi, used = warp.warp(positions, [ref])
    assert_array_equal(used, 0)
    assert_allclose(gi, ref.gi[face], rtol=1e-5)


def occluded_from(mesh, centre, points):
    """True where the segment centre -> point is blocked before the point (analytic holes)."""
    d = points - centre
    hits = first_hits(mesh, centre, d)
    dist_hit = np.linalg.norm(hits - centre, axis=1)
    return dist_hit < np.linalg.norm(d, axis=1) * (1 - 1e-3)


def test_disoccluded_pixels_behind_an_occluder_are_holes():
    mesh, n = room_with_pillar(), 64
    ref = textured_cube(mesh, (0.0, 0.0, 0.0), n)
    # Step sideways: the target sees the wall behind the pillar that the cube cannot see.
    cam = warp.Camera(np.array([0.0, -1.2, 0.0]), warp.look_at_rotation((1, 0.25, 0)),
                      np.radians(70), 96, 64)
    positions = view_positions(mesh, cam)
    gi, used = warp.warp(positions, [ref], fill=False)
    expected = occluded_from(mesh, ref.centre, positions.reshape(-1, 3)).reshape(used.shape)
    assert expected.sum() > 200  # the setup really has a disocclusion
    holes = used == warp.HOLE
    # No false holes; the occluded pixels the warp still accepts are the one-pixel rims where a
    # bilinear tap reaches the visible wall beside the pillar (a texel's width, by design).
    assert np.sum(holes & ~expected) <= 0.005 * holes.size
    assert np.sum(holes & expected) >= 0.85 * expected.sum()
    assert np.all(gi[holes] == 0)


def test_a_second_reference_fills_what_the_first_cannot_see():
    mesh, n = room_with_pillar(), 64
    first = textured_cube(mesh, (0.0, 0.0, 0.0), n, seed=1)
    second = textured_cube(mesh, (0.0, -1.5, 0.0), n, seed=2)
    cam = warp.Camera(np.array([0.0, -1.2, 0.0]), warp.look_at_rotation((1, 0.25, 0)),
                      np.radians(70), 96, 64)
    positions = view_positions(mesh, cam)
    _, one = warp.warp(positions, [first], fill=False)
    gi, two = warp.warp(positions, [first, second], fill=False)
    assert np.sum(one == warp.HOLE) > 200
    assert np.sum(two == warp.HOLE) < 0.1 * np.sum(one == warp.HOLE)
    # Where both see a point, the one whose capture point is nearer gives its GI.
    second_gi, only_second = warp.warp(positions, [second], fill=False)
    first_gi, _ = warp.warp(positions, [first], fill=False)
    both = (one == 0) & (only_second == 0)
    p = positions[both]
    nearer_first = (np.linalg.norm(p - first.centre, axis=1)
                    <= np.linalg.norm(p - second.centre, axis=1))
    assert both.sum() > 200 and 0.05 < nearer_first.mean() < 0.95
    assert_array_equal(two[both], np.where(nearer_first, 0, 1))
    assert_allclose(gi[both], np.where(nearer_first[:, None], first_gi[both], second_gi[both]))
    assert np.all(two[(one == 0) & (only_second != 0)] == 0)  # only the first sees it


def test_hole_fill_and_fallback_codes():
    mesh, n = room_with_pillar(), 32
    ref = textured_cube(mesh, (0.0, 0.0, 0.0), n)
    parent = textured_cube(mesh, (-1.0, 0.0, 0.5), 8, seed=3)
    cam = warp.Camera(np.array([0.0, -1.2, 0.0]), warp.look_at_rotation((1, 0.25, 0)),
                      np.radians(70), 48, 32)
    positions = view_positions(mesh, cam)
    gi, used = warp.warp(positions, [ref], fill=True, fallback=parent)
    assert not np.any(used == warp.HOLE)  # the fallback samples without a depth test
    assert np.any(used == warp.FILLED) and np.any(used == warp.FALLBACK)
    assert np.all(gi[used >= 0] > 0)


def test_background_pixels_are_marked():
    mesh = trimesh.creation.box(extents=(1, 1, 1))
    mesh.apply_translation((3, 0, 0))
    ref = textured_cube(mesh, (0.0, 0.0, 0.0), 16)
    cam = warp.Camera(np.zeros(3), warp.look_at_rotation((1, 0, 0)), np.radians(90), 32, 32)
    gi, used = warp.warp(view_positions(mesh, cam), [ref])
    assert np.any(used == warp.BACKGROUND) and np.any(used == 0)
    assert np.all(gi[used == warp.BACKGROUND] == 0)


def test_depth_image_and_positions_agree():
    mesh = room_with_pillar()
    cam = warp.Camera(np.array([0.3, 0.2, 0.1]), warp.look_at_rotation((1, -0.3, 0.2)),
                      np.radians(60), 40, 30)
    positions = view_positions(mesh, cam)
    planar = np.einsum("hwc,c->hw", positions - cam.position, cam.forward)
    assert_allclose(cam.positions_from_depth(planar), positions, atol=1e-9)


def test_ranking_puts_the_cube_near_the_camera_first():
    centres = np.array([[4.0, 0, 0], [0.1, 0, 0], [-3.0, 0, 0], [1.0, 1.0, 0]])
    order = rank_references((0, 0, 0), (1, 0, 0), centres, diagonal=4.0)
    assert order[0] == 1 and len(order) == 3


