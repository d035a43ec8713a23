"""The scene for the viewer: Blender's bundled glTF exporter writes the store's scene.glb,
Cycles renders the world (the sky seen through windows) into world.exr, and Blender's colour
management turns a lattice of colours into the view transform's table, view.png."""

from __future__ import annotations

import contextlib
from pathlib import Path

import bpy

from ..core.atomic import atomic_path
from ..core.exr import CubeMaps, write_cube_exr
from ..core.settings import BakeSettings
from ..core import view_lut
from ..core.store import GLTF_NAME, VIEW_NAME, WORLD_NAME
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
    with excluded(scene, names), render.render_setup(scene, WORLD_SETTINGS) as face_camera:
        faces = [render.render_face(scene, *face_camera, (0.0, 0.0, 0.0), f, WORLD_SETTINGS,
                                    light_pass="Combined")[0] for f in range(6)]
    n = WORLD_SETTINGS.resolution
    sky = CubeMaps(np.stack(faces).astype(np.float32), np.full((6, n, n), np.inf, np.float32))
    with atomic_path(path) as tmp:
        write_cube_exr(tmp, sky)
    return path


@contextlib.contextmanager
def _png_output(scene):
    """The scene's output set to 8-bit RGB PNG through its own view transform, undithered;
    restored on exit (media_type first: Blender 5.0 checks it against file_format)."""
    from .render import restored
    im, r = scene.render.image_settings, scene.render
    wanted = [(im, "media_type", "IMAGE"), (im, "file_format", "PNG"), (im, "color_mode", "RGB"),
              (im, "color_depth", "8"), (im, "color_management", "FOLLOW_SCENE"),
              (r, "dither_intensity", 0.0)]
    wanted = [(o, a, v) for o, a, v in wanted if hasattr(o, a)]
    with restored([(o, a) for o, a, _ in wanted]):
        for owner, attr, value in wanted:
            setattr(owner, attr, value)
        yield


def export_view(store_root, scene=None) -> Path:
    """The scene's view transform (view transform, look, exposure, gamma, curves) as the table
    VIEW_NAME (addon/core/view_lut.py): Blender's own colour management applied to the table's
    lattice, so the viewer shows a frame as Blender would."""
    import numpy as np
    scene = scene or bpy.context.scene
    path = Path(store_root) / VIEW_NAME
    lattice = view_lut.lattice()
    h, w, _ = lattice.shape
    image = bpy.data.images.new("gimap_view_lattice", w, h, float_buffer=True, alpha=False)
    try:
        rgba = np.concatenate([lattice, np.ones((h, w, 1), np.float32)], axis=-1)
        image.pixels.foreach_set(rgba[::-1].ravel())  # Blender's rows go bottom up
        with _png_output(scene), atomic_path(path) as tmp:
            image.save_render(str(tmp), scene=scene)
    finally:
        bpy.data.images.remove(image)
    return path
