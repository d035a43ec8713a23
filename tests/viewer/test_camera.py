"""The viewer starts at the scene camera as Cycles renders it, roll included: OrbitControls
orbits about the scene camera's own up, so a camera looking straight down, or one turned on its
side, is not turned about by the world's up."""

import cv2
import numpy as np
import pytest

from support.direct_light import direct_light, grey, screenshot

bpy = pytest.importorskip("bpy")

SIZE = (200, 150)


def floor_scene(path, location, rotation_deg):
    """A grey floor with a tall block near one corner and a low one near the opposite corner,
    under a sun (a mast in a corner makes the bounds reach the camera), and a camera at
    ``location`` turned by ``rotation_deg`` (Blender's XYZ Euler; 0: looking straight down)."""
    from addon.blender import scenes
    scenes.reset()
    scene = bpy.context.scene
    scenes.cycles_defaults(scene)
    grey_mat = scenes.material("grey", (0.5, 0.5, 0.5), roughness=1.0)
    white = scenes.material("white", (0.9, 0.9, 0.9), roughness=1.0)
    scenes.box("floor", (-3, -3, -0.1), (3, 3, 0.0), grey_mat)
    scenes.box("tall", (-1.6, 0.6, 0.0), (-0.8, 1.2, 1.5), white)
    scenes.box("low", (0.9, -1.3, 0.0), (1.5, -0.9, 0.3), white)
    scenes.box("mast", (-2.9, -2.9, 0.0), (-2.8, -2.8, 4.3), grey_mat)  # the bounds reach the camera
    scenes.sun("sun", (30.0, 0.0, 40.0), 3.0)
    scenes.camera("Camera", location, rotation_deg, lens=18.0)
    scene.render.resolution_x, scene.render.resolution_y = SIZE
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return scene


@pytest.mark.parametrize("name, location, rotation", [
    ("down_turned_30", (0.0, 0.0, 4.0), (0.0, 0.0, 30.0)),
    ("down_turned_180", (0.0, 0.0, 4.0), (0.0, 0.0, 180.0)),
    ("oblique_rolled_20", (0.0, -2.0, 4.0), (35.0, 20.0, 0.0)),
])
def test_the_first_frame_is_the_scene_camera_as_cycles_renders_it(browser, tmp_path, artifacts,
                                                                   name, location, rotation):
    with direct_light(lambda p: floor_scene(p, location, rotation), browser, tmp_path) as (cycles, page):
        ours = screenshot(page)
    cv2.imwrite(str(artifacts / f"camera_{name}_cycles_viewer.png"),
                np.concatenate([cycles, ours], 1).astype(np.uint8))
    ref, view = grey(cycles, ours)
    # Where either frame shows something other than the open floor: the blocks, their shadows,
    # the edges of the floor.
    floor = np.median(ref)
    features = (np.abs(ref - floor) > 20) | (np.abs(view - floor) > 20)
    assert 0.05 < features.mean() < 0.6, features.mean()
    err = float(np.abs(ref - view)[features].mean())
    print("mean difference from Cycles (8-bit) where the scene is not open floor:", err)
    assert err < 6, err
