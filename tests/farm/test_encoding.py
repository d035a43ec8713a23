"""Transport encodings: round trips within their stated error, background kept."""

import numpy as np
import pytest

from addon.core.exr import CubeMaps
from farm import encoding as enc


def sample_maps(n=16, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.lognormal(-1.0, 1.5, size=(6, n, n, 1))
    tint = rng.uniform(0.5, 1.0, size=(6, n, n, 3))
    gi = (base * tint).astype(np.float32)
    gi[0, 0, 0] = 0.0
    depth = rng.uniform(0.05, 50.0, size=(6, n, n)).astype(np.float32)
    depth[2, 3, 4] = np.inf
    return CubeMaps(gi, depth)


@pytest.mark.parametrize("name, gi_tol, depth_tol", [("exr-half", 1e-3, 1e-3),
                                                      ("rgbe8", 1 / 128, 1e-5)])
def test_round_trip_error(name, gi_tol, depth_tol):
    maps = sample_maps()
    back = enc.decode(enc.encode(maps, name), name)
    peak = maps.gi.max(axis=-1, keepdims=True)
    err = np.abs(back.gi.astype(np.float64) - maps.gi) / np.maximum(peak, 1e-6)
    assert err.max() <= gi_tol
    finite = np.isfinite(maps.depth)
    assert np.max(np.abs(back.depth[finite] - maps.depth[finite]) / maps.depth[finite]) <= depth_tol
    assert back.depth[2, 3, 4] == np.inf and np.all(back.gi[0, 0, 0] == 0)


def test_layout_is_faces_stacked_vertically():
    maps = sample_maps(n=8)
    import cv2
    img = cv2.imdecode(np.frombuffer(enc.encode(maps, "rgbe8"), np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape == (6 * 8, 3 * 8, 3)


def test_unknown_encoding():
    with pytest.raises(ValueError, match="unknown encoding"):
        enc.encode(sample_maps(), "jpeg")
