"""The scene for the viewer: Blender's bundled glTF exporter writes the store's scene.glb."""

from __future__ import annotations

from pathlib import Path

import bpy

from ..core.atomic import atomic_path
from ..core.store import GLTF_NAME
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
