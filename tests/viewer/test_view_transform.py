"""The viewer shows its frame through the scene's own view transform (viewer/src/view_transform.js):
the canvas is the table's lookup of the linear frame, as numpy does it (addon/core/view_lut.py);
a store without the table falls back to three.js's AgX."""

import shutil

import cv2
import httpx
import numpy as np

from addon.core import view_lut
from helpers import FarmServer
from support.viewer_page import linear_frame, open_viewer, shot

VIEWPORT = {"width": 320, "height": 240}


def test_the_canvas_is_the_scene_view_transform_of_the_linear_frame(browser, cornell_store,
                                                                     artifacts):
    root, _ = cornell_store
    table = cv2.imread(str(root / "view.png"))[..., ::-1]
    with FarmServer(root, workers=0) as server:
        page = open_viewer(browser, server.base, VIEWPORT)
        assert page.evaluate("window.__gimap.state.viewTransform") == "scene"
        canvas = shot(page)[..., ::-1].astype(np.float64)  # RGB
        linear = linear_frame(page)
        page.close()
    expected = view_lut.apply(table, linear)
    cv2.imwrite(str(artifacts / "view_transform_canvas_and_numpy.png"),
                np.concatenate([canvas, expected], 1)[..., ::-1].astype(np.uint8))
    assert canvas.mean() > 30, "the frame is black"
    # The canvas is multisampled and the linear frame is not: edges differ, the rest is equal
    # up to the table's 8-bit entries and a half-float frame.
    err = np.abs(canvas - expected).max(axis=-1)
    assert np.median(err) <= 1.0 and np.percentile(err, 90) <= 3.0, \
        (np.median(err), np.percentile(err, 90))


def test_a_store_without_the_table_is_shown_through_three_agx(browser, cornell_store, tmp_path):
    root, _ = cornell_store
    old = tmp_path / "store"
    shutil.copytree(root, old)
    (old / "view.png").unlink()
    with FarmServer(old, workers=0) as server:
        assert httpx.get(f"{server.base}/api/v1/scene").json()["view"] is None
        assert httpx.get(f"{server.base}/view.png").status_code == 404
        page = open_viewer(browser, server.base, VIEWPORT)
        assert page.evaluate("window.__gimap.state.viewTransform") == "three.js AgX"
        assert shot(page).mean() > 30
        page.close()
