"""Transport encodings of a node's maps for the viewer.

Both put the six faces one below the other in FACE_NAMES order (+X on top), each N x N with its
row 0 on top, so the image is N wide and 6N high.

- ``exr-half``: a single-part OpenEXR (what three.js' EXRLoader reads), channels R, G, B = GI and
  A = planar depth, all half float (+inf for background). Half keeps depth to 1/2048 relative,
  far inside the warp's depth tolerance (1%).
- ``rgbe8``: a PNG, RGB 8-bit, 3N wide: columns 0..N-1 the GI mantissas and N..2N-1 the shared
  exponent in R (Ward's RGBE, split so there is no alpha for a browser to premultiply), columns
  2N..3N-1 the depth as a 24-bit code of log(z) over [DEPTH_MIN, DEPTH_MAX] (relative step
  1.2e-6), code 2^24 - 1 for background. Mantissas are written in steps of MANTISSA_STEP (the
  decoder does not need to know): step 2 makes a 128 px node 99 KB instead of 127 KB at a GI
  PSNR of 51 dB instead of 57 (tests/bench/results/encoding.md). Maps with the glossy part (the
  radiance each node sees, its reflection probe) are 5N wide: columns 3N..4N-1 its mantissas
  and 4N..5N-1 its exponents, encoded like the GI. The format is in docs/transport.md, pinned
  by tests/vectors/rgbe8.json; the viewer decodes it (viewer/src/core/encoding.js), and so do the
  tests (tests/support/transport.py).
"""

from __future__ import annotations

import os
import tempfile

import cv2
import numpy as np
import OpenEXR

from addon.core.exr import CubeMaps

ENCODINGS = {"exr-half": "image/x-exr", "rgbe8": "image/png"}
DEFAULT_ENCODING = "rgbe8"
DEPTH_MIN, DEPTH_MAX = 1e-4, 1e5
#: rgbe8's depth codes: 0 .. DEPTH_CODES over log(z), BACKGROUND_CODE for +inf.
DEPTH_CODES = (1 << 24) - 2
BACKGROUND_CODE = (1 << 24) - 1
#: rgbe8 mantissas are multiples of this (1: all 8 bits; 2: 7 bits, a quarter fewer bytes).
MANTISSA_STEP = 2


def _stack(faces: np.ndarray) -> np.ndarray:
    return faces.reshape((-1,) + faces.shape[2:])  # (6, N, N, ...) -> (6N, N, ...)


def encode(maps: CubeMaps, encoding: str) -> bytes:
    """Bytes of the maps in ``encoding`` (a key of ENCODINGS)."""
    if encoding == "exr-half":
        return _encode_exr(maps)
    if encoding == "rgbe8":
        return _encode_rgbe8(maps)
    raise ValueError(f"unknown encoding {encoding!r}; choose from {sorted(ENCODINGS)}")


def _encode_exr(maps: CubeMaps) -> bytes:
    gi = _stack(maps.gi.astype(np.float16))
    depth = _stack(maps.depth).astype(np.float16)
    channels = {c: np.ascontiguousarray(gi[..., i]) for i, c in enumerate("RGB")}
    channels["A"] = np.ascontiguousarray(depth)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    # The bindings write to a path only; a private temporary file it is.
    fd, path = tempfile.mkstemp(suffix=".exr")
    os.close(fd)
    try:
        OpenEXR.File(header, channels).write(path)
        with open(path, "rb") as fh:
            return fh.read()
    finally:
        os.unlink(path)


def _rgbe(light: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mantissas, exponents in R) of stacked linear RGB (6N, N, 3), two (6N, N, 3) uint8."""
    light = light.astype(np.float32)
    peak = light.max(axis=-1)
    _, exp = np.frexp(peak)  # peak = mantissa * 2**exp, mantissa in [0.5, 1)
    scale = np.where(peak > 1e-32, 256.0 / np.exp2(exp.astype(np.float64)), 0.0)
    # The decoder reads (m + 0.5) steps: the nearest allowed m to x - 0.5 is unbiased.
    x = light * scale[..., None] - 0.5
    rgb = np.clip(np.round(x / MANTISSA_STEP) * MANTISSA_STEP, 0,
                  256 - MANTISSA_STEP).astype(np.uint8)
    e = np.where(peak > 1e-32, np.clip(exp + 128, 0, 255), 0).astype(np.uint8)
    exp_rgb = np.zeros_like(rgb)
    exp_rgb[..., 0] = e
    return rgb, exp_rgb


def _encode_rgbe8(maps: CubeMaps) -> bytes:
    rgb, exp_rgb = _rgbe(_stack(maps.gi))
    z = _stack(maps.depth).astype(np.float64)
    finite = np.isfinite(z)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (np.log(np.clip(z, DEPTH_MIN, DEPTH_MAX)) - np.log(DEPTH_MIN)) / (
            np.log(DEPTH_MAX) - np.log(DEPTH_MIN))
    code = np.where(finite, np.round(np.nan_to_num(t) * DEPTH_CODES), BACKGROUND_CODE)
    code = code.astype(np.uint32)
    depth_rgb = np.stack([(code >> 16) & 255, (code >> 8) & 255, code & 255], -1).astype(np.uint8)
    blocks = [rgb, exp_rgb, depth_rgb]
    if maps.glossy is not None:
        blocks += _rgbe(_stack(maps.glossy))
    image = np.concatenate(blocks, axis=1)
    ok, png = cv2.imencode(".png", image[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return png.tobytes()
