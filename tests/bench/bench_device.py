"""Render devices: what Cycles sees here, and one node rendered on the CPU and on each GPU found.

The demo scene's root node, six 64 px faces at 64 samples (denoised), after a warm-up render of
the same node on the same device (kernels compiled, BVH built). Until this runs on a machine
with a GPU, the GPU rows say unmeasured.
"""

from __future__ import annotations

import time

from addon.core.settings import BakeSettings

from common import demo_store, table, write

SETTINGS = BakeSettings(resolution=64, samples=64, denoise=True)


def node_seconds(scene, centre) -> float:
    from addon.blender import render
    with render.render_setup(scene, SETTINGS) as face_camera:
        render.render_node(scene, *face_camera, centre, SETTINGS)  # warm-up
        t0 = time.perf_counter()
        render.render_node(scene, *face_camera, centre, SETTINGS)
        return time.perf_counter() - t0


def main() -> dict:
    import platform
    import bpy
    from addon.blender import device, scene_query
    from addon.core.octree import Octree
    blend, _ = demo_store()
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    scene = bpy.context.scene
    centre = Octree(*scene_query.scene_bounds(scene), 1).node_centre(1)
    found = device.available()
    result = {"machine": platform.node(), "devices": found, "seconds": {}}
    device.select("cpu")
    cpu = node_seconds(scene, centre)
    result["seconds"]["CPU"] = cpu
    rows = [["CPU", f"{cpu:.2f}", "1.00x"]]
    for backend in found:
        device.select(backend.lower())
        t = node_seconds(scene, centre)
        result["seconds"][device.DESCRIPTION] = t
        rows.append([device.DESCRIPTION, f"{t:.2f}", f"{cpu / t:.2f}x"])
    device.select("cpu")
    if not found:
        rows.append(["GPU", "unmeasured", "no GPU on this machine (Cycles sees none)"])
    lines = ["# Render devices", "", __doc__.strip(), "",
             f"Cycles sees: {', '.join(f'{b} ({len(n)})' for b, n in found.items()) or 'CPU only'}.",
             "", *table(["device", "seconds per node", "speed-up over CPU"], rows)]
    write("device", result, lines)
    return result
