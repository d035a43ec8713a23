"""Cube-face table and texel maths against hand-written vectors, and round trips."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from addon.core import cube

from helpers import load_vectors

V = load_vectors("cube")


def test_face_table_matches_vectors():
    assert [f["name"] for f in V["faces"]] == list(cube.FACE_NAMES)
    for f, face in enumerate(V["faces"]):
        assert_array_equal(cube.FORWARD[f], face["forward"])
        assert_array_equal(cube.RIGHT[f], face["right"])
        assert_array_equal(cube.UP[f], face["up"])


@pytest.mark.parametrize("face", range(6))
def test_camera_rotation_is_proper_and_looks_forward(face):
    r = cube.camera_rotation(face)
    assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(r), 1.0)
    assert_allclose(r @ [0, 0, -1], cube.FORWARD[face])  # a Blender camera looks down local -Z
    assert_allclose(np.cross(cube.FORWARD[face], cube.UP[face]), cube.RIGHT[face])


@pytest.mark.parametrize("case", V["pixel_directions"], ids=lambda c: f"f{c['face']}n{c['n']}")
def test_pixel_direction_vectors(case):
    d = cube.pixel_directions(case["face"], case["n"])[case["row"], case["col"]]
    assert_allclose(d, case["direction"])


@pytest.mark.parametrize("case", V["direction_to_texel"], ids=lambda c: str(c["direction"]))
def test_direction_to_texel_vectors(case):
    face, row, col = cube.direction_to_texel(np.array([case["direction"]], float), case["n"])
    assert face[0] == case["face"]
    assert_allclose([row[0], col[0]], [case["row"], case["col"]], atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 5, 16])
def test_pixel_centres_map_back_to_their_pixel(n):
    for f in range(6):
        d = cube.pixel_directions(f, n).reshape(-1, 3)
        face, row, col = cube.direction_to_texel(d, n)
        rows, cols = np.divmod(np.arange(n * n), n)
        if n > 1 or f == 0:  # N = 1: every direction is a face centre; ties don't arise
            assert_array_equal(face, f)
        assert_allclose(row, rows + 0.5, atol=1e-9)
        assert_allclose(col, cols + 0.5, atol=1e-9)


unit = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=500, deadline=None)
@given(x=unit, y=unit, z=unit, n=st.integers(1, 64))
def test_direction_face_texel_direction_round_trip(x, y, z, n):
    d = np.array([[x, y, z]])
    if np.abs(d).max() < 1e-6:
        return
    face, row, col = cube.direction_to_texel(d, n)
    assert 0 <= row[0] <= n and 0 <= col[0] <= n
    back = cube.texel_to_direction(face, row, col, n)[0]
    assert_allclose(back / np.linalg.norm(back), d[0] / np.linalg.norm(d[0]), atol=1e-9)


def test_zero_direction_has_no_face():
    face, _, _ = cube.direction_to_face(np.zeros((1, 3)))
    assert face[0] == -1


def test_planar_depth_is_distance_along_forward():
    d = np.array([[3.0, 1.0, -2.0], [0.5, -4.0, 1.0]])
    face, _, _ = cube.direction_to_face(d)
    assert_allclose(cube.planar_depth(d, face), [3.0, 4.0])
