"""The viewer and the operator's token: asked for once when a light change is refused, kept
while the page is open; cancelled, the change stays in this view only."""

import shutil
import time

import httpx
import pytest

from helpers import FarmServer

TOKEN = "viewer-test-token"
VIEWPORT = {"width": 200, "height": 120}


@pytest.fixture
def guarded_farm(cornell_store, tmp_path):
    out = tmp_path / "store"
    shutil.copytree(cornell_store[0], out)
    with FarmServer(out, "--token", TOKEN, workers=0) as server:
        yield server


def energy(farm):
    return httpx.get(f"{farm.base}/api/v1/lights").json()["lights"]["ceiling_light"]["energy"]


def change(page, farm, value, timeout=20):
    """Move the light's energy slider; the farm's energy once it took it, or after the wait."""
    page.evaluate(f"window.__gimap.setLight('ceiling_light', {{energy: {value}}})")
    deadline = time.time() + timeout
    while time.time() < deadline and energy(farm) != value:
        page.wait_for_timeout(200)  # (the page's events, its prompt among them, run meanwhile)
    return energy(farm)


def prompted(page, prompts, count, timeout=30):
    """Whether the page has asked ``count`` times, waiting up to ``timeout`` s for the prompt
    (a refused change is answered first; on a loaded machine that takes its time)."""
    deadline = time.time() + timeout
    while time.time() < deadline and len(prompts) < count:
        page.wait_for_timeout(200)
    return len(prompts) == count


def open_viewer(browser, farm, answer):
    page = browser.new_page(viewport=VIEWPORT)
    prompts = []

    def on_dialog(dialog):
        prompts.append(dialog.message)
        dialog.accept(answer) if answer else dialog.dismiss()

    page.on("dialog", on_dialog)
    page.goto(f"{farm.base}/")
    page.wait_for_function("window.__gimap && typeof window.__gimap.setLight === 'function'",
                           timeout=60000)
    return page, prompts


def test_the_viewer_asks_for_the_token_once_and_keeps_it(browser, guarded_farm):
    page, prompts = open_viewer(browser, guarded_farm, TOKEN)
    assert change(page, guarded_farm, 31.0) == 31.0
    assert len(prompts) == 1 and "token" in prompts[0]
    assert change(page, guarded_farm, 32.0) == 32.0
    assert len(prompts) == 1  # kept: not asked again
    page.close()


def test_without_the_token_a_change_stays_in_the_visitors_view(browser, guarded_farm):
    before = energy(guarded_farm)
    page, prompts = open_viewer(browser, guarded_farm, None)
    assert change(page, guarded_farm, 33.0, timeout=3) == before
    assert prompted(page, prompts, 1) and page.evaluate("window.__gimap.access.localOnly")
    assert change(page, guarded_farm, 34.0, timeout=3) == before
    assert len(prompts) == 1  # not asked again
    page.close()
