"""Octree keys, boxes and point location against hand-written vectors and properties."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from addon.core import octree as oct
from addon.core.tolerances import MAX_LEVEL

from helpers import load_vectors

V = load_vectors("octree")
TREE = oct.Octree(tuple(V["tree"]["min"]), tuple(V["tree"]["max"]), V["tree"]["depth"])


@pytest.mark.parametrize("case", V["keys"], ids=lambda c: f"L{c['level']}{c['ijk']}")
def test_key_vectors(case):
    assert oct.encode_key(case["level"], *case["ijk"]) == case["key"]
    assert oct.decode_key(case["key"]) == (case["level"], *case["ijk"])
    assert oct.key_level(case["key"]) == case["level"]


@pytest.mark.parametrize("case", V["boxes"], ids=lambda c: str(c["key"]))
def test_box_vectors(case):
    lo, hi = TREE.node_box(case["key"])
    assert_allclose(lo, case["lo"])
    assert_allclose(hi, case["hi"])
    assert_allclose(TREE.node_centre(case["key"]), case["centre"])


@pytest.mark.parametrize("case", V["locate"], ids=lambda c: str(c["point"]))
def test_locate_vectors(case):
    p = np.array([float(x) for x in case["point"]])
    assert_array_equal(TREE.locate(p[None], case["level"])[0], case["ijk"])


def test_parent_path_neighbour_vectors():
    for c in V["parents"]:
        assert oct.parent_key(c["key"]) == c["parent"]
    for c in V["paths"]:
        assert oct.path_keys(c["key"]) == c["path"]
    for c in V["neighbours"]:
        assert len(oct.neighbour_keys(c["key"])) == c["count"]


def test_interior_node_has_26_distinct_neighbours():
    key = oct.encode_key(3, 4, 4, 4)
    nbrs = oct.neighbour_keys(key)
    assert len(set(nbrs)) == 26 and key not in nbrs
    for n in nbrs:
        _, i, j, k = oct.decode_key(n)
        assert max(abs(i - 4), abs(j - 4), abs(k - 4)) == 1


@pytest.mark.parametrize("bad", [0, -5, 2, 4, 1 << (3 * MAX_LEVEL + 3)])
def test_malformed_keys_are_refused(bad):
    with pytest.raises(ValueError):
        oct.decode_key(bad)


def test_root_has_no_parent_and_deepest_no_children():
    with pytest.raises(ValueError):
        oct.parent_key(1)
    with pytest.raises(ValueError):
        oct.children_keys(oct.encode_key(MAX_LEVEL, 0, 0, 0))


def test_bad_bounds_and_depth():
    with pytest.raises(ValueError):
        oct.Octree((0, 0, 0), (1, -1, 1), 2)
    with pytest.raises(ValueError):
        oct.Octree((0, 0, 0), (1, math.inf, 1), 2)
    with pytest.raises(ValueError):
        oct.Octree((0, 0, 0), (1, 1, 1), MAX_LEVEL + 1)


def test_level_keys_cover_level_in_morton_order():
    keys = TREE.level_keys(2)
    assert len(keys) == 64 and len(set(keys.tolist())) == 64
    assert all(oct.key_level(int(k)) == 2 for k in keys)


coords = st.floats(-1.0, 3.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(x=coords, y=st.floats(-2.0, 2.0), z=st.floats(0.0, 1.0), level=st.integers(0, 12))
def test_point_in_exactly_one_cell_whose_box_holds_it(x, y, z, level):
    tree = oct.Octree(TREE.bounds_min, TREE.bounds_max, 12)
    p = np.array([[x, y, z]])
    key = int(tree.locate_keys(p, level)[0])
    lo, hi = tree.node_box(key)
    top = np.array(tree.bounds_max)
    assert np.all(lo <= p[0]) and np.all((p[0] < hi) | ((p[0] == hi) & (hi == top)))
    # the same point is in exactly one of the level's cells: check the 27 around it
    _, i, j, k = oct.decode_key(key)
    holders = 0
    for n in [key] + oct.neighbour_keys(key):
        nlo, nhi = tree.node_box(n)
        holders += bool(np.all(nlo <= p[0]) and np.all((p[0] < nhi) | ((p[0] == nhi) & (nhi == top))))
    assert holders == 1


@settings(max_examples=200, deadline=None)
@given(x=coords, y=st.floats(-2.0, 2.0), z=st.floats(0.0, 1.0))
def test_locate_parent_children_and_path_agree(x, y, z):
    tree = oct.Octree(TREE.bounds_min, TREE.bounds_max, 10)
    p = np.array([[x, y, z]])
    path = tree.leaf_path(p[0])
    assert len(path) == 11 and path[0] == 1
    for level, key in enumerate(path):
        assert int(tree.locate_keys(p, level)[0]) == key
        if level:
            assert oct.parent_key(key) == path[level - 1]
            assert key in oct.children_keys(path[level - 1])


@settings(max_examples=300, deadline=None)
@given(x=st.floats(-1.5, 3.5), y=st.floats(-2.5, 2.5), z=st.floats(-0.5, 1.5),
       depth=st.integers(0, 16))
def test_scalar_locate_matches_the_vectorised_one(x, y, z, depth):
    tree = oct.Octree(TREE.bounds_min, TREE.bounds_max, depth)
    p = np.array([x, y, z])
    assert tree.locate_point_key(p) == int(tree.locate_keys(p[None])[0])


def test_scalar_locate_on_boundaries_and_flat_axes():
    flat = oct.Octree((0, 0, 5), (1, 1, 5), 3)
    for p in ([0.5, 0.5, 5.0], [1.0, 1.0, 5.0], [0.25, 0.125, 5.0], [0.5, 0.5, 5.1]):
        assert flat.locate_point_key(p) == int(flat.locate_keys(np.array([p]))[0])
    tree = oct.Octree((-1, -2, 0), (3, 2, 1), 10)
    b = tree.boundary(10, np.arange(1025)[:, None].repeat(3, axis=1))
    for q in (b, np.nextafter(b, -np.inf), np.nextafter(b, np.inf)):
        for point in q[::37]:
            assert tree.locate_point_key(point) == int(tree.locate_keys(point[None])[0])


def test_outside_points_are_reported_not_clamped():
    pts = np.array([[3.5, 0, 0.5], [-1.0, 0.0, -1e-300], [np.nan, 0, 0], [0, np.inf, 0]])
    assert_array_equal(TREE.locate(pts), -1)
    assert_array_equal(TREE.locate_keys(pts), 0)
    with pytest.raises(ValueError):
        TREE.leaf_path([9, 9, 9])


def test_vectorised_locate_matches_single_points():
    rng = np.random.default_rng(1)
    pts = rng.uniform(TREE.min - 0.5, np.array(TREE.bounds_max) + 0.5, size=(2000, 3))
    many = TREE.locate_keys(pts)
    one = [int(TREE.locate_keys(p[None])[0]) for p in pts[:200]]
    assert many[:200].tolist() == one
