"""Camera similarity (the paper's equation 3) and the ranking of up to 3 reference cubes.

The paper writes S = Dist(P0, P1) / L_BBD + Dot(R0, R1) / (|R0| |R1|) and takes the highest S as
the best reference. As printed, S grows with the distance between the cameras, the opposite of
what the text says ("the smaller the difference, the fewer missing pixels"). We use

    S = cos(R0, R1) - Dist(P0, P1) / L_BBD,

which is largest for the same position and direction and falls with either difference, with the
same two terms and the same normalisation by the node's box diagonal.

A cube has no single direction; its "rotation" towards the target camera is the direction from
the cube's centre to the point the camera looks at (its focus point), so R0 is the camera's
forward and R1 = focus - centre: a cube that sees the focus point from the camera's side ranks
above one that sees it from behind.
"""

from __future__ import annotations

import numpy as np

#: The viewer warps with at most this many reference cubes per fragment.
MAX_REFERENCES = 3


def camera_similarity(p0, r0, p1, r1, diagonal: float) -> np.ndarray:
    """Similarity S of camera (p0, r0) and camera (p1, r1); larger is more similar.

    Parameters
    ----------
    p0, p1 : (..., 3) float64 positions
    r0, r1 : (..., 3) float64 viewing directions (any length but zero)
    diagonal : float
        L_BBD, diagonal of the box of the node the cameras are in (> 0).
    """
    p0, r0, p1, r1 = (np.asarray(a, dtype=np.float64) for a in (p0, r0, p1, r1))
    if not diagonal > 0:
        raise ValueError("the node diagonal must be positive")
    cos = np.sum(r0 * r1, axis=-1) / (np.linalg.norm(r0, axis=-1) * np.linalg.norm(r1, axis=-1))
    return cos - np.linalg.norm(p0 - p1, axis=-1) / diagonal


def rank_references(camera_position, camera_forward, centres, diagonal: float,
                    focus_distance: float | None = None) -> np.ndarray:
    """Indices of the best (at most MAX_REFERENCES) cubes for a target camera, best first.

    Parameters
    ----------
    camera_position, camera_forward : (3,) float64
    centres : (m, 3) float64, capture centres of the candidate cubes
    diagonal : float, L_BBD of the camera's current node
    focus_distance : float, optional
        Distance to the point the camera looks at; default half the diagonal.
    """
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    cam = np.asarray(camera_position, dtype=np.float64)
    fwd = np.asarray(camera_forward, dtype=np.float64)
    fwd = fwd / np.linalg.norm(fwd)
    focus = cam + fwd * (0.5 * diagonal if focus_distance is None else focus_distance)
    towards = focus - centres
    # A cube centred on the focus point sees it from every side: count it as aligned.
    degenerate = np.linalg.norm(towards, axis=1) == 0
    towards[degenerate] = fwd
    score = camera_similarity(cam, fwd, centres, towards, diagonal)
    order = np.argsort(-score, kind="stable")  # ties keep the caller's order (current node first)
    return order[:MAX_REFERENCES]
