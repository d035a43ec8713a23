"""three.js's LightProbeGrid as the benchmarks' peer: viewer/probe_grid.html in headless Chromium
on a farm's store (its scene.glb and manifest lights), baked at a probe spacing, and its GI at
Blender cameras: the frame with the grid less the frame without, over the albedo."""

from __future__ import annotations

import base64
import contextlib

import numpy as np

from helpers import CHROMIUM, CHROMIUM_FLAGS, FarmServer

#: Below this diffuse albedo a pixel's GI cannot be read back from the frame (0 there).
MIN_ALBEDO = 0.02


@contextlib.contextmanager
def probe_grid_pages(store, width, height):
    """Yield ``open_grid(spacing, bounces)`` -> a ProbeGrid, on a farm serving ``store``."""
    from playwright.sync_api import sync_playwright
    with FarmServer(store, workers=0, timeout=120) as server, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        pages = []

        def open_grid(spacing, bounces=1, cubemap=8):
            page = browser.new_page(viewport={"width": width, "height": height})
            pages.append(page)
            page.goto(f"{server.base}/probe_grid.html")
            page.wait_for_function("window.__probeGrid.ready || window.__probeGrid.error",
                                   timeout=120000)
            error = page.evaluate("window.__probeGrid.error")
            if error:
                raise RuntimeError(f"probe_grid.html: {error}")
            info = page.evaluate(f"window.__probeGrid.bake({spacing}, {cubemap}, {bounces})")
            return ProbeGrid(page, info)

        try:
            yield open_grid
        finally:
            for page in pages:
                page.close()
            browser.close()


class ProbeGrid:
    def __init__(self, page, info):
        self.page, self.info = page, info

    def frame(self, cam, with_grid: bool) -> np.ndarray:
        """The linear frame (H, W, 3) of a warp.Camera, with the grid's light or without it."""
        r = self.page.evaluate("([p, r, f, g]) => window.__probeGrid.frame(p, r, f, g)",
                               [np.asarray(cam.position).tolist(), np.asarray(cam.rotation).tolist(),
                                cam.fov_x, with_grid])
        a = np.frombuffer(base64.b64decode(r["data"]), np.float32)
        return a.reshape(r["height"], r["width"], 4)[::-1, :, :3].astype(np.float64)

    def gi(self, cam, albedo) -> np.ndarray:
        """The grid's GI at ``cam`` in Cycles' Diffuse Indirect units: its added light over the
        diffuse albedo (a scalar, or Cycles' Diffuse Color of the same view)."""
        added = np.maximum(self.frame(cam, True) - self.frame(cam, False), 0.0)
        albedo = np.broadcast_to(np.asarray(albedo, np.float64), added.shape)
        return np.where(albedo > MIN_ALBEDO, added / np.maximum(albedo, MIN_ALBEDO), 0.0)
