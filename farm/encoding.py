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
- Maps with GI bases (the manifest's ``bases``) carry the rest's GI where the GI goes and each
  listed light's basis after the rest: in rgbe8 two more runs each (mantissas, exponents), in
  exr-half the layers ``basis0``, ``basis1``, ... (R, G, B).
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
import OpenEXR

from addon.core import bases, publish, rgbe8
from addon.core.exr import CubeMaps
from addon.core.rgbe8 import BACKGROUND_CODE, DEPTH_CODES, DEPTH_MAX, DEPTH_MIN, MANTISSA_STEP  # noqa: F401

ENCODINGS = {"exr-half": "image/x-exr", "rgbe8": "image/png"}
DEFAULT_ENCODING = "rgbe8"
_stack = rgbe8.stack


def encode(maps: CubeMaps, encoding: str) -> bytes:
    """Bytes of the maps in ``encoding`` (a key of ENCODINGS)."""
    if encoding == "exr-half":
        return _encode_exr(maps)
    if encoding == "rgbe8":
        return _encode_rgbe8(maps)
    raise ValueError(f"unknown encoding {encoding!r}; choose from {sorted(ENCODINGS)}")


def _encode_exr(maps: CubeMaps) -> bytes:
    rest, lights = bases.transport(maps)
    gi = _stack(rest.astype(np.float16))
    depth = _stack(maps.depth).astype(np.float16)
    channels = {c: np.ascontiguousarray(gi[..., i]) for i, c in enumerate("RGB")}
    channels["A"] = np.ascontiguousarray(depth)
    for i, basis in enumerate(lights):  # the manifest's bases, in its order
        layer = _stack(basis.astype(np.float16))
        channels.update({f"basis{i}.{c}": np.ascontiguousarray(layer[..., k])
                         for k, c in enumerate("RGB")})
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


def _encode_rgbe8(maps: CubeMaps) -> bytes:
    # One encoder for the farm and the add-on's Publish for Web (addon/core/rgbe8.py).
    return publish.encode_maps(maps)
