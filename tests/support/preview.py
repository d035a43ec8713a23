"""PNG previews of node maps: the six faces in a cross, tone-mapped GI beside depth."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from addon.core.cube import FACE_NAMES

#: Cross layout (row, col) of each face in a 3 x 4 grid: the sides in the middle row in the order
#: a viewer turning right meets them (-X, +Y, +X, -Y), +Z above and -Z below +Y, so that
#: neighbouring faces share their edges.
CROSS = {"-X": (1, 0), "+Y": (1, 1), "+X": (1, 2), "-Y": (1, 3), "+Z": (0, 1), "-Z": (2, 1)}


def tonemap(rgb: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """Reinhard tone mapping and sRGB-ish gamma of linear RGB, to uint8."""
    x = np.nan_to_num(np.asarray(rgb, dtype=np.float32) * exposure, nan=0.0, posinf=1e4)
    x = np.clip(x / (1.0 + x), 0.0, 1.0) ** (1 / 2.2)
    return (x * 255 + 0.5).astype(np.uint8)


def depth_gray(depth: np.ndarray) -> np.ndarray:
    """Depth as gray uint8 (near bright), background black; one scale over the whole array."""
    d = np.asarray(depth, dtype=np.float64)
    finite = np.isfinite(d)
    out = np.zeros(d.shape + (3,), dtype=np.uint8)
    if finite.any():
        lo, hi = d[finite].min(), d[finite].max()
        g = 1.0 - (d - lo) / (hi - lo if hi > lo else 1.0)
        out[finite] = (np.clip(g[finite], 0, 1) * 200 + 55).astype(np.uint8)[:, None]
    return out


def cross_image(faces: np.ndarray) -> np.ndarray:
    """(6, N, N, 3) uint8 faces in FACE_NAMES order to a (3N, 4N, 3) cross."""
    n = faces.shape[1]
    img = np.full((3 * n, 4 * n, 3), 32, dtype=np.uint8)
    for f, name in enumerate(FACE_NAMES):
        r, c = CROSS[name]
        img[r * n:(r + 1) * n, c * n:(c + 1) * n] = faces[f]
    return img


def write_preview(path, gi: np.ndarray, depth: np.ndarray, exposure: float = 1.0,
                  scale: int = 4) -> Path:
    """Write GI (top) and depth (bottom) crosses of one node to a PNG, upscaled for viewing."""
    top = cross_image(tonemap(gi, exposure))
    bottom = cross_image(depth_gray(depth))
    img = np.concatenate([top, bottom], axis=0)
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img[:, :, ::-1])
    return path
