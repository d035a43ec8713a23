"""The scene's view transform (Blender's colour management) as a 3D lookup table for the viewer.

The viewer renders linear light; what a user compares it with is Blender's render through the
file's view transform (AgX, Filmic, Standard, with its look, exposure, gamma and curves). three.js
has an AgX of its own, but it is not Blender's: Blender 4+ forms AgX in E-Gamut over 25 stops
with its own contrast LUT; three's follows the older sRGB formulation over 16.5 stops, and gives
mid-greys about 14% brighter (measured on the classroom: 0.42 against Blender's 0.37 at linear
0.1). So the bake asks Blender itself: the lattice below goes through the file's own colour
management (``Image.save_render``) into ``VIEW_NAME``, and the viewer looks its frame up in it.

Layout: ``SIZE`` points a side. Along each channel point i holds the linear value
``2 ** (LO + (HI - LO) * i / (SIZE - 1))``, point 0 holds 0 (black stays black). The table is an
8-bit RGB image, SIZE wide and SIZE * SIZE tall: the pixel in row ``b * SIZE + g``, column ``r``
is the display (sRGB-encoded) colour of the lattice point (r, g, b), the order of a WebGL 3D
texture's data. Between points the table is interpolated trilinearly in that log2 coordinate,
as the viewer's texture sampler does: on the classroom's frame that is within 0.35 of Blender's
own 8-bit output on average (1.0 at the 99th percentile) at SIZE 49; 33 points gave 0.57 / 1.5.
"""

from __future__ import annotations

import numpy as np

#: Points a side.
SIZE = 49
#: log2 of the linear values at the first and last points (but one: the first is 0): the 25 stops
#: that Blender's AgX and Filmic span (-12.47 to +12.53). Brighter clips to the last point.
LO, HI = -12.5, 12.5


def axis(size: int = SIZE) -> np.ndarray:
    """The linear value of each point along one channel."""
    x = 2.0 ** (LO + (HI - LO) * np.linspace(0.0, 1.0, size))
    x[0] = 0.0
    return x


def lattice(size: int = SIZE) -> np.ndarray:
    """The table's linear inputs as an image, (size * size, size, 3) float32, in its layout."""
    x = axis(size)
    b, g, r = np.meshgrid(x, x, x, indexing="ij")
    return np.stack([r, g, b], axis=-1).reshape(size * size, size, 3).astype(np.float32)


def coordinate(rgb, size: int = SIZE) -> np.ndarray:
    """Where linear ``rgb`` (..., 3) falls in the table, in points (0 .. size - 1) per channel."""
    rgb = np.asarray(rgb, dtype=np.float64)
    with np.errstate(divide="ignore"):
        t = (np.log2(np.maximum(rgb, 0.0)) - LO) / (HI - LO)
    return np.clip(np.nan_to_num(t, nan=0.0, neginf=0.0), 0.0, 1.0) * (size - 1)


def apply(table, rgb) -> np.ndarray:
    """Display colours (0..255, float) of linear ``rgb`` (..., 3): the viewer's lookup in numpy."""
    table = np.asarray(table, dtype=np.float64)
    size = table.shape[1]
    if table.shape != (size * size, size, 3):
        raise ValueError(f"a view table is (size * size, size, 3), not {table.shape}")
    cube = table.reshape(size, size, size, 3)  # [b, g, r]
    t = coordinate(rgb, size)
    i0 = np.minimum(np.floor(t).astype(np.int64), size - 2)
    f = t - i0
    out = np.zeros(t.shape, dtype=np.float64)
    for db in (0, 1):
        for dg in (0, 1):
            for dr in (0, 1):
                w = ((f[..., 2] if db else 1 - f[..., 2]) * (f[..., 1] if dg else 1 - f[..., 1])
                     * (f[..., 0] if dr else 1 - f[..., 0]))
                out += w[..., None] * cube[i0[..., 2] + db, i0[..., 1] + dg, i0[..., 0] + dr]
    return out
