"""The viewer in a browser page, as the viewer tests drive it: loaded from a farm, its GI shown,
the panel hidden, and screenshots taken once it has drawn a few more frames."""

from __future__ import annotations

import base64

import cv2
import numpy as np


def open_viewer(browser, base: str, viewport: dict, on_request=None):
    """A page on the viewer at ``base`` (a farm, or a published folder) once it shows GI
    (asserting it raised no error), its panel and stats hidden, the first maps faded in.
    ``on_request(url)`` sees every request the page makes, from its first."""
    page = browser.new_page(viewport=viewport)
    if on_request is not None:
        page.on("request", lambda r: on_request(r.url))
    page.goto(f"{base}/")
    page.wait_for_function("window.__gimap && (window.__gimap.state.giReady || "
                           "window.__gimap.error)", timeout=90000)
    assert page.evaluate("window.__gimap.error || ''") == ""
    page.evaluate("document.querySelector('.lil-gui').style.display = 'none';"
                  "document.getElementById('stats').style.display = 'none'")
    page.wait_for_function("window.__gimap.client.fade >= 1", timeout=30000)
    return page


def settled(page, frames: int = 3, timeout_ms: int = 180000) -> None:
    """Wait for ``frames`` more frames, so that a change just made is drawn, and for the frames
    at rest to be averaged (viewer/src/accumulate.js; at once where refinement is off)."""
    seen = page.evaluate("window.__gimap.state.frames")
    page.wait_for_function(f"window.__gimap.state.frames > {seen + frames} && "
                           "window.__gimap.state.converged", timeout=timeout_ms)


def shot(page, frames: int = 3) -> np.ndarray:
    """A screenshot (BGR) once a change just made is drawn and the frame has settled."""
    settled(page, frames)
    return cv2.imdecode(np.frombuffer(page.screenshot(), np.uint8), cv2.IMREAD_COLOR)


def linear_frame(page, view: str = "final", mode: str = "warp") -> np.ndarray:
    """The viewer's frame in linear light (viewer/src/readback.js), top row first, RGB."""
    return _rgb(page.evaluate(f"window.__gimap.linearFrame({view!r}, {mode!r})"))


def resting_frame(page, frames: int = 3, timeout_ms: int = 180000) -> np.ndarray:
    """The viewer's mean at rest in linear light (viewer/src/accumulate.js) once it has
    settled, top row first, RGB; its tree needs the view table (view.png) the bake writes."""
    settled(page, frames, timeout_ms)
    r = page.evaluate("window.__gimap.restingFrame()")
    assert r is not None, "no mean at rest: the tree has no view table"
    return _rgb(r)


def _rgb(frame: dict) -> np.ndarray:
    """A frame the page read back ({width, height, data: base64 RGBA float32, bottom row
    first}) as RGB float64, top row first."""
    a = np.frombuffer(base64.b64decode(frame["data"]), np.float32)
    return a.reshape(frame["height"], frame["width"], 4)[::-1, :, :3].astype(np.float64)
