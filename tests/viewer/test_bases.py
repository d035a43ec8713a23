"""GI bases in the viewer (issue 29), headless Chromium: a Cornell box baked with --bases; a
visitor dims and colours the ceiling light; the viewer's GI term follows the new intensity in
the next frames without fetching a map (the shader scales the light's basis: GI = rest +
energy x colour x basis). Through a real farm (it keeps the light key and renders nothing), and
from the folder published from the same store and served by nginx alone (this view only)."""

import base64

import numpy as np
import pytest

from helpers import TEST_VIEWER, FarmServer, metric, run_farm
from support.nginx import Nginx
from support.viewer_page import open_viewer, settled

VIEWPORT = {"width": 240, "height": 180}
LIGHT = "ceiling_light"


@pytest.fixture(scope="module")
def based_store(cornell_blend, tmp_path_factory):
    out = tmp_path_factory.mktemp("viewer_bases") / "store"
    run_farm("bake", cornell_blend, "--out", out, "--depth", "1", "--levels", "1", "--res", "16",
             "--samples", "16", "--bases", check=True)
    return out


@pytest.fixture(scope="module")
def based_farm(based_store):
    with FarmServer(based_store, workers=1) as server:
        yield server


def gi_term(page) -> np.ndarray:
    r = page.evaluate("window.__gimap.linearFrame('GI only', 'warp')")
    a = np.frombuffer(base64.b64decode(r["data"]), np.float32).reshape(r["height"], r["width"], 4)
    return a[::-1, :, :3].astype(np.float64)


COLOUR = [1.0, 0.5, 0.25]


def dim_and_colour(page, requests) -> None:
    """Halve the light's energy and colour it through the app's light panel hook; the GI
    term scales by exactly that (the rest is dark: a black world, one lamp) and no map is
    fetched."""
    assert page.evaluate("window.__gimap.client.bases") == [LIGHT]
    key = page.evaluate("window.__gimap.client.lightKey")
    energy = page.evaluate(f"window.__gimap.client.lights.{LIGHT}.energy")
    settled(page)
    before = gi_term(page)
    maps_before = sum("/maps/" in u for u in requests)
    page.evaluate(f"window.__gimap.setLight('{LIGHT}', {{energy: {energy / 2}, "
                  f"color: {COLOUR}}})")
    page.wait_for_function(f"window.__gimap.client.lights.{LIGHT}.energy === {energy / 2}",
                           timeout=30000)
    settled(page)
    after = gi_term(page)
    assert page.evaluate("window.__gimap.client.lightKey") == key  # the same maps
    assert sum("/maps/" in u for u in requests) == maps_before  # none fetched
    lit = before.sum(-1) > np.percentile(before.sum(-1), 50)
    ratio = after[lit].sum(0) / before[lit].sum(0)
    np.testing.assert_allclose(ratio, [c / 2 for c in COLOUR], rtol=0.03)
    page.evaluate(f"window.__gimap.setLight('{LIGHT}', {{energy: {energy}, color: [1, 1, 1]}})")
    page.wait_for_function(f"window.__gimap.client.lights.{LIGHT}.energy === {energy}",
                           timeout=30000)


def test_an_intensity_change_through_the_farm_renders_nothing_and_fetches_nothing(based_farm,
                                                                                  browser):
    requests = []
    page = open_viewer(browser, based_farm.base, VIEWPORT, on_request=requests.append)
    try:
        rendered = metric(based_farm, "renders_total")
        dim_and_colour(page, requests)
        assert metric(based_farm, "renders_total") == rendered
    finally:
        page.close()


def test_a_published_folder_scales_its_bases_in_this_view_alone(based_store, browser, tmp_path):
    site = tmp_path / "site"
    run_farm("publish", based_store, site, "--viewer", TEST_VIEWER, check=True)
    with Nginx(tmp_path / "nginx", {"/site/": (site, None)}) as nginx:
        requests = []
        page = open_viewer(browser, f"{nginx.base}/site", VIEWPORT, on_request=requests.append)
        try:
            assert page.evaluate("window.__gimap.gi.isStatic")
            dim_and_colour(page, requests)
        finally:
            page.close()
