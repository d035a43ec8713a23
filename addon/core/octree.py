"""Octree over the scene bounds: node keys (locational codes), point location, node boxes.

A node is (level, i, j, k) with 0 <= i, j, k < 2**level. Its key is a locational code: a tag bit
at position 3 * level above the Morton interleaving of i, j, k (bit 3b of the code is bit b of i,
bit 3b + 1 of j, bit 3b + 2 of k). The root's key is 1; the parent of a key is key >> 3.

The paper's equation 1 (K = Px/Lx 2^3(d-1) + Py/Ly 2^2(d-1) + Pz/Lz 2^(d-1)) is not a key: it mixes
unfloored fractions, so distinct nodes collide and one node gets many keys. The locational code
is collision-free, integer, and gives parent and children by shifts.

Cell boundaries are computed in one way only, ``boundary(t) = min + size * t`` with the exact
dyadic fraction t = i / 2**level, so a boundary shared by levels is bit-identical at every level,
node boxes nest exactly, and :meth:`Octree.locate` puts every float64 point in exactly the cell
whose half-open box [lo, hi) holds it (the last cell along an axis also holds the max face).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .tolerances import MAX_LEVEL

#: Index returned by :meth:`Octree.locate` for points outside the root box (or NaN).
OUTSIDE = -1

#: The 26 neighbour offsets (di, dj, dk), in lexicographic order, without (0, 0, 0).
NEIGHBOUR_OFFSETS = tuple(o for o in itertools.product((-1, 0, 1), repeat=3) if o != (0, 0, 0))


def _check_level(level: int) -> int:
    level = int(level)
    if not 0 <= level <= MAX_LEVEL:
        raise ValueError(f"octree level {level} is outside 0..{MAX_LEVEL}")
    return level


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Insert two zero bits above each of the low 21 bits: b -> 00b per bit (uint64)."""
    v = v.astype(np.uint64) & np.uint64(0x1F_FFFF)
    for shift, mask in ((32, 0x1F_0000_0000_FFFF), (16, 0x1F_0000_FF00_00FF),
                        (8, 0x100F_00F0_0F00_F00F), (4, 0x10C3_0C30_C30C_30C3),
                        (2, 0x1249_2492_4924_9249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def _compact_bits(v: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_spread_bits`: keep every third bit, packed (uint64)."""
    v = v.astype(np.uint64) & np.uint64(0x1249_2492_4924_9249)
    for shift, mask in ((2, 0x10C3_0C30_C30C_30C3), (4, 0x100F_00F0_0F00_F00F),
                        (8, 0x1F_0000_FF00_00FF), (16, 0x1F_0000_0000_FFFF), (32, 0x1F_FFFF)):
        v = (v ^ (v >> np.uint64(shift))) & np.uint64(mask)
    return v


def encode_keys(level: int, ijk: np.ndarray) -> np.ndarray:
    """Locational codes of many nodes of one level.

    Parameters
    ----------
    level : int
    ijk : (n, 3) integer array, each in 0 .. 2**level - 1

    Returns
    -------
    keys : (n,) int64
    """
    level = _check_level(level)
    ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    if ijk.size and (ijk.min() < 0 or ijk.max() >= 1 << level):
        raise ValueError(f"node index outside 0..{(1 << level) - 1} at level {level}")
    code = (_spread_bits(ijk[:, 0]) | (_spread_bits(ijk[:, 1]) << np.uint64(1))
            | (_spread_bits(ijk[:, 2]) << np.uint64(2)))
    return (code | (np.uint64(1) << np.uint64(3 * level))).astype(np.int64)


def encode_key(level: int, i: int, j: int, k: int) -> int:
    """Locational code of node (level, i, j, k)."""
    return int(encode_keys(level, np.array([[i, j, k]]))[0])


def key_level(key: int) -> int:
    """Level of a node key; ValueError for a value that is not a valid key."""
    key = int(key)
    if key < 1:
        raise ValueError(f"node key {key} is not positive")
    bits = key.bit_length() - 1
    if bits % 3:
        raise ValueError(f"node key {key} has no level tag bit at a multiple of 3")
    return _check_level(bits // 3)


def decode_key(key: int) -> tuple[int, int, int, int]:
    """(level, i, j, k) of a node key."""
    level = key_level(key)
    code = np.array([int(key) ^ (1 << 3 * level)], dtype=np.uint64)
    i, j, k = (int(_compact_bits(code >> np.uint64(s))[0]) for s in (0, 1, 2))
    return level, i, j, k


def parent_key(key: int) -> int:
    """Key of the parent node; ValueError for the root."""
    if key_level(key) == 0:
        raise ValueError("the root has no parent")
    return int(key) >> 3


def children_keys(key: int) -> list[int]:
    """Keys of the 8 children, ordered by the child's octant bits (i low, then j, then k)."""
    if key_level(key) == MAX_LEVEL:
        raise ValueError(f"nodes at level {MAX_LEVEL} have no children")
    return [(int(key) << 3) | octant for octant in range(8)]


def path_keys(key: int) -> list[int]:
    """Keys from the root down to and including ``key``."""
    level = key_level(key)
    return [int(key) >> 3 * (level - lv) for lv in range(level + 1)]


def neighbour_keys(key: int) -> list[int]:
    """Keys of the up to 26 same-level neighbours that lie inside the root (faces, edges, corners)."""
    level, i, j, k = decode_key(key)
    n = 1 << level
    return [encode_key(level, i + di, j + dj, k + dk) for di, dj, dk in NEIGHBOUR_OFFSETS
            if 0 <= i + di < n and 0 <= j + dj < n and 0 <= k + dk < n]


@dataclass(frozen=True)
class Octree:
    """The bounds box of the scene and the maximum depth of the tree.

    Parameters
    ----------
    bounds_min, bounds_max : (3,) float
        Axis-aligned root box in Blender world space. An axis may have zero thickness.
    depth : int
        Level of the leaves, 0 .. MAX_LEVEL.
    """

    bounds_min: tuple[float, float, float]
    bounds_max: tuple[float, float, float]
    depth: int

    def __post_init__(self):
        lo = np.asarray(self.bounds_min, dtype=np.float64).reshape(3)
        hi = np.asarray(self.bounds_max, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("octree bounds must be finite")
        if np.any(hi < lo):
            raise ValueError(f"octree bounds max {hi.tolist()} is below min {lo.tolist()}")
        _check_level(self.depth)
        object.__setattr__(self, "bounds_min", tuple(float(v) for v in lo))
        object.__setattr__(self, "bounds_max", tuple(float(v) for v in hi))

    @property
    def min(self) -> np.ndarray:
        return np.array(self.bounds_min, dtype=np.float64)

    @property
    def size(self) -> np.ndarray:
        return np.array(self.bounds_max, dtype=np.float64) - self.min

    def boundary(self, level: int, index) -> np.ndarray:
        """World coordinate of cell boundaries ``index`` (0 .. 2**level) at ``level``, per axis.

        index : (..., 3) integers; returns (..., 3) float64. The one formula for all boundaries.
        """
        t = np.asarray(index, dtype=np.float64) / float(1 << _check_level(level))
        hi = np.array(self.bounds_max)
        # min + size * t can round past max; clamping keeps boundaries monotonic and makes the
        # last one exactly max, so the root box is [min, max] to the bit.
        return np.where(t >= 1.0, hi, np.minimum(self.min + self.size * t, hi))

    def locate(self, points, level: int | None = None) -> np.ndarray:
        """Cell indices of points at ``level`` (the leaves by default).

        Parameters
        ----------
        points : (n, 3) float64
        level : int, optional

        Returns
        -------
        ijk : (n, 3) int64
            Cell indices; along an axis of zero thickness every point is in cell 0. Rows of points outside the root box, or with a NaN coordinate, are all OUTSIDE (-1).
        """
        level = self.depth if level is None else _check_level(level)
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        lo, size, n = self.min, self.size, 1 << level
        inside = np.all((p >= lo) & (p <= np.array(self.bounds_max)), axis=1)  # False for NaN
        scale = np.divide(float(n), size, out=np.zeros(3), where=size > 0)
        with np.errstate(invalid="ignore"):
            guess = ((p - lo) * scale).astype(np.int64)  # truncation = floor inside the box
        np.clip(guess, 0, n - 1, out=guess)
        # The scaling above may round across a boundary; settle each coordinate against the
        # boundaries themselves so that locate agrees with node_box bit for bit.
        hi = np.array(self.bounds_max)

        def bound(index):  # boundary() for index < n, which is all the settling needs
            return np.minimum(lo + size * (index * (1.0 / n)), hi)

        guess -= (p < bound(guess)) & (guess > 0)
        guess += (p >= bound(guess + 1)) & (guess < n - 1)
        guess[:, size == 0] = 0  # a flat axis has one cell, which holds the plane
        guess[~inside] = OUTSIDE
        return guess

    def locate_point_key(self, point) -> int:
        """Leaf key of one point, 0 when it is outside: :meth:`locate_keys` for a single point in
        plain Python floats (the same IEEE double operations, without numpy's per-call cost on
        a request's hot path)."""
        n = 1 << self.depth
        lo, hi = self.bounds_min, self.bounds_max
        code = 0
        for axis in range(3):
            p = float(point[axis])
            if not lo[axis] <= p <= hi[axis]:  # False for NaN too
                return 0
            size = hi[axis] - lo[axis]
            if size == 0:
                continue
            g = min(max(int((p - lo[axis]) * (n / size)), 0), n - 1)
            if g > 0 and p < min(lo[axis] + size * (g * (1.0 / n)), hi[axis]):
                g -= 1
            elif g < n - 1 and p >= min(lo[axis] + size * ((g + 1) * (1.0 / n)), hi[axis]):
                g += 1
            for bit in range(self.depth):
                code |= ((g >> bit) & 1) << (3 * bit + axis)
        return code | (1 << 3 * self.depth)

    def locate_keys(self, points, level: int | None = None) -> np.ndarray:
        """Node keys of points at ``level`` (leaves by default): (n,) int64, 0 for outside points."""
        level = self.depth if level is None else _check_level(level)
        ijk = self.locate(points, level)
        keys = np.zeros(len(ijk), dtype=np.int64)
        ok = ijk[:, 0] != OUTSIDE
        keys[ok] = encode_keys(level, ijk[ok])
        return keys

    def node_box(self, key: int) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) corners of a node's box, each (3,) float64."""
        level, i, j, k = decode_key(key)
        ijk = np.array([i, j, k])
        return self.boundary(level, ijk), self.boundary(level, ijk + 1)

    def node_centre(self, key: int) -> np.ndarray:
        """Centre of a node's box, (3,) float64."""
        lo, hi = self.node_box(key)
        return 0.5 * (lo + hi)

    def node_diagonal(self, key: int) -> float:
        """Length of the diagonal of a node's box (L_BBD of the paper's equation 3)."""
        lo, hi = self.node_box(key)
        return float(np.linalg.norm(hi - lo))

    def level_keys(self, level: int) -> np.ndarray:
        """All keys of one level, (8**level,) int64 in Morton order."""
        level = _check_level(level)
        return np.arange(1 << 3 * level, dtype=np.int64) | np.int64(1 << 3 * level)

    def leaf_path(self, point) -> list[int]:
        """Keys from the root to the leaf holding ``point``; ValueError when it is outside."""
        leaf = int(self.locate_keys(np.asarray(point, dtype=np.float64).reshape(1, 3))[0])
        if leaf == 0:
            raise ValueError(f"point {list(np.ravel(point))} is outside the octree bounds")
        return path_keys(leaf)
