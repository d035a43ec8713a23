"""What the scene is: its bounds, and where a node may be captured (ray queries).

Ray queries go through ``scene.ray_cast``, one ray per call (the Python API has no batched form);
the capture-point tests need a few dozen rays per point, so that is cheap enough.

A bounds object (``--bounds NAME``, the panel's Box) is not part of the scene: its box is taken
whether or not it is hidden, and while a node renders it is hidden from renders and ray casts
(:func:`excluded`), so it neither occludes nor shows up in scene.glb.
"""

from __future__ import annotations

import contextlib

import bpy
import numpy as np

from ..core import octree as oct, planning, skipping
from ..core.tolerances import CAPTURE_GRID_STEPS, INVALID_BACKFACE_RATIO, VALIDITY_RAYS


def view_layer_of(scene):
    """The view layer renders use: the active one for the context's scene, else the first."""
    return bpy.context.view_layer if bpy.context.scene == scene else scene.view_layers[0]


def scene_diagonal(scene) -> float:
    """The visible meshes' bounds diagonal (1 with none: a render of the world alone)."""
    try:
        lo, hi = scene_bounds(scene)
    except ValueError:
        return 1.0
    return float(np.linalg.norm(np.subtract(hi, lo))) or 1.0


def scene_bounds(scene, obj_name: str | None = None) -> tuple[tuple, tuple]:
    """World-space bounds of the scene's visible meshes, or of one (box) object, hidden or not."""
    if obj_name:
        obj = scene.objects.get(obj_name)
        if obj is None:
            raise KeyError(obj_name)
        corners = object_corners(obj)
    else:
        corners = [tuple(o.matrix_world @ _vec(c)) for o in scene.objects
                   if o.type == "MESH" and o.visible_get() for c in o.bound_box]
    if not corners:
        raise ValueError("the scene has no mesh to take bounds from")
    pts = np.array(corners)
    return tuple(pts.min(axis=0)), tuple(pts.max(axis=0))


def world_matrix(obj):
    """An object's world matrix from its own channels and its parents'.

    Blender keeps ``matrix_world`` up to date only for objects the view layer evaluates: for
    one disabled in viewports it stays what it was (often identity, a box at the origin).
    """
    m = obj.matrix_basis.copy()
    if obj.parent is not None:
        m = world_matrix(obj.parent) @ obj.matrix_parent_inverse @ m
    return m


def object_corners(obj) -> list[tuple]:
    """World-space corners of an object's box: evaluated (modifiers included) when the view
    layer shows it, else from its own data and world matrix."""
    if obj.visible_get():
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        return [tuple(evaluated.matrix_world @ _vec(c)) for c in evaluated.bound_box]
    m = world_matrix(obj)
    if obj.type == "MESH" and len(obj.data.vertices):
        return [tuple(m @ v.co) for v in obj.data.vertices]
    return [tuple(m @ _vec(c)) for c in obj.bound_box]


def hidden(obj) -> str | None:
    """How an object is hidden, in words (None: it is visible and renders)."""
    how = []
    if obj.hide_viewport:
        how.append("disabled in viewports")
    elif not obj.visible_get():
        how.append("hidden in the viewport")
    if obj.hide_render:
        how.append("disabled in renders")
    return " and ".join(how) or None


@contextlib.contextmanager
def excluded(scene, names):
    """Hide the named objects from renders and ray casts (and from scene.glb, which exports
    renderable objects) until exit; their flags are put back as they were."""
    objects = [scene.objects[n] for n in names if n in scene.objects]
    saved = [(o, o.hide_viewport, o.hide_render) for o in objects]
    try:
        for o in objects:
            o.hide_viewport = o.hide_render = True
        if objects:
            view_layer_of(scene).update()
        yield
    finally:
        for o, viewport, render in saved:
            o.hide_viewport, o.hide_render = viewport, render
        if objects:
            view_layer_of(scene).update()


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
