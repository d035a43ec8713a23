"""What the scene is: its bounds, and where a node may be captured (ray queries).

Ray queries go through ``scene.ray_cast``, one ray per call (the Python API has no batched form);
the capture-point tests need a few dozen rays per point, so that is cheap enough.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core import octree as oct, planning, skipping
from ..core.tolerances import CAPTURE_GRID_STEPS, INVALID_BACKFACE_RATIO, VALIDITY_RAYS


def view_layer_of(scene):
    """The view layer renders use: the active one for the context's scene, else the first."""
    return bpy.context.view_layer if bpy.context.scene == scene else scene.view_layers[0]


def scene_diagonal(scene) -> float:
    lo, hi = scene_bounds(scene)
    return float(np.linalg.norm(np.subtract(hi, lo))) or 1.0


def scene_bounds(scene, obj_name: str | None = None) -> tuple[tuple, tuple]:
    """World-space bounds of the scene's visible meshes, or of one (box) object."""
    if obj_name:
        obj = scene.objects.get(obj_name)
        if obj is None:
            raise KeyError(obj_name)
        objects = [obj]
    else:
        objects = [o for o in scene.objects if o.type == "MESH" and o.visible_get()]
    corners = [tuple(o.matrix_world @ _vec(c)) for o in objects for c in o.bound_box]
    if not corners:
        raise ValueError("the scene has no mesh to take bounds from")
    pts = np.array(corners)
    return tuple(pts.min(axis=0)), tuple(pts.max(axis=0))


def _vec(c):
    from mathutils import Vector
    return Vector(c)


# -- validity --------------------------------------------------------------------------------

def ray_stats(scene, points, n_rays: int = VALIDITY_RAYS) -> tuple[np.ndarray, np.ndarray]:
    """Back-face ratio and nearest front-face distance of rays from each point (scene.ray_cast),
    two (n,) float64 arrays (see skipping.ray_stats)."""
    from mathutils import Vector
    depsgraph = bpy.context.evaluated_depsgraph_get()
    dirs = planning.sphere_directions(n_rays)
    hit = np.zeros((len(points), n_rays), dtype=bool)
    back = np.zeros_like(hit)
    dist = np.full(hit.shape, np.inf)
    # scene.ray_cast takes one ray per call; there is no batched form in the Python API.
    for i, p in enumerate(points):
        origin = Vector(tuple(float(v) for v in p))
        for j, d in enumerate(dirs):
            direction = Vector(tuple(d))
            ok, location, normal, *_ = scene.ray_cast(depsgraph, origin, direction)
            if ok:
                hit[i, j] = True
                back[i, j] = normal.dot(direction) > 0
                dist[i, j] = (location - origin).length
    return skipping.ray_stats(hit, back, dist)


def capture_point(scene, tree: oct.Octree, key: int):
    """Where to capture a node: (point, None) with the box centre when it is valid, else the
    nearest valid point of a grid inside the box; (None, reason) when no point is valid."""
    lo, hi = tree.node_box(key)
    size = hi - lo
    centre = tree.node_centre(key)
    ratio, nearest = ray_stats(scene, [centre])
    if skipping.valid_capture(ratio, nearest, size)[0]:
        return centre, None
    # One candidate at a time, nearest first: most moved points are found in a few tries.
    for point in skipping.capture_candidates(lo, hi, CAPTURE_GRID_STEPS):
        r, d = ray_stats(scene, [point])
        if skipping.valid_capture(r, d, size)[0]:
            return point, None
    if ratio[0] > INVALID_BACKFACE_RATIO:
        why = f"inside geometry ({ratio[0]:.0%} of rays from its centre hit back faces)"
    else:
        why = f"too close to a surface ({nearest[0]:.3g} m from its centre)"
    return None, f"{why}, and so is every other point tried inside it"
