"""The scene for the viewer: Blender's bundled glTF exporter writes the store's scene.glb."""

from __future__ import annotations

from pathlib import Path

import bpy

from ..core.atomic import atomic_path
from ..core.store import GLTF_NAME


def export_gltf(store_root, scene=None) -> Path:
    """Export the scene with Blender's bundled glTF exporter (lights included) to scene.glb."""
    path = Path(store_root) / GLTF_NAME
    with atomic_path(path) as tmp:
        glb = tmp.with_suffix(".glb")  # the exporter insists on the extension
        bpy.ops.export_scene.gltf(filepath=str(glb), export_format="GLB", export_lights=True,
                                  export_cameras=True, export_apply=True, use_selection=False)
        glb.replace(tmp)
    return path
