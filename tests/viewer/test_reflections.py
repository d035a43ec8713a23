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
