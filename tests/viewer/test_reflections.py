"""Mirrors and metals in the viewer reflect what the nodes saw (issue 13): a chrome floor under
a sky coloured by direction shows the sky it reflects, not the black of a metal's missing
diffuse GI."""

import cv2
import numpy as np
import pytest

from helpers import TINY_BAKE, FarmServer, run_farm
from support.preview import tonemap
from support.viewer_page import linear_frame, open_viewer, resting_frame, shot

bpy = pytest.importorskip("bpy")

VIEWPORT = {"width": 320, "height": 240}


def chrome_floor_scene(path):
    """A chrome floor (metallic 1, roughness 0.05) and a white block under a world coloured by
    direction (+X red, +Y green, +Z blue); the camera 0.6 m up looking along +X, 40 degrees
    down at the floor."""
    from addon.blender import scenes
    from support.bpy_scenes import direction_world
    scenes.reset()
    scene = bpy.context.scene
    scenes.cycles_defaults(scene)
    chrome = scenes.material("chrome", (0.9, 0.9, 0.9), roughness=0.05, metallic=1.0)
    white = scenes.material("white", (0.8, 0.8, 0.8))
    scenes.box("floor", (-10, -10, -0.1), (10, 10, 0.0), chrome)
    scenes.box("block", (3.0, 1.0, 0.0), (4.0, 2.0, 1.0), white)
    direction_world(scene, 0.6)
    scenes.camera("Camera", (0.0, 0.0, 0.6), (50.0, 0.0, -90.0), lens=18.0)
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def test_a_chrome_floor_reflects_the_sky(browser, tmp_path, artifacts):
    blend = chrome_floor_scene(tmp_path / "chrome.blend")
    store = tmp_path / "store"
    # The bake's defaults store the radiance (--glossy) where a material is glossy.
    run_farm("bake", blend, "--out", store, *TINY_BAKE, check=True)
    with FarmServer(store, workers=0) as server:
        page = open_viewer(browser, server.base, VIEWPORT)
        assert page.evaluate("Boolean(window.__gimap.client.current.radiance)")
        mirror = shot(page)
        # An app may turn the reflections off (gi.reflections): the floor then takes the GI's
        # rough-lobe term, and shows the sky again once they are back on.
        page.evaluate("window.__gimap.gi.reflections = false")
        without = shot(page)
        page.evaluate("window.__gimap.gi.reflections = true")
        again = shot(page)
        # The GI pass computes the reflections too (viewer/src/gi/material.js): its upsampled
        # frame is the one the march at every fragment gives, to within the edges.
        passed = linear_frame(page)
        # At rest each sample of the mean has the GI at every fragment (gimap.js's atRest): the
        # mean is the one at resolution 1.
        rest_default = resting_frame(page)
        page.evaluate("window.__gimap.setResolution(1)")
        full = linear_frame(page)
        rest_full = resting_frame(page)
        page.evaluate("window.__gimap.setMode('off')")
        black = shot(page)
        page.close()
    cv2.imwrite(str(artifacts / "viewer_chrome_floor_and_off.png"),
                np.concatenate([mirror, without, black], 1))
    h = VIEWPORT["height"]
    lower = slice(int(0.75 * h), None)
    change = np.abs(mirror[lower].astype(int) - without[lower].astype(int)).mean()
    assert change > 10, change
    assert np.abs(mirror[lower].astype(int) - again[lower].astype(int)).mean() < 2
    floor = mirror[lower].reshape(-1, 3).mean(axis=0)  # BGR
    # The floor mirrors the sky up and ahead (+X and +Z: red and blue, no green).
    assert floor.mean() > 40 and floor[2] > floor[1] + 8 and floor[0] > floor[1] + 8, floor
    cv2.imwrite(str(artifacts / "viewer_chrome_floor_pass_and_full.png"),
                cv2.cvtColor(np.hstack([tonemap(passed), tonemap(full)]), cv2.COLOR_RGB2BGR))
    floor_error = np.abs(passed[lower] - full[lower]).mean() / full[lower].mean()
    assert floor_error < 0.03, floor_error
    rest_error = np.abs(rest_default - rest_full).mean() / rest_full.mean()
    print("the chrome floor from the GI pass, moving and at rest, against resolution 1:",
          floor_error, rest_error)
    assert rest_error < 0.002, rest_error
    # Without the maps a metal has neither diffuse GI nor a reflection here: black.
    assert black[lower].mean() < 0.25 * floor.mean(), black[lower].mean()


def rough_floor_scene(path, size):
    """A rough metal floor (metallic 1, roughness 0.45) under a black sky with a bright band
    17 to 30 degrees up; the camera 0.6 m up looking along +X, 25 degrees down, so that the
    floor mirrors the band across the lower half of the frame. A block behind the camera gives
    the bounds their height."""
    from addon.blender import scenes
    from support.bpy_scenes import band_sky
    scenes.reset()
    scene = bpy.context.scene
    scenes.cycles_defaults(scene)
    rough = scenes.material("rough metal", (0.9, 0.9, 0.9), roughness=0.45, metallic=1.0)
    white = scenes.material("white", (0.8, 0.8, 0.8))
    scenes.box("floor", (-10, -10, -0.1), (10, 10, 0.0), rough)
    scenes.box("block", (-4.0, -0.5, 0.0), (-3.0, 0.5, 1.0), white)
    band_sky(scene, 0.3, 0.5, 3.0)
    scenes.camera("Camera", (0.0, 0.0, 0.6), (65.0, 0.0, -90.0), lens=18.0)
    scene.render.resolution_x, scene.render.resolution_y = size
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return scene


def band_profile(frame) -> np.ndarray:
    """The lower half's luminance by row (mean over the middle half of the columns), over its
    peak."""
    h, w = frame.shape[:2]
    rows = (frame[h // 2:, w // 4: 3 * w // 4] @ [0.2126, 0.7152, 0.0722]).mean(axis=1)
    return rows / max(rows.max(), 1e-9)


def test_a_rough_metal_floor_at_rest_reflects_its_whole_lobe(browser, tmp_path, artifacts):
    """A moving frame reads a rough metal's reflection along the mirror ray (a block of texels
    where the ray meets a surface); at rest each sample marches one ray of GGX's lobe
    (gimap.js atRest, material.js giReflectFrom), so the mean spreads the sky's band over the
    rows the lobe reaches, as Cycles does."""
    import OpenEXR
    size = (160, 120)
    scene = rough_floor_scene(tmp_path / "rough.blend", size)
    scene.cycles.samples, scene.cycles.use_denoising = 64, True
    r = scene.render
    r.image_settings.media_type, r.image_settings.file_format = "IMAGE", "OPEN_EXR"
    r.filepath = str(tmp_path / "cycles.exr")
    bpy.ops.render.render(write_still=True)
    with OpenEXR.File(str(tmp_path / "cycles.exr")) as f:
        cycles = np.asarray(f.channels()["RGBA"].pixels, np.float64)[..., :3]
    store = tmp_path / "store"
    run_farm("bake", tmp_path / "rough.blend", "--out", store, *TINY_BAKE, check=True)
    with FarmServer(store, workers=0) as server:
        page = open_viewer(browser, server.base, {"width": size[0], "height": size[1]})
        rest = resting_frame(page)
        page.evaluate("window.__gimap.state.refine = false")
        moving = linear_frame(page)
        page.close()
    cv2.imwrite(str(artifacts / "viewer_rough_floor_cycles_rest_moving.png"),
                cv2.cvtColor(np.hstack([tonemap(cycles), tonemap(rest), tonemap(moving)]),
                             cv2.COLOR_RGB2BGR))
    profiles = {name: band_profile(f) for name, f in (("cycles", cycles), ("rest", rest),
                                                      ("moving", moving))}
    width = {name: int((p > 0.5).sum()) for name, p in profiles.items()}
    error = {name: float(np.abs(profiles[name] - profiles["cycles"]).mean())
             for name in ("rest", "moving")}
    print("rows over half the band's peak (Cycles, at rest, moving):", width,
          "profile error against Cycles:", error)
    assert width["rest"] >= 1.3 * width["moving"], width
    assert abs(width["rest"] - width["cycles"]) < abs(width["moving"] - width["cycles"]), width
    assert error["rest"] < error["moving"], error
