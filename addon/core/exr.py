"""The node map file: a multi-part OpenEXR, one part per cube face, written atomically.

Each part is named after its face (+X ... -Z) and holds channels R, G, B (half: the diffuse
indirect light) and Z (float: planar depth, +inf for background); an optional glossy
part, the radiance arriving at the node's centre from each texel's direction (Cycles Combined: the
reflection probe of mirrors and metals), goes in channels glossy.R, glossy.G, glossy.B (half) of
the same parts.

A map baked with bases (addon.core.bases) also holds each basis as a named layer of the same
parts: ``basis.<name>.R``, ``.G``, ``.B`` (half), ``<name>`` being ``rest`` or a dynamic light's
name (dots and all: the channel is what follows the last dot), and ``glossy.basis.<name>.R`` ...
for the glossy part. R, G, B stay the GI of the light state the map was baked for (the bases
composed), so a reader that knows nothing of bases reads the map it always read.

This is the one module of addon.core that uses a package beyond numpy: the OpenEXR bindings, which
the store needs in the add-on and the farm alike (DESIGN.md, "Store"). It never imports bpy.
"""

from __future__ import annotations

import io
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenEXR

from .atomic import atomic_path
from .cube import FACE_NAMES

HALF_MAX = float(np.finfo(np.float16).max)


@dataclass
class Sanitised:
    """Counts of values replaced while sanitising a GI map (all zero for a clean map)."""

    nan: int = 0
    infinite: int = 0
    negative: int = 0
    above_half: int = 0

    @property
    def total(self) -> int:
        return self.nan + self.infinite + self.negative + self.above_half

    def __add__(self, other: "Sanitised") -> "Sanitised":
        return Sanitised(self.nan + other.nan, self.infinite + other.infinite,
                         self.negative + other.negative, self.above_half + other.above_half)


def sanitise_gi(gi: np.ndarray) -> tuple[np.ndarray, Sanitised]:
    """GI as finite, non-negative half floats; what was replaced is counted.

    NaN becomes 0, negatives (denoiser undershoot) become 0, +inf and values above the half-float
    maximum become that maximum.
    """
    gi = np.asarray(gi, dtype=np.float32)
    nan = np.isnan(gi)
    inf = np.isinf(gi)
    with np.errstate(invalid="ignore"):
        neg = gi < 0
        big = (gi > HALF_MAX) & ~inf
    counts = Sanitised(int(nan.sum()), int(inf.sum()), int((neg & ~inf).sum()), int(big.sum()))
    clean = np.nan_to_num(gi, nan=0.0, posinf=HALF_MAX, neginf=0.0)
    clean = np.clip(clean, 0.0, HALF_MAX)
    return clean.astype(np.float16), counts


def sanitise_depth(depth: np.ndarray) -> tuple[np.ndarray, int]:
    """Depth as float32 with NaN and non-positive values made background (+inf); count replaced."""
    depth = np.asarray(depth, dtype=np.float32).copy()
    with np.errstate(invalid="ignore"):
        bad = np.isnan(depth) | (depth <= 0) | np.isneginf(depth)
    depth[bad] = np.inf
    return depth, int(bad.sum())


@dataclass
class CubeMaps:
    """The maps of one node: gi (6, N, N, 3) float16, depth (6, N, N) float32, glossy or None;
    bases and glossy_bases (basis name -> an array shaped as gi) where baked with bases."""

    gi: np.ndarray
    depth: np.ndarray
    glossy: np.ndarray | None = None
    bases: dict | None = None
    glossy_bases: dict | None = None

    @property
    def resolution(self) -> int:
        return int(self.depth.shape[-1])


def write_cube_exr(path, maps: CubeMaps, header: dict | None = None) -> Sanitised:
    """Write a node's maps to ``path`` atomically; returns what sanitising replaced.

    gi and glossy are sanitised to finite non-negative half floats, depth to float32 with
    background as +inf, so a bad render never reaches a served map.
    """
    n = maps.resolution
    if maps.gi.shape != (6, n, n, 3) or maps.depth.shape != (6, n, n):
        raise ValueError(f"cube maps must be (6, N, N, 3) and (6, N, N), got {maps.gi.shape} "
                         f"and {maps.depth.shape}")
    gi, report = sanitise_gi(maps.gi)
    depth, _ = sanitise_depth(maps.depth)
    layers = {}  # layer prefix -> sanitised (6, N, N, 3) half floats
    named = [("glossy.", {"": maps.glossy} if maps.glossy is not None else {}),
             ("basis.", maps.bases or {}), ("glossy.basis.", maps.glossy_bases or {})]
    for prefix, arrays in named:
        for basis, values in arrays.items():
            if np.shape(values) != gi.shape:
                raise ValueError(f"layer {prefix}{basis} is shaped {np.shape(values)}, the GI "
                                 f"{gi.shape}")
            layers[f"{prefix}{basis}." if basis else prefix], extra = sanitise_gi(values)
            report = report + extra
    parts = []
    for f, name in enumerate(FACE_NAMES):
        channels = {c: np.ascontiguousarray(gi[f, :, :, i]) for i, c in enumerate("RGB")}
        channels["Z"] = np.ascontiguousarray(depth[f])
        for prefix, values in layers.items():
            channels.update({f"{prefix}{c}": np.ascontiguousarray(values[f, :, :, i])
                             for i, c in enumerate("RGB")})
        part_header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        part_header.update(header or {})
        parts.append(OpenEXR.Part(part_header, channels, name))
    with atomic_path(path) as tmp:
        OpenEXR.File(parts).write(str(tmp))
    return report


def cube_exr_bytes(maps: CubeMaps) -> tuple[bytes, Sanitised]:
    """The map file of ``maps`` as bytes (what write_cube_exr writes), and what was sanitised."""
    # The bindings write to a path only: a private temporary file it is.
    fd, path = tempfile.mkstemp(suffix=".exr", prefix="gimap_maps_")
    os.close(fd)
    try:
        report = write_cube_exr(path, maps)
        with open(path, "rb") as fh:
            return fh.read(), report
    finally:
        os.unlink(path)


def read_cube_exr_bytes(data: bytes, name: str = "the maps") -> CubeMaps:
    """read_cube_exr for the bytes of a map file (a render result, a task's reference)."""
    return read_cube_exr(io.BytesIO(data), name)


def read_cube_exr(path, name: str | None = None) -> CubeMaps:
    """Read a node's maps; ValueError naming what is wrong for a file of another layout.

    path : a file path, or a binary file object (then ``name`` names it in errors)
    """
    if not isinstance(path, io.IOBase):
        path = Path(path)
    where = name or f"the map {path}"
    try:
        exr = OpenEXR.File(path if isinstance(path, io.IOBase) else str(path),
                           separate_channels=True)
    except Exception as err:  # the bindings raise bare RuntimeErrors for any unreadable file
        raise ValueError(f"cannot read {where}: {err}") from None
    by_name = {p.name(): p for p in exr.parts}
    missing = [f for f in FACE_NAMES if f not in by_name]
    if missing:
        raise ValueError(f"{where} lacks the face parts {missing}")
    gi, depth, glossy = [], [], []
    layers = None  # prefix -> [per face]; the layers of the first face, which every face needs
    for name in FACE_NAMES:
        ch = by_name[name].channels
        if not all(c in ch for c in "RGBZ"):
            raise ValueError(f"face {name} of {where} lacks one of the channels R, G, B, Z")
        gi.append(np.stack([ch[c].pixels for c in "RGB"], axis=-1))
        depth.append(ch["Z"].pixels)
        if "glossy.R" in ch:
            glossy.append(np.stack([ch[f"glossy.{c}"].pixels for c in "RGB"], axis=-1))
        prefixes = sorted({c[:-1] for c in ch if c.endswith(".R") and c.startswith(_BASES)})
        if layers is None:
            layers = {p: [] for p in prefixes}
        elif sorted(layers) != prefixes:
            raise ValueError(f"face {name} of {where} has other basis layers than face +X")
        for p in prefixes:
            if not all(f"{p}{c}" in ch for c in "RGB"):
                raise ValueError(f"layer {p[:-1]} of face {name} of {where} lacks R, G or B")
            layers[p].append(np.stack([ch[f"{p}{c}"].pixels for c in "RGB"], axis=-1))
    bases = {p[len("basis."):-1]: np.stack(v).astype(np.float16)
             for p, v in layers.items() if p.startswith("basis.")}
    glossy_bases = {p[len("glossy.basis."):-1]: np.stack(v).astype(np.float16)
                    for p, v in layers.items() if p.startswith("glossy.basis.")}
    return CubeMaps(np.stack(gi).astype(np.float16), np.stack(depth).astype(np.float32),
                    np.stack(glossy).astype(np.float16) if len(glossy) == 6 else None,
                    bases or None, glossy_bases or None)


#: Channel name prefixes of the basis layers.
_BASES = ("basis.", "glossy.basis.")
