"""The cells around a camera (addon/core/neighbourhood.py) against tests/vectors/around.json,
which the viewer's port (viewer/src/core/neighbourhood.js) meets too: a published folder's
viewer answers in the browser what the farm's /api/v1/around answers."""

import numpy as np
import pytest

from addon.core import neighbourhood
from addon.core import octree as oct
from helpers import load_vectors

CASES = load_vectors("around")["cases"]


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c['position']}@{c['level']}")
def test_rings_match_the_vectors(case):
    tree = oct.Octree(case["bounds"]["min"], case["bounds"]["max"], case["depth"])
    rings = neighbourhood.around(tree, np.array(case["position"], float), case["level"])
    assert [r.tolist() for r in rings] == case["rings"]


def test_the_vectors_cover_what_matters():
    # Every level of a ring, the root's, a flat axis, a point on the max face, rings capped.
    assert any(c["level"] == 0 for c in CASES)
    assert any(c["bounds"]["min"][2] == c["bounds"]["max"][2] for c in CASES)
    assert any(c["position"] == c["bounds"]["max"] for c in CASES)
    assert all(len(c["rings"]) == c["level"] + 1 for c in CASES)
    assert any(len(r) > 50 for c in CASES for r in c["rings"])
