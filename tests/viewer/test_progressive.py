"""Progressive refinement in the browser: on a cold farm the viewer first shows a node's fast
preview, then swaps in its full-quality maps when the farm says they are ready."""

import json

import pytest

from addon.core.settings import BakeSettings, preview_settings
from addon.core.store import Store

from helpers import FarmServer, run_farm

VIEWPORT = {"width": 240, "height": 160}


@pytest.fixture(scope="module")
def cold_farm(cornell_blend, tmp_path_factory):
    out = tmp_path_factory.mktemp("progressive") / "store"
    # Full renders of 512 samples take seconds, the 8-sample previews a fraction of that: the
    # viewer has time to show a preview even on a loaded machine.
    run_farm("bake", cornell_blend, "--out", out, "--depth", "1", "--res", "16", "--samples",
             "512", "--noise-threshold", "0", "--no-denoise", "--no-prebake", check=True)
    with FarmServer(out) as server:
        yield server


def test_the_viewer_moves_from_the_preview_to_the_final_maps(browser, cold_farm):
    with Store(cold_farm.store) as store:
        final = BakeSettings(**store.meta["bake_settings"])
    page = browser.new_page(viewport=VIEWPORT)
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{cold_farm.base}/")
    page.wait_for_function(
        f"window.__gimap.client && window.__gimap.client.current && "
        f"window.__gimap.client.current.url.includes('-{final.hash}.')", timeout=120000)
    urls = json.loads(page.evaluate("JSON.stringify([...window.__gimap.client.cache.keys()])"))
    preview = preview_settings(final).hash
    assert any(f"-{preview}." in u for u in urls), urls  # it showed a preview on the way
    assert not errors, errors
    page.close()
