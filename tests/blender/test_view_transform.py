"""The scene's view transform for the viewer (addon/blender/export.py, export_view): the table
Blender's colour management makes, looked up as the viewer does, gives Blender's own display
colours; the scene's output settings are left as they were."""

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import export, scenes  # noqa: E402
from addon.core import view_lut  # noqa: E402


def blender_display(scene, rgb, tmp_path):
    """Blender's own 8-bit display colours (RGB) of linear ``rgb`` (h, w, 3), through the
    scene's colour management."""
    h, w, _ = rgb.shape
    image = bpy.data.images.new("truth", w, h, float_buffer=True, alpha=False)
    image.pixels.foreach_set(np.concatenate([rgb, np.ones((h, w, 1))], -1)[::-1]
                             .astype(np.float32).ravel())
    with export._png_output(scene):
        image.save_render(str(tmp_path / "truth.png"), scene=scene)
    bpy.data.images.remove(image)
    return cv2.imread(str(tmp_path / "truth.png"))[..., ::-1].astype(np.float64)


def table_of(scene, tmp_path):
    path = export.export_view(tmp_path, scene)
    assert path.name == "view.png" and not list(tmp_path.glob(".*.tmp"))
    return cv2.imread(str(path))[..., ::-1]


def colours(seed=0):
    """Colours over 16 stops, some black: what a frame holds."""
    rng = np.random.default_rng(seed)
    rgb = 2.0 ** rng.uniform(-10.0, 6.0, (48, 48, 3))
    rgb[rng.random((48, 48)) < 0.05] = 0.0
    return rgb


def test_agx_looked_up_in_the_table_is_blenders_agx(tmp_path):
    scenes.reset()
    scene = bpy.context.scene
    scene.view_settings.view_transform = "AgX"
    scene.view_settings.look = "AgX - Punchy"
    rgb = colours()
    punchy = table_of(scene, tmp_path)
    err = np.abs(view_lut.apply(punchy, rgb) - blender_display(scene, rgb, tmp_path))
    assert err.mean() < 0.8 and np.percentile(err, 99) < 3.0, (err.mean(), np.percentile(err, 99))
    # Another look gives another table: the file's look is in it.
    scene.view_settings.look = "None"
    plain = table_of(scene, tmp_path)
    assert np.abs(view_lut.apply(plain, rgb) - blender_display(scene, rgb, tmp_path)).mean() < 0.8
    assert np.abs(plain.astype(float) - punchy).mean() > 5


def test_standard_with_exposure_is_the_srgb_curve_of_the_exposed_colour(tmp_path):
    """Standard is known in closed form: sRGB's curve of the colour times 2^exposure, clipped."""
    scenes.reset()
    scene = bpy.context.scene
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 1.0
    rgb = colours(1)
    lin = np.clip(rgb * 2.0, 0.0, 1.0)
    srgb = 255 * np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    err = np.abs(view_lut.apply(table_of(scene, tmp_path), rgb) - srgb)
    assert err.mean() < 1.0 and np.percentile(err, 95) < 2.0, (err.mean(), np.percentile(err, 95))


def test_the_scene_output_settings_are_kept(tmp_path):
    scenes.reset()
    scene = bpy.context.scene
    im = scene.render.image_settings
    im.media_type = "MULTI_LAYER_IMAGE"
    im.file_format = "OPEN_EXR_MULTILAYER"
    scene.render.dither_intensity = 0.7
    table_of(scene, tmp_path)
    assert (im.media_type, im.file_format, scene.render.dither_intensity) == \
        ("MULTI_LAYER_IMAGE", "OPEN_EXR_MULTILAYER", pytest.approx(0.7))
    assert "gimap_view_lattice" not in bpy.data.images
