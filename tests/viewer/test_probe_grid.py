"""The benchmarks' peer page (viewer/probe_grid.html): three.js's LightProbeGrid baked in
headless Chromium on the farm's scene, its light on top of the direct light."""

import base64

import numpy as np


def test_the_probe_grid_page_bakes_and_lights_the_scene(browser, viewer_farm):
    page = browser.new_page(viewport={"width": 64, "height": 48})
    page.goto(f"{viewer_farm.base}/probe_grid.html")
    page.wait_for_function("window.__probeGrid.ready || window.__probeGrid.error", timeout=60000)
    assert page.evaluate("window.__probeGrid.error") is None
    info = page.evaluate("window.__probeGrid.bake(0.5, 4, 0)")
    assert info["probes"] == np.prod(info["counts"]) and info["probes"] >= 8

    def frame(with_grid):
        # The Cornell box's middle, looking at the back wall (+Y in Blender).
        r = page.evaluate("([g]) => window.__probeGrid.frame([0, -0.5, 1], "
                          "[[1, 0, 0], [0, 0, -1], [0, 1, 0]], 1.2, g)", [with_grid])
        a = np.frombuffer(base64.b64decode(r["data"]), np.float32)
        return a.reshape(r["height"], r["width"], 4)[..., :3]

    lit, direct = frame(True), frame(False)
    page.close()
    assert np.isfinite(lit).all() and (lit >= direct - 1e-6).all()
    assert lit.mean() > 1.05 * direct.mean() + 1e-4, (lit.mean(), direct.mean())
