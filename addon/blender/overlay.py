"""Viewport overlay: the octree's node boxes coloured by status (geometry from addon.core).

Never registered in background mode, where GPU drawing is not available.
"""

import time

import bpy

from ..core import overlay as core_overlay
from ..core.store import INDEX_NAME, Store
from . import operators

_handle = None
_cache = {"key": None, "batch": None, "time": 0.0}
_report_cache = {"key": None, "report": None, "time": 0.0}
#: The overlay's lines and the panel's store report are read from the store at most this often
#: (a panel is drawn on every redraw).
REFRESH_SECONDS = 2.0


def statuses(context, max_level: int):
    """Statuses of the nodes of levels 0 .. ``max_level`` (what the overlay draws) and the
    heat of visited leaves, from the store in the output folder (empty when there is none)."""
    out = operators.output_dir(context)
    if not (out / INDEX_NAME).is_file():
        return {}, {}
    with Store(out) as store:
        light = store.meta.get("light_key")
        return (store.statuses(light, max_level) if light else {}), store.visited()


def store_report(context) -> dict | None:
    """What the panel shows of the store: node counts by status, moved capture points, and
    the node at the 3D cursor (key, status, skip reason, capture point). None: no store yet."""
    out = operators.output_dir(context)
    key = (str(out), tuple(context.scene.cursor.location), context.scene.gimap.overlay_level)
    if _report_cache["key"] == key and time.monotonic() - _report_cache["time"] < REFRESH_SECONDS:
        return _report_cache["report"]
    report = _read_report(context, out)
    _report_cache.update(key=key, report=report, time=time.monotonic())
    return report


def _read_report(context, out) -> dict | None:
    if not (out / INDEX_NAME).is_file():
        return None
    with Store(out) as store:
        light = store.meta.get("light_key")
        counts = store.counts(light) if light else {}
        nodes = store.nodes()
        moved = sum(store.is_moved(n) for n in nodes)
        tree = store.tree
        cursor = None
        leaf = tree.locate_point_key(tuple(context.scene.cursor.location))
        if leaf:
            level = min(context.scene.gimap.overlay_level, tree.depth)
            key = leaf >> 3 * (tree.depth - level)
            node = store.node(key)
            cursor = {"key": key, "level": level,
                      "status": store.status(key, light) if light else "missing",
                      "reason": node.skip_reason if node else None,
                      "moved": bool(node and store.is_moved(node)),
                      "centre": node.centre if node else tuple(tree.node_centre(key))}
    return {"counts": counts, "moved": moved, "cursor": cursor}


def _batch(context):
    import gpu
    from gpu_extras.batch import batch_for_shader
    g = context.scene.gimap
    tree = operators.scene_tree(context)
    key = (tree, g.overlay_level, g.output_dir)
    if _cache["key"] == key and time.monotonic() - _cache["time"] < REFRESH_SECONDS:
        return _cache["batch"]
    status, heat = statuses(context, g.overlay_level)
    hot = max(heat.values()) // 2 + 1 if heat else None
    vertices, colors, _ = core_overlay.box_lines(tree, status, g.overlay_level, heat, hot)
    shader = gpu.shader.from_builtin("SMOOTH_COLOR")
    batch = batch_for_shader(shader, "LINES", {"pos": vertices.tolist(),
                                               "color": colors.tolist()})
    _cache.update(key=key, batch=(shader, batch), time=time.monotonic())
    return shader, batch


def draw():
    context = bpy.context
    scene = context.scene
    if scene is None or not hasattr(scene, "gimap") or not scene.gimap.show_overlay:
        return
    import gpu
    try:
        shader, batch = _batch(context)
    except (ValueError, KeyError):
        return  # no geometry for bounds yet
    gpu.state.blend_set("ALPHA")
    gpu.state.line_width_set(1.5)
    batch.draw(shader)
    gpu.state.blend_set("NONE")


def register():
    global _handle
    if bpy.app.background or _handle is not None:
        return
    _handle = bpy.types.SpaceView3D.draw_handler_add(draw, (), "WINDOW", "POST_VIEW")


def unregister():
    global _handle
    if _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, "WINDOW")
        _handle = None
    _cache.update(key=None, batch=None, time=0.0)
