"""Transport encodings: round trips within their stated error, background kept."""

import numpy as np
import pytest

from addon.core.exr import CubeMaps
from farm import encoding as enc
from support import transport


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
    back = transport.decode(enc.encode(maps, name), name)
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


def _vector_maps(cases):
    """Six 1 px faces from six vector cases (docs/transport.md's cases)."""
    from addon.core.exr import CubeMaps
    gi = np.array([c["gi"] for c in cases], np.float32).reshape(6, 1, 1, 3)
    z = np.array([np.inf if c["depth"] is None else c["depth"] for c in cases], np.float32)
    return CubeMaps(gi, z.reshape(6, 1, 1))


def test_rgbe8_reproduces_the_shared_vectors():
    """tests/vectors/rgbe8.json: the bytes the encoder writes and the values the decoder gives
    back (the JS decoder meets the same file, viewer/test/encoding.test.js)."""
    import cv2
    from helpers import load_vectors
    cases = load_vectors("rgbe8")["cases"]
    names = {c["name"] for c in cases}
    assert {"black", "very bright", "background", "smallest depth", "largest depth"} <= names
    for start in range(0, len(cases), 6):
        chunk = cases[start:start + 6]
        chunk += [cases[0]] * (6 - len(chunk))
        png = enc.encode(_vector_maps(chunk), "rgbe8")
        image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)[..., ::-1]
        assert image.shape == (6, 3, 3)  # 3N wide, 6N high
        decoded = transport.decode(png, "rgbe8")
        for face, case in enumerate(chunk):
            row = image[face]
            assert row[0].tolist() == case["mantissa"], case["name"]
            assert row[1].tolist() == [case["exponent"], 0, 0], case["name"]
            assert row[2].tolist() == case["depth_bytes"], case["name"]
            assert case["depth_code"] == (row[2][0] << 16) | (row[2][1] << 8) | row[2][2]
            np.testing.assert_allclose(decoded.gi[face, 0, 0].astype(np.float64),
                                       case["decoded_gi"], rtol=1e-3, atol=1e-7)  # half floats
            if case["decoded_depth"] is None:
                assert np.isinf(decoded.depth[face, 0, 0]) and decoded.depth[face, 0, 0] > 0
            else:
                np.testing.assert_allclose(decoded.depth[face, 0, 0], case["decoded_depth"],
                                           rtol=1e-6)


def test_rgbe8_puts_the_glossy_part_in_two_more_blocks_like_the_gi():
    """Maps with the glossy part (the radiance each node sees) are 5N wide: its mantissas and
    exponents are the GI's encoding of the same values, so the vectors pin them too."""
    import cv2
    from helpers import load_vectors
    chunk = load_vectors("rgbe8")["cases"][:6]
    maps = _vector_maps(chunk)
    with_glossy = CubeMaps(maps.gi, maps.depth, maps.gi.copy())
    png = enc.encode(with_glossy, "rgbe8")
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)[..., ::-1]
    assert image.shape == (6, 5, 3)
    for face, case in enumerate(chunk):
        assert image[face, 3].tolist() == case["mantissa"], case["name"]
        assert image[face, 4].tolist() == [case["exponent"], 0, 0], case["name"]
    decoded = transport.decode(png, "rgbe8")
    np.testing.assert_array_equal(decoded.glossy, decoded.gi)
    assert transport.decode(enc.encode(maps, "rgbe8"), "rgbe8").glossy is None


@pytest.mark.parametrize("glossy", [False, True])
@pytest.mark.parametrize("encoding", ["rgbe8", "exr-half"])
def test_maps_with_bases_carry_the_rest_where_the_gi_goes_and_each_light_after(glossy,
                                                                               encoding):
    """docs/transport.md, "GI bases": the plain layout (the rest's GI as the GI) and each light's
    basis after it, in the manifest's order (sorted names); the vectors' texels in each basis
    get the vectors' bytes."""
    import cv2
    from addon.core import bases
    from helpers import load_vectors
    chunk = load_vectors("rgbe8")["cases"][:6]
    plain = _vector_maps(chunk)
    rng = np.random.default_rng(1)
    other = rng.uniform(0.01, 5, plain.gi.shape).astype(np.float32)
    layers = {"rest": plain.gi, "b_lamp": plain.gi[::-1].copy(), "a_lamp": other}
    maps = CubeMaps(plain.gi * 3, plain.depth, plain.gi.copy() if glossy else None, layers)
    data = enc.encode(maps, encoding)
    order = bases.order(layers)
    assert order == ["a_lamp", "b_lamp"]
    decoded = transport.decode(data, encoding, order)
    for name, values in layers.items():  # each basis decodes as a plain map of it would
        alone = transport.decode(enc.encode(CubeMaps(values, plain.depth), encoding), encoding)
        np.testing.assert_array_equal(decoded.bases[name], alone.gi)
    if encoding == "rgbe8":
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)[..., ::-1]
        runs = 5 if glossy else 3
        assert image.shape == (6, runs + 4, 3)
        for face, case in enumerate(chunk):  # b_lamp, the second basis: the faces reversed
            assert image[5 - face, runs + 2].tolist() == case["mantissa"], case["name"]
            assert image[5 - face, runs + 3].tolist() == [case["exponent"], 0, 0]
        # A reader that knows nothing of bases reads the plain layout: the rest and the depth.
        rest_only = enc.encode(CubeMaps(plain.gi, plain.depth, maps.glossy), encoding)
        plain_image = cv2.imdecode(np.frombuffer(rest_only, np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(image[:, :runs], plain_image[..., ::-1])
