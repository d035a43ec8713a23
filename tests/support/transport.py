"""The transport encodings read back in Python, as the viewer reads them, for tests and benchmarks.

The farm only encodes (farm/encoding.py); the viewer decodes (viewer/src/core/encoding.js). This
decoder follows docs/transport.md, and tests/vectors/rgbe8.json pins both decoders to it.
"""

from __future__ import annotations

import io

import cv2
import numpy as np
import OpenEXR

from addon.core.exr import CubeMaps
from farm.encoding import BACKGROUND_CODE, DEPTH_CODES, DEPTH_MAX, DEPTH_MIN


def decode(data: bytes, encoding: str, lights=()) -> CubeMaps:
    """A node's maps from their transport bytes: the inverse of farm.encoding.encode.
    ``lights``: the manifest's ``bases`` (maps with GI bases): then ``bases`` holds the rest's
    GI and each light's basis, and ``gi`` is the rest's."""
    if encoding == "exr-half":
        return _decode_exr(data, list(lights))
    if encoding == "rgbe8":
        return _decode_rgbe8(data, list(lights))
    raise ValueError(f"unknown encoding {encoding!r}")


def _decode_exr(data: bytes, lights: list) -> CubeMaps:
    exr = OpenEXR.File(io.BytesIO(data), separate_channels=True)
    ch = exr.parts[0].channels
    n = ch["R"].pixels.shape[1]
    layer = lambda p: _unstack(np.stack([ch[f"{p}{c}"].pixels for c in "RGB"], axis=-1),
                               n).astype(np.float16)
    gi = layer("")
    bases = ({"rest": gi, **{name: layer(f"basis{i}.") for i, name in enumerate(lights)}}
             if lights else None)
    return CubeMaps(gi, _unstack(ch["A"].pixels.astype(np.float32), n), None, bases)


def _unrgbe(rgb: np.ndarray, exp_rgb: np.ndarray) -> np.ndarray:
    e = exp_rgb[..., 0].astype(np.int64)
    scale = np.where(e > 0, np.exp2((e - 128).astype(np.float64)) / 256.0, 0.0)
    light = (rgb.astype(np.float64) + 0.5) * scale[..., None]
    light[e == 0] = 0.0
    return light


def _decode_rgbe8(data: bytes, lights: list) -> CubeMaps:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)[..., ::-1]
    n = image.shape[0] // 6
    runs = image.shape[1] // n - 2 * len(lights)
    assert runs in (3, 5), f"a {image.shape[1]} px wide map does not hold {len(lights)} bases"
    run = lambda i: image[:, i * n:(i + 1) * n]
    unrgbe = lambda i: _unstack(_unrgbe(run(i), run(i + 1)), n).astype(np.float16)
    gi = unrgbe(0)
    glossy = unrgbe(3) if runs == 5 else None
    bases = ({"rest": gi, **{name: unrgbe(runs + 2 * i) for i, name in enumerate(lights)}}
             if lights else None)
    c = image[:, 2 * n:3 * n].astype(np.uint32)
    code = (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]
    t = code / DEPTH_CODES
    z = np.exp(np.log(DEPTH_MIN) + t * (np.log(DEPTH_MAX) - np.log(DEPTH_MIN)))
    z[code == BACKGROUND_CODE] = np.inf
    return CubeMaps(gi, _unstack(z.astype(np.float32), n), glossy, bases)


def _unstack(image: np.ndarray, n: int) -> np.ndarray:
    """(6N, N, ...) -> (6, N, N, ...): the faces stacked +X on top."""
    return image.reshape((6, n) + image.shape[1:])
