"""Scenes in other units (issue 13): the Cornell box scaled by 0.01 and by 1000 (centimetres of
a room, or a room in millimetres) bakes, serves and shows its GI in the viewer like the box at
scale 1. The viewer's clip planes come from the scene camera (and the bounds), not from a fixed
0.01 .. 500: at 1000x the walls are 1000 to 2200 units away."""

import cv2
import numpy as np
import pytest

from helpers import TINY_BAKE, FarmServer, run_farm

bpy = pytest.importorskip("bpy")

VIEWPORT = {"width": 320, "height": 200}


def scaled_cornell(cornell_blend, path, factor):
    """Every object's location and size times ``factor``; the light's power times factor^2 (the
    same irradiance); the camera's clip planes times factor."""
    bpy.ops.wm.open_mainfile(filepath=str(cornell_blend), use_scripts=False)
    scene = bpy.context.scene
    for obj in scene.objects:
        obj.location = obj.location * factor
        if obj.type == "MESH":
            obj.scale = obj.scale * factor
        elif obj.type == "LIGHT":
            obj.data.size *= factor
            obj.data.energy *= factor ** 2
        elif obj.type == "CAMERA":
            obj.data.clip_start *= factor
            obj.data.clip_end *= factor
    scene.unit_settings.scale_length = 1.0 / factor
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def viewer_frame(browser, store):
    with FarmServer(store, workers=0) as server:
        page = browser.new_page(viewport=VIEWPORT)
        page.goto(f"{server.base}/")
        page.wait_for_function(
            "window.__gimap && (window.__gimap.state.giReady || window.__gimap.error)",
            timeout=90000)
        assert page.evaluate("window.__gimap.error || ''") == ""
        page.evaluate("document.querySelector('.lil-gui').style.display = 'none';"
                      "document.getElementById('stats').style.display = 'none'")
        page.wait_for_function("window.__gimap.client.fade >= 1", timeout=30000)
        frames = page.evaluate("window.__gimap.state.frames")
        page.wait_for_function(f"window.__gimap.state.frames > {frames + 3} && "
                               "window.__gimap.state.converged", timeout=180000)
        clip = page.evaluate("window.__gimap.state.clip")
        img = cv2.imdecode(np.frombuffer(page.screenshot(), np.uint8), cv2.IMREAD_COLOR)
        page.close()
    return img, clip


@pytest.mark.parametrize("factor", [0.01, 1000.0])
def test_a_scaled_scene_looks_like_the_unscaled_one(browser, cornell_blend, cornell_store,
                                                     tmp_path, artifacts, factor):
    blend = scaled_cornell(cornell_blend, tmp_path / "scaled.blend", factor)
    store = tmp_path / "store"
    run_farm("bake", blend, "--out", store, *TINY_BAKE, check=True)
    scaled, clip = viewer_frame(browser, store)
    unit, _ = viewer_frame(browser, cornell_store[0])
    cv2.imwrite(str(artifacts / f"viewer_scale_{factor:g}.png"), np.concatenate([unit, scaled], 1))
    assert clip[1] > 2.2 * factor  # the far wall is inside the far plane
    assert scaled.mean() > 40, "the frame is black"
    # The same picture: mean within 10%, and the same layout (correlation of the grey images).
    assert abs(scaled.mean() - unit.mean()) < 0.1 * unit.mean()
    a, b = (cv2.cvtColor(x, cv2.COLOR_BGR2GRAY).astype(float).ravel() for x in (unit, scaled))
    assert np.corrcoef(a, b)[0, 1] > 0.9
