"""Cycles' direct light of a scene's camera beside the viewer's frame with GI off: what the
viewer renders itself, compared with what Cycles renders without bounces."""

from __future__ import annotations

import contextlib

import cv2
import numpy as np

from helpers import TINY_BAKE, FarmServer, run_farm
from support.viewer_page import open_viewer, settled, shot


def cycles_direct(scene, path):
    """Cycles' direct light of ``scene``'s camera (no bounce, 512 samples, denoised), saved to
    ``path`` (PNG through the file's view transform) and returned as BGR floats."""
    import bpy
    scene.cycles.max_bounces = 0
    scene.cycles.samples = 512
    scene.cycles.use_denoising = True
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return cv2.imread(str(path)).astype(np.float64)


def screenshot(page):
    """``shot`` in floats, so that differences do not wrap."""
    return shot(page).astype(np.float64)


def moving_frame(page):
    """The screenshot with refinement at rest off: every frame as a moving camera renders it."""
    page.evaluate("window.__gimap.state.refine = false")
    return screenshot(page)


def grey(*images):
    return [cv2.cvtColor(x.astype(np.uint8), cv2.COLOR_BGR2GRAY).astype(np.float64) for x in images]


@contextlib.contextmanager
def direct_light(build, browser, tmp_path):
    """The scene ``build(path)`` saves (and returns, at its render size): Cycles' direct light of
    its camera, and the viewer on it with GI off (direct light only, as Cycles renders it),
    settled at rest: (Cycles' image, page)."""
    blend = tmp_path / "scene.blend"
    scene = build(blend)
    size = (scene.render.resolution_x, scene.render.resolution_y)
    cycles = cycles_direct(scene, tmp_path / "cycles.png")
    store = tmp_path / "store"
    run_farm("bake", blend, "--out", store, *TINY_BAKE, check=True)
    with FarmServer(store, workers=0) as server:
        page = open_viewer(browser, server.base, {"width": size[0], "height": size[1]})
        try:
            page.evaluate("window.__gimap.setMode('off')")
            settled(page)
            yield cycles, page
        finally:
            page.close()
