"""Refinement at rest (viewer/src/accumulate.js): a still frame is the mean of 64 samples, each
with a sub-pixel offset from Cycles' pixel filter and the sun drawn over its disc, so the sun's
soft shadow converges to Cycles'; any change starts the mean again."""

import math

import cv2
import numpy as np
import pytest

from support.direct_light import direct_light, grey, moving_frame, screenshot

bpy = pytest.importorskip("bpy")

SIZE = (240, 160)
SAMPLES = 64  # accumulate.js


def shadow_scene(path):
    """A matte floor and a slab on a thin post 1 m above it, under a sun 20 degrees wide and
    35 degrees off the zenith: the slab's shadow has a penumbra about 35 cm wide. The camera
    looks down at the shadow from beyond it, inside the bounds (a mast in a corner makes them
    3 m high). No world light, no lamp."""
    from addon.blender import scenes
    scenes.reset()
    scene = bpy.context.scene
    scenes.cycles_defaults(scene)
    matte = scenes.material("matte", (0.7, 0.7, 0.7), roughness=1.0)
    matte.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0
    scenes.box("floor", (-4, -4, -0.1), (4, 4, 0.0), matte)
    scenes.box("slab", (-0.6, -0.6, 1.0), (0.6, 0.6, 1.05), matte)
    scenes.box("post", (-0.03, -0.03, 0.0), (0.03, 0.03, 1.0), matte)
    scenes.box("mast", (3.9, 3.9, 0.0), (4.0, 4.0, 3.0), matte)  # the bounds reach the camera
    scenes.sun("sun", (35.0, 0.0, 0.0), 3.0, angle_deg=20.0)
    scenes.camera("Camera", (0.0, 2.6, 2.9), (25.0, 0.0, 180.0), lens=20.0)  # looking -Y
    scene.render.resolution_x, scene.render.resolution_y = SIZE
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return scene


def test_the_sun_soft_shadow_at_rest_converges_to_cycles(browser, tmp_path, artifacts):
    with direct_light(shadow_scene, browser, tmp_path) as (cycles, page):
        assert page.evaluate("window.__gimap.state.samples") == SAMPLES
        rest = screenshot(page)
        # Any change starts the mean again: a turn of the camera.
        page.evaluate("""(() => { const g = window.__gimap;
            g.controls.target.x += 0.05; g.controls.update(); })()""")
        page.wait_for_function(f"window.__gimap.state.samples < {SAMPLES}", timeout=30000)
        page.evaluate("""(() => { const g = window.__gimap;
            g.controls.target.x -= 0.05; g.controls.update(); })()""")
        again = screenshot(page)
        # Without refinement: each frame is the moving frame (the soft-shadow estimate).
        moving = moving_frame(page)
    cv2.imwrite(str(artifacts / "accumulation_cycles_rest_moving.png"),
                np.concatenate([cycles, rest, moving], 1).astype(np.uint8))
    assert np.abs(rest - again).max() <= 2  # the same samples give the same mean
    ref, ours_rest, ours_moving = grey(cycles, rest, moving)
    lit, shadow = np.median(ref), np.percentile(ref, 1)
    assert lit - shadow > 60, (lit, shadow)  # there is a shadow with a lit floor beside it
    # The penumbra: pixels Cycles shows neither lit nor shadowed.
    band = (ref > shadow + 0.15 * (lit - shadow)) & (ref < lit - 0.15 * (lit - shadow))
    assert band.mean() > 0.01, band.mean()
    err_rest = np.abs(ours_rest - ref)[band].mean()
    err_moving = np.abs(ours_moving - ref)[band].mean()
    print('penumbra error (8-bit), at rest / moving:', err_rest, err_moving)
    assert err_rest < 8 and err_rest < 0.8 * err_moving, (err_rest, err_moving)


def chrome_tubes_scene(path):
    """Five chrome tubes (metallic 1, roughness 0.32 as the classroom's chair frames, 4 cm
    across, a few pixels wide) lying across the view 1.6 m ahead, under a sun from behind and
    above the camera; nothing else lit in view (a matte floor 1 m below, out of the frame, makes
    the bounds)."""
    from addon.blender import scenes
    scenes.reset()
    scene = bpy.context.scene
    scenes.cycles_defaults(scene)
    chrome = scenes.material("chrome", (0.7, 0.69, 0.69), roughness=0.3162, metallic=1.0)
    matte = scenes.material("matte", (0.5, 0.5, 0.5), roughness=1.0)
    for i in range(5):
        bpy.ops.mesh.primitive_cylinder_add(radius=0.02, depth=2.0, vertices=32,
                                            location=(0.0, 0.0, 0.9 + 0.12 * i),
                                            rotation=(0.0, math.pi / 2, 0.0))
        tube = bpy.context.active_object
        tube.name = f"tube{i}"
        tube.data.materials.append(chrome)
        bpy.ops.object.shade_smooth()
    scenes.box("floor", (-2, -1, -0.1), (2, 3, 0.0), matte)
    scenes.sun("sun", (-50.0, 0.0, 10.0), 3.0, angle_deg=2.0)  # from +Y and above
    scenes.camera("Camera", (0.0, 1.6, 1.14), (90.0, 0.0, 180.0), lens=35.0)  # looking -Y
    scene.render.resolution_x, scene.render.resolution_y = SIZE
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return scene


def test_a_sun_highlight_on_thin_chrome_at_rest_is_as_bright_as_cycles(browser, tmp_path, artifacts):
    """three.js widens a highlight where the normal turns fast across a pixel (its specular
    antialiasing, for one sample a pixel); at rest the samples antialias as Cycles does, and the
    widening would make a thin tube's highlight too bright."""
    with direct_light(chrome_tubes_scene, browser, tmp_path) as (cycles, page):
        rest = screenshot(page)
        moving = moving_frame(page)
    cv2.imwrite(str(artifacts / "accumulation_tubes_cycles_rest_moving.png"),
                np.concatenate([cycles, rest, moving], 1).astype(np.uint8))
    ref, ours_rest, ours_moving = grey(cycles, rest, moving)
    assert (ref > 30).mean() > 0.002, (ref > 30).mean()  # Cycles shows highlights
    at_rest, still = ours_rest.sum() / ref.sum(), ours_moving.sum() / ref.sum()
    print("highlight light, ours / Cycles', at rest and moving:", at_rest, still)
    assert 0.7 < at_rest < 1.35, at_rest
    assert abs(np.log(at_rest)) < abs(np.log(still)), (at_rest, still)
