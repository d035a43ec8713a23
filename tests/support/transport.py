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


def decode(data: bytes, encoding: str) -> CubeMaps:
    """A node's maps from their transport bytes: the inverse of farm.encoding.encode."""
    if encoding == "exr-half":
        return _decode_exr(data)
    if encoding == "rgbe8":
        return _decode_rgbe8(data)
    raise ValueError(f"unknown encoding {encoding!r}")


def _decode_exr(data: bytes) -> CubeMaps:
    exr = OpenEXR.File(io.BytesIO(data), separate_channels=True)
    ch = exr.parts[0].channels
    n = ch["R"].pixels.shape[1]
    gi = np.stack([ch[c].pixels for c in "RGB"], axis=-1)
    return CubeMaps(_unstack(gi, n).astype(np.float16),
                    _unstack(ch["A"].pixels.astype(np.float32), n))


def _unrgbe(rgb: np.ndarray, exp_rgb: np.ndarray) -> np.ndarray:
    e = exp_rgb[..., 0].astype(np.int64)
    scale = np.where(e > 0, np.exp2((e - 128).astype(np.float64)) / 256.0, 0.0)
    light = (rgb.astype(np.float64) + 0.5) * scale[..., None]
    light[e == 0] = 0.0
    return light


def _decode_rgbe8(data: bytes) -> CubeMaps:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)[..., ::-1]
    n = image.shape[0] // 6
    gi = _unrgbe(image[:, :n], image[:, n:2 * n])
    glossy = None
    if image.shape[1] == 5 * n:
        glossy = _unstack(_unrgbe(image[:, 3 * n:4 * n], image[:, 4 * n:]), n).astype(np.float16)
    c = image[:, 2 * n:3 * n].astype(np.uint32)
    code = (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]
    t = code / DEPTH_CODES
    z = np.exp(np.log(DEPTH_MIN) + t * (np.log(DEPTH_MAX) - np.log(DEPTH_MIN)))
    z[code == BACKGROUND_CODE] = np.inf
    return CubeMaps(_unstack(gi, n).astype(np.float16), _unstack(z.astype(np.float32), n), glossy)


def _unstack(image: np.ndarray, n: int) -> np.ndarray:
    """(6N, N, ...) -> (6, N, N, ...): the faces stacked +X on top."""
    return image.reshape((6, n) + image.shape[1:])
