"""A scene lit by its sky alone, in the viewer (issue 13): the sky is the background, in the
right directions, and its light is on the floor (through the GI maps)."""

import cv2
import numpy as np
import pytest

from helpers import TINY_BAKE, FarmServer, run_farm
from support.viewer_page import open_viewer, shot

bpy = pytest.importorskip("bpy")

VIEWPORT = {"width": 320, "height": 240}


def sky_scene(path):
    """A white floor and a block under a world coloured by direction (+X red, +Y green, +Z
    blue), no lamp; the camera 0.6 m up (inside the octree: the bounds end at the block, 1 m) looking
    along +X."""
    from addon.blender import scenes
    from support.bpy_scenes import direction_world
    scenes.reset()
    scene = bpy.context.scene
    scenes.cycles_defaults(scene)
    white = scenes.material("white", (0.8, 0.8, 0.8))
    scenes.box("floor", (-10, -10, -0.1), (10, 10, 0.0), white)
    scenes.box("block", (3.0, 1.0, 0.0), (4.0, 2.0, 1.0), white)
    direction_world(scene, 0.6)
    scenes.camera("Camera", (0.0, 0.0, 0.6), (95.0, 0.0, -90.0), lens=18.0)  # inside the bounds
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def test_the_sky_is_the_background_and_lights_the_floor(browser, tmp_path, artifacts):
    blend = sky_scene(tmp_path / "sky.blend")
    store = tmp_path / "store"
    run_farm("bake", blend, "--out", store, *TINY_BAKE, check=True)
    assert (store / "world.exr").is_file()
    with FarmServer(store, workers=0) as server:
        page = open_viewer(browser, server.base, VIEWPORT)
        lit = shot(page)
        page.evaluate("window.__gimap.setMode('off')")
        unlit = shot(page)
        # Turned to look along +Y (three.js -Z): the sky there is green.
        page.evaluate("""(() => { const g = window.__gimap;
            g.controls.target.set(g.camera.position.x, g.camera.position.y + 0.1,
                                  g.camera.position.z - 1.0); g.controls.update(); })()""")
        north = shot(page)
        page.close()
    cv2.imwrite(str(artifacts / "viewer_sky_gi_and_off.png"), np.concatenate([lit, unlit], 1))
    h = VIEWPORT["height"]
    sky = lit[: h // 4].reshape(-1, 3).mean(axis=0)  # BGR, above the horizon
    floor = lit[int(0.8 * h):].reshape(-1, 3).mean(axis=0)
    # Looking along +X, up a little: red (+X) with a little blue (+Z); along +Y: green. AgX
    # takes saturated colours a long way to white, so the dominant channel leads by a few
    # levels only: the sky's directions are Blender's.
    assert sky[2] > 60 and sky[2] > sky[1] + 8 and sky[2] > sky[0] + 8, sky
    green = north[: h // 4].reshape(-1, 3).mean(axis=0)
    assert green[1] > green[2] + 8 and green[1] > green[0] + 8, green
    # The floor: lit by the sky through the GI maps; without GI it gets no light at all.
    assert floor.mean() > 40 and unlit[int(0.8 * h):].mean() < 0.5 * floor.mean(), \
        (floor, unlit[int(0.8 * h):].mean())
