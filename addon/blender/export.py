"""The scene for the viewer: Blender's bundled glTF exporter writes the store's scene.glb, and
Cycles renders the world (the sky seen through windows) into world.exr."""

from __future__ import annotations

from pathlib import Path

import bpy

from ..core.atomic import atomic_path
from ..core.exr import CubeMaps, write_cube_exr
from ..core.settings import BakeSettings
from ..core.store import GLTF_NAME, WORLD_NAME
from .scene_query import excluded


def export_gltf(store_root, scene=None, exclude=()) -> Path:
    """Export the scene with Blender's bundled glTF exporter (lights included) to scene.glb.

    What Cycles renders is what is exported: renderable objects only, never the objects in
    ``exclude`` (the bounds box).
    """
    scene = scene or bpy.context.scene
    path = Path(store_root) / GLTF_NAME
    with atomic_path(path) as tmp, excluded(scene, exclude):
        glb = tmp.with_suffix(".glb")  # the exporter insists on the extension
        bpy.ops.export_scene.gltf(filepath=str(glb), export_format="GLB", export_lights=True,
                                  export_cameras=True, export_apply=True, use_selection=False,
                                  use_renderable=True)
        glb.replace(tmp)
    return path


#: The world cube: its faces' size and samples (a sky is smooth; HDRI detail beyond this is lost).
WORLD_SETTINGS = BakeSettings(resolution=64, samples=32, noise_threshold=0.0, max_bounces=0,
                              denoise=False, glossy=False)


def export_world(store_root, scene=None) -> Path | None:
    """Render the world alone (every object hidden) into a cube, WORLD_NAME in the store; None
    (and no file) when the world does not emit."""
    import numpy as np
    from . import render
    scene = scene or bpy.context.scene
    path = Path(store_root) / WORLD_NAME
    if "world" not in render.unrendered_sources(scene):
        path.unlink(missing_ok=True)
        return None
    names = [o.name for o in scene.objects if o.type != "CAMERA"]  # all but the world
    with excluded(scene, names), render.render_setup(scene, WORLD_SETTINGS) as rig:
        faces = [render.render_face(scene, *rig, (0.0, 0.0, 0.0), f, WORLD_SETTINGS,
                                    light_pass="Combined")[0] for f in range(6)]
    n = WORLD_SETTINGS.resolution
    sky = CubeMaps(np.stack(faces).astype(np.float32), np.full((6, n, n), np.inf, np.float32))
    with atomic_path(path) as tmp:
        write_cube_exr(tmp, sky)
    return path
