"""Progressive refinement in the browser: on a cold farm the viewer first shows a node's fast
preview, then swaps in its full-quality maps when the farm says they are ready."""

import json
import time

import pytest
from websockets.sync.client import connect

from helpers import FarmServer, run_farm

VIEWPORT = {"width": 240, "height": 160}


@pytest.fixture(scope="module")
def cold_farm(cornell_blend, tmp_path_factory):
    out = tmp_path_factory.mktemp("progressive") / "store"
    # Full renders of 512 samples take seconds, the 8-sample previews a fraction of that: the
    # viewer has time to show a preview even on a loaded machine.
    run_farm("bake", cornell_blend, "--out", out, "--depth", "1", "--res", "16", "--samples",
             "512", "--noise-threshold", "0", "--no-denoise", "--no-prebake",
             "--coarse-sample-factor", "1", check=True)
    with FarmServer(out) as server:
        yield server


def test_the_viewer_moves_from_the_preview_to_the_final_maps(browser, cold_farm):
    """Maps are named by content: the farm's events say which URLs are previews and which are
    final maps; the viewer shows a preview on the way and ends on final maps."""
    ready = []
    with connect(cold_farm.base.replace("http", "ws") + "/api/v1/events") as events:
        events.recv(timeout=10)
        page = browser.new_page(viewport=VIEWPORT)
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{cold_farm.base}/")
        deadline, current = time.time() + 180, None
        while time.time() < deadline:
            try:
                event = json.loads(events.recv(timeout=0.5))
                if event["type"] == "node_ready":
                    ready.append(event)
            except TimeoutError:
                pass
            current = page.evaluate("window.__gimap && window.__gimap.client && "
                                    "window.__gimap.client.current && "
                                    "window.__gimap.client.current.url")
            if current in {e["url"] for e in ready if e["quality"] == "final"}:
                break
    finals = {e["url"] for e in ready if e["quality"] == "final"}
    assert current in finals, (current, ready)
    urls = json.loads(page.evaluate("JSON.stringify([...window.__gimap.client.cache.keys()])"))
    previews = [e["url"] for e in ready if e["quality"] == "preview"]
    assert previews and any(u in urls for u in previews), (urls, previews)  # shown on the way
    assert not errors, errors
    page.close()
