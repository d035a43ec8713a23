"""Light-state keys: canonical JSON and hash against hand-written vectors."""

import hashlib

import numpy as np
import pytest

from addon.core.lightkey import canonical_light_state, is_light_key, light_key

from helpers import load_vectors

CASES = load_vectors("lightkey")["cases"]


@pytest.mark.parametrize("case", CASES, ids=lambda c: c["canonical"][:30])
def test_canonical_and_key_vectors(case):
    assert canonical_light_state(case["state"]) == case["canonical"]
    assert light_key(case["state"]) == case["key"]


def test_order_types_and_noise_do_not_change_the_key():
    a = {"lamp": {"energy": 50, "color": (1, 1, 1)}, "sun": {"on": False}}
    b = {"sun": {"on": False}, "lamp": {"color": np.array([1.0, 1.0, 0.9999999999]),
                                        "energy": np.float32(50.0)}}
    assert light_key(a) == light_key(b)


def test_real_changes_change_the_key():
    base = {"lamp": {"energy": 50.0, "location": [0.0, 0.0, 2.0], "on": True}}
    for changed in ({"lamp": {"energy": 50.01, "location": [0.0, 0.0, 2.0], "on": True}},
                    {"lamp": {"energy": 50.0, "location": [0.0, 0.001, 2.0], "on": True}},
                    {"lamp": {"energy": 50.0, "location": [0.0, 0.0, 2.0], "on": False}}):
        assert light_key(changed) != light_key(base)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_values_are_refused(bad):
    with pytest.raises(ValueError, match="lights.lamp.energy"):
        light_key({"lamp": {"energy": bad}})


def test_key_shape_and_validation():
    key = light_key({})
    assert is_light_key(key) and key == hashlib.sha256(b"{}").hexdigest()[:16]
    for bad in ("../../etc", "ABCDEF0123456789", "abc", 42, "0123456789abcdeg"):
        assert not is_light_key(bad)


def test_positions_far_from_the_origin_keep_distinct_keys():
    """1e5 m from the origin, lights 5 cm apart are different states (6 significant digits
    would merge everything within 0.5 m there); float noise of a location still merges."""
    from addon.core.lightkey import light_key
    far = {"sun": {"location": [100000.0, -100000.0, 3.0], "energy": 5.0}}
    moved = {"sun": {"location": [100000.05, -100000.0, 3.0], "energy": 5.0}}
    assert light_key(far) != light_key(moved)
    noisy = {"sun": {"location": [100000.0 + 1e-8, -100000.0, 3.0 + 2e-9], "energy": 5.0}}
    assert light_key(far) == light_key(noisy)
    # Other parameters keep their relative quantum: an energy of 1e5 W +- 0.01 W is the same.
    assert light_key({"l": {"energy": 100000.0}}) == light_key({"l": {"energy": 100000.01}})
