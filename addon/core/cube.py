"""Cube-face maths: the face table, pixel centres to directions, directions to face texels.

Faces are +X, -X, +Y, -Y, +Z, -Z of Blender world space (Z up). Each face has unit forward,
right and up vectors with right = forward x up, so a camera at the cube centre whose local axes
are (right, up, -forward) is a proper rotation (Blender cameras look down their local -Z).
Pixel (row, col) of an N x N face, row 0 at the top, looks along

    forward + (2 (col + 0.5) / N - 1) right + (1 - 2 (row + 0.5) / N) up.

Continuous texel coordinates put pixel (row, col) over [row, row + 1) x [col, col + 1), so its
centre is (row + 0.5, col + 0.5): texture uv = (col / N, row / N) with v growing downwards.
"""

from __future__ import annotations

import numpy as np

FACE_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")

#: forward, right, up per face, (6, 3, 3) float64: FACE_BASIS[f] = (forward, right, up).
FACE_BASIS = np.array([
    [(1, 0, 0), (0, -1, 0), (0, 0, 1)],    # +X
    [(-1, 0, 0), (0, 1, 0), (0, 0, 1)],    # -X
    [(0, 1, 0), (1, 0, 0), (0, 0, 1)],     # +Y
    [(0, -1, 0), (-1, 0, 0), (0, 0, 1)],   # -Y
    [(0, 0, 1), (1, 0, 0), (0, -1, 0)],    # +Z: looking up from facing +Y, the top is behind
    [(0, 0, -1), (1, 0, 0), (0, 1, 0)],    # -Z: looking down from facing +Y, the top is ahead
], dtype=np.float64)

FORWARD = FACE_BASIS[:, 0]
RIGHT = FACE_BASIS[:, 1]
UP = FACE_BASIS[:, 2]


def camera_rotation(face: int) -> np.ndarray:
    """World-from-camera rotation (3, 3) of a Blender camera looking through ``face``.

    Columns are the camera's local X (right), Y (up) and Z (backwards) in world space.
    """
    return np.stack([RIGHT[face], UP[face], -FORWARD[face]], axis=1)


def pixel_directions(face: int, n: int) -> np.ndarray:
    """Unnormalised directions through the pixel centres of one face, (n, n, 3) float64.

    The forward component of every direction is exactly 1, so ``depth * direction`` is the
    point at planar depth ``depth``.
    """
    s = (np.arange(n, dtype=np.float64) + 0.5) * (2.0 / n)
    x = s - 1.0            # by column
    y = 1.0 - s            # by row
    return (FORWARD[face] + x[None, :, None] * RIGHT[face] + y[:, None, None] * UP[face])


def direction_to_face(d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Face, continuous row and continuous col (in units of N) of directions.

    The face is the direction's major axis; ties go to the first axis in x, y, z order (the
    viewer's shader uses the same rule). Returns (face (n,) int64, y (n,) float64, x (n,) float64)
    with x = d.right / d.forward and y = d.up / d.forward in [-1, 1]; multiply with
    :func:`face_coords_to_texel` for texel coordinates of an N x N face. A zero direction gets
    face -1.
    """
    d = np.asarray(d, dtype=np.float64).reshape(-1, 3)
    a = np.abs(d)
    axis = np.argmax(a, axis=1)  # first maximum: ties broken toward x, then y
    comp = d[np.arange(len(d)), axis]
    face = 2 * axis + (comp < 0)
    fwd = np.abs(comp)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.einsum("ij,ij->i", d, RIGHT[face]) / fwd
        y = np.einsum("ij,ij->i", d, UP[face]) / fwd
    face = np.where(fwd > 0, face, -1)
    return face, y, x


def face_coords_to_texel(y, x, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (row, col) of face coordinates (y up, x right, both in [-1, 1]) on N x N."""
    return (1.0 - np.asarray(y)) * (0.5 * n), (np.asarray(x) + 1.0) * (0.5 * n)


def texel_to_direction(face, row, col, n: int) -> np.ndarray:
    """Unnormalised directions (forward component 1) for continuous texel coordinates, (m, 3)."""
    face = np.asarray(face).reshape(-1)
    x = np.asarray(col, dtype=np.float64).reshape(-1) * (2.0 / n) - 1.0
    y = 1.0 - np.asarray(row, dtype=np.float64).reshape(-1) * (2.0 / n)
    return FORWARD[face] + x[:, None] * RIGHT[face] + y[:, None] * UP[face]


def direction_to_texel(d, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(face, row, col) of directions on N x N faces, continuous coordinates."""
    face, y, x = direction_to_face(d)
    row, col = face_coords_to_texel(y, x, n)
    return face, row, col


def planar_depth(d, face) -> np.ndarray:
    """Distance along each face's forward axis of offsets ``d`` (n, 3): what a depth map stores."""
    d = np.asarray(d, dtype=np.float64).reshape(-1, 3)
    return np.einsum("ij,ij->i", d, FORWARD[np.asarray(face).reshape(-1)])
