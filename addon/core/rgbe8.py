"""The rgbe8 transport encoding of a node's maps (docs/transport.md), in numpy and the standard
library: the farm's writer and the add-on's Publish for Web both write it with this, so a map
published from Blender and one published by the farm are the same bytes.

Layout: an 8-bit RGB PNG, 3N wide and 6N high (the faces stacked in DESIGN.md's order): GI
mantissas, then the shared exponent in R, then the depth as a 24-bit code over log(z); with a
glossy part, its mantissas and exponents follow (5N wide); with GI bases, the GI runs hold the
rest's and each dynamic light's basis follows as two more runs (docs/transport.md). The PNG is written here (zlib, and
per row the filter of the five that gives the smallest sum of absolute values, libpng's
heuristic), so no image library is needed where Blender's Python runs.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

DEPTH_MIN, DEPTH_MAX = 1e-4, 1e5
#: rgbe8's depth codes: 0 .. DEPTH_CODES over log(z), BACKGROUND_CODE for +inf.
DEPTH_CODES = (1 << 24) - 2
BACKGROUND_CODE = (1 << 24) - 1
#: rgbe8 mantissas are multiples of this (1: all 8 bits; 2: 7 bits, a quarter fewer bytes).
MANTISSA_STEP = 2
#: zlib level of the PNG's image data.
COMPRESSION = 6

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def stack(faces: np.ndarray) -> np.ndarray:
    return faces.reshape((-1,) + faces.shape[2:])  # (6, N, N, ...) -> (6N, N, ...)


def rgbe(light: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def depth_code(depth: np.ndarray) -> np.ndarray:
    """The 24-bit depth codes of stacked depths (6N, N) as (6N, N, 3) uint8, big end first."""
    z = depth.astype(np.float64)
    finite = np.isfinite(z)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (np.log(np.clip(z, DEPTH_MIN, DEPTH_MAX)) - np.log(DEPTH_MIN)) / (
            np.log(DEPTH_MAX) - np.log(DEPTH_MIN))
    code = np.where(finite, np.round(np.nan_to_num(t) * DEPTH_CODES), BACKGROUND_CODE)
    code = code.astype(np.uint32)
    return np.stack([(code >> 16) & 255, (code >> 8) & 255, code & 255], -1).astype(np.uint8)


def image(gi: np.ndarray, depth: np.ndarray, glossy: np.ndarray | None = None,
          bases=()) -> np.ndarray:
    """The rgbe8 image (6N, (3 + 2 glossy + 2 len(bases)) N, 3) uint8 RGB of a node's faces
    (6, N, N, 3) / (6, N, N); ``bases``: the dynamic lights' GI bases, in the manifest's order."""
    blocks = [*rgbe(stack(gi)), depth_code(stack(depth))]
    if glossy is not None:
        blocks += rgbe(stack(glossy))
    for basis in bases:
        blocks += rgbe(stack(basis))
    return np.concatenate(blocks, axis=1)


def encode(gi: np.ndarray, depth: np.ndarray, glossy: np.ndarray | None = None,
           bases=()) -> bytes:
    """The rgbe8 PNG of a node's faces."""
    return png(image(gi, depth, glossy, bases))


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _filtered(rgb: np.ndarray) -> bytes:
    """The PNG image data before zlib: each row with its filter byte (filters 0..4, per row the
    one with the least sum of |signed bytes|)."""
    h, w, c = rgb.shape
    x = rgb.reshape(h, w * c).astype(np.int16)
    up = np.vstack([np.zeros((1, w * c), np.int16), x[:-1]])
    left = np.hstack([np.zeros((h, c), np.int16), x[:, :-c]])
    upleft = np.hstack([np.zeros((h, c), np.int16), up[:, :-c]])
    p = left + up - upleft
    pa, pb, pc = np.abs(p - left), np.abs(p - up), np.abs(p - upleft)
    paeth = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, upleft))
    candidates = np.stack([x, x - left, x - up, x - (left + up) // 2, x - paeth]) & 255
    cost = np.abs(candidates.astype(np.uint8).astype(np.int8).astype(np.int32)).sum(axis=2)
    best = np.argmin(cost, axis=0)
    rows = candidates[best, np.arange(h)].astype(np.uint8)
    return np.hstack([best.astype(np.uint8)[:, None], rows]).tobytes()


def png(rgb: np.ndarray) -> bytes:
    """An 8-bit RGB PNG of ``rgb`` (H, W, 3) uint8."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    h, w, c = rgb.shape
    if c != 3:
        raise ValueError(f"an RGB image has 3 channels, not {c}")
    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (_PNG_SIGNATURE + _chunk(b"IHDR", header)
            + _chunk(b"IDAT", zlib.compress(_filtered(rgb), COMPRESSION)) + _chunk(b"IEND", b""))


def png_intact(data: bytes) -> bool:
    """Whether a PNG is whole: its signature, every chunk's CRC-32, an IEND, and image data that
    inflates (zlib's Adler-32) to what its header says for 8-bit RGB."""
    if not data.startswith(_PNG_SIGNATURE):
        return False
    at, idat, header = len(_PNG_SIGNATURE), [], None
    while at + 12 <= len(data):
        (length,) = struct.unpack(">I", data[at:at + 4])
        kind, body = data[at + 4:at + 8], data[at + 8:at + 8 + length]
        if len(body) != length or at + 12 + length > len(data):
            return False
        (crc,) = struct.unpack(">I", data[at + 8 + length:at + 12 + length])
        if zlib.crc32(kind + body) != crc:
            return False
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        at += 12 + length
    else:
        return False
    if header is None or header[2:5] != (8, 2, 0):
        return header is not None  # another layout: the CRCs are all this can check
    try:
        raw = zlib.decompress(b"".join(idat))
    except zlib.error:
        return False
    w, h = header[0], header[1]
    return len(raw) == h * (1 + 3 * w)
