"""Line geometry of the viewport overlay: node boxes up to a level, coloured by status.

Pure numpy: the Blender side only uploads the arrays to a GPU batch (LINES primitive).
"""

from __future__ import annotations

import numpy as np

from . import octree as oct

#: RGBA per status; hot nodes are drawn in HOT_COLOR whatever their status.
STATUS_COLORS = {
    "baked": (0.25, 0.85, 0.35, 0.9),
    "missing": (0.6, 0.6, 0.6, 0.35),
    "queued": (0.95, 0.85, 0.2, 0.9),
    "failed": (0.9, 0.2, 0.9, 0.9),
    "skipped-invalid": (0.9, 0.25, 0.2, 0.8),
    "skipped-not-needed": (0.3, 0.5, 0.95, 0.6),
}
HOT_COLOR = (1.0, 0.55, 0.1, 1.0)

#: The 12 edges of a box as pairs of corner indices; corner c has bits (x, y, z) of c.
BOX_EDGES = np.array([(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
                      (0, 4), (1, 5), (2, 6), (3, 7)])
_CORNER_BITS = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)], dtype=np.float64)


def box_lines(tree: oct.Octree, statuses: dict[int, str], max_level: int,
              heat: dict[int, int] | None = None, hot_threshold: int | None = None):
    """Vertices and colours of the boxes of every node of levels 0 .. ``max_level``.

    Parameters
    ----------
    statuses : node key -> status; nodes not listed are "missing"
    heat : node key -> visit count; nodes with heat >= hot_threshold are drawn hot

    Returns
    -------
    vertices : (24 m, 3) float32, pairs of line end points, m boxes
    colors : (24 m, 4) float32
    keys : (m,) int64, the node of each box, in level then Morton order
    """
    max_level = min(int(max_level), tree.depth)
    keys = np.concatenate([tree.level_keys(level) for level in range(max_level + 1)])
    boxes = np.array([tree.node_box(int(k)) for k in keys])  # (m, 2, 3): lo, hi
    lo, hi = boxes[:, 0], boxes[:, 1]
    corners = lo[:, None, :] + _CORNER_BITS[None] * (hi - lo)[:, None, :]  # (m, 8, 3)
    vertices = corners[:, BOX_EDGES.reshape(-1)].reshape(-1, 3).astype(np.float32)
    colors = np.empty((len(keys), 4), dtype=np.float32)
    for i, k in enumerate(keys.tolist()):
        hot = heat is not None and hot_threshold is not None and heat.get(k, 0) >= hot_threshold
        colors[i] = HOT_COLOR if hot else STATUS_COLORS[statuses.get(k, "missing")]
    return vertices, np.repeat(colors, 24, axis=0), keys


def estimate_bake(n_nodes: int, seconds_per_face: float, resolution: int, bases: int = 0,
                  glossy: bool = False, coarse_nodes: int = 0, coarse_factor: int = 1) -> dict:
    """Bake time and disk size of ``n_nodes`` nodes from a calibration render's time per face.

    Disk: six faces of N x N pixels, RGB half + Z float = 10 bytes a pixel, ZIP-compressed to
    about 0.6 of that (measured on the demo scene's maps). ``bases``: the dynamic lights a bake
    with bases renders a basis for; each face is rendered once more per light and for the rest,
    and each basis adds an RGB half layer (6 bytes a pixel) to the node's file. ``glossy``: the
    radiance is stored too, an RGB half layer more, and one more per basis (an upper bound: a
    scene with no glossy material stores none). The calibration render's time already has the
    glossy pass when the settings do. ``coarse_nodes`` of the nodes (those above the leaf
    level) render with ``coarse_factor`` times the calibration's samples (BakeSettings.for_level)
    and count that many times its time: an upper bound, since a render's fixed cost stays (on the
    classroom, 4x the samples took 2.5 to 3x the time).
    """
    layers = 1 + bases if bases else 0
    per_pixel = 10 + 6 * layers + (6 + 6 * layers if glossy else 0)
    renders = n_nodes + coarse_nodes * (coarse_factor - 1)
    return {"seconds": 6.0 * seconds_per_face * renders * (1 + bases),
            "bytes": int(n_nodes * 6 * resolution * resolution * per_pixel * 0.6)}
