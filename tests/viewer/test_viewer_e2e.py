"""End to end: the farm on a baked Cornell box, the viewer in headless Chromium (WebGL2)."""

import os
import re
import time

import cv2
import httpx
import numpy as np
import pytest

from helpers import ROOT
from support.preview import tonemap
from support.viewer_page import linear_frame, settled

EXPECTED = ROOT / "tests" / "viewer" / "expected"
VIEWPORT = {"width": 480, "height": 320}


@pytest.fixture
def viewer(browser, viewer_farm):
    page = browser.new_page(viewport=VIEWPORT)
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{viewer_farm.base}/")
    page.wait_for_function("window.__gimap && (window.__gimap.state.giReady || window.__gimap.error)",
                           timeout=90000)
    assert page.evaluate("window.__gimap.error || ''") == ""
    # Fixed view for comparable screenshots: no overlays, camera looking up at the ceiling.
    page.evaluate("""(() => {
        document.querySelector('.lil-gui').style.display = 'none';
        document.getElementById('stats').style.display = 'none';
        const g = window.__gimap; g.controls.target.set(0, 1.6, -0.3); g.controls.update();
    })()""")
    settle(page)
    yield page
    assert not errors, errors
    page.close()


def settle(page, frames=8):
    """Let the cross-fade finish, a few frames render and the frame at rest converge."""
    page.wait_for_function("window.__gimap.client.fade >= 1", timeout=30000)
    settled(page, frames)


def shot(page, path=None) -> np.ndarray:
    data = page.screenshot(path=str(path) if path else None)
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


def test_gi_arrives_and_lights_the_ceiling_direct_light_does_not_reach(viewer, artifacts):
    final = shot(viewer, artifacts / "viewer_final.png")
    assert final.mean() > 40, "the frame is black"
    viewer.evaluate("window.__gimap.setMode('off')")
    settle(viewer)
    direct = shot(viewer, artifacts / "viewer_gi_off.png")
    viewer.evaluate("window.__gimap.setMode('warp')")
    w = VIEWPORT["width"]
    ceiling = (slice(0, VIEWPORT["height"] // 8), slice(int(0.35 * w), int(0.65 * w)))
    # The area light shines down: the ceiling gets no direct light, only GI.
    assert direct[ceiling].mean() < 15
    assert final[ceiling].mean() > direct[ceiling].mean() + 40
    stats = viewer.evaluate("window.__gimap.client.stats")
    assert stats["bytes"] > 0 and stats["fresh"]


def test_a_fades_programs_are_compiled_before_the_first_fade(viewer):
    """After the first GI the viewer compiles the variant a fade switches to (GIMapTree.precompile):
    switching to it then compiles no program; a variant not met before does."""
    viewer.wait_for_function("window.__gimap.gi.precompiled.size >= 2", timeout=60000)
    # The app's own frame (timeFrames draws it as the frame loop does: into the view
    # transform's target, then to the canvas), without the loop's update in between.
    counts = viewer.evaluate("""(() => {
        const g = window.__gimap, gi = g.gi, r = g.renderer;
        const count = () => r.info.programs.length;
        const before = count();
        gi.setVariant({ fades: !gi.variant.fades });
        g.timeFrames(1);
        const twin = count();
        gi.setVariant({ mode: 1 });
        g.timeFrames(1);
        return [before, twin, count()];
    })()""")
    viewer.evaluate("window.__gimap.setMode('warp')")
    before, twin, other = counts
    assert twin == before, counts
    assert other > twin, counts  # the count does see a compile


def test_the_gi_pass_gives_the_frame_the_gi_at_every_fragment_gives(viewer, artifacts):
    """Below resolution 1 the GI comes from a GI pass into a smaller target, upsampled by the
    frame's materials (viewer/src/gimap.js, material.js): the frame is the one the GI computed
    at every fragment gives, to within what the upsample loses at the edges of surfaces."""
    look_at_the_red_wall(viewer)
    frames = {}
    for r in (1, 0.5, 0.25):
        viewer.evaluate(f"window.__gimap.setResolution({r})")
        frames[r] = linear_frame(viewer)
        if r < 1:
            size = viewer.evaluate("[window.__gimap.gi.passTarget.width, window.__gimap.gi.passTarget.height]")
            assert size == [round(VIEWPORT["width"] * r), round(VIEWPORT["height"] * r)]
    off = linear_frame(viewer, mode="off")
    full = frames[1]
    cv2.imwrite(str(artifacts / "gi_pass.png"), cv2.cvtColor(
        np.hstack([tonemap(full), tonemap(frames[0.5]), tonemap(frames[0.25])]), cv2.COLOR_RGB2BGR))
    error = {r: np.abs(frames[r] - full).mean() / full.mean() for r in (0.5, 0.25)}
    gi_share = np.abs(full - off).mean() / full.mean()
    assert gi_share > 0.2, gi_share  # the GI is a good part of the frame: the test can see it
    assert error[0.5] < 0.01 and error[0.25] < 0.02, error


def look_at_the_red_wall(page):
    """Camera inside the box looking at the red wall (Blender x = -1; three.js x = -1)."""
    page.evaluate("""(() => { const g = window.__gimap;
        g.camera.position.set(0.6, 1.0, 0.0); g.controls.target.set(-1.0, 1.0, 0.0);
        g.controls.update(); })()""")
    settle(page)


def test_debug_views_show_what_they_say(viewer, artifacts):
    # The debug views show each fragment's own warp: the final frame too, to compare with.
    viewer.evaluate("window.__gimap.setResolution(1)")
    look_at_the_red_wall(viewer)
    final = shot(viewer, artifacts / "viewer_red_wall_final.png").astype(float)
    views = {}
    for view in ("GI only", "reference used", "holes"):
        viewer.evaluate(f"window.__gimap.setView({view!r})")
        settle(viewer, 3)
        views[view] = shot(viewer, artifacts / f"viewer_{view.replace(' ', '_')}.png").astype(float)
    viewer.evaluate("window.__gimap.setView('final')")
    h, w = final.shape[:2]
    wall = (slice(int(0.2 * h), int(0.55 * h)), slice(int(0.3 * w), int(0.65 * w)))  # BGR
    red = lambda img: img[wall][..., 2].mean() / max(img[wall][..., 1].mean(), 1.0)  # noqa: E731
    # Final: albedo x (direct + GI) on a red wall is red (AgX desaturates it to a pink). GI
    # only: the light arriving there, without the wall's albedo: about neutral.
    assert red(final) > 1.3 and red(views["GI only"]) < 1.12, (red(final), red(views["GI only"]))
    assert red(final) > red(views["GI only"]) + 0.25
    assert views["GI only"][wall].mean() > 10  # and it is there
    # Reference used: a handful of flat colours, one per reference (or fill, fallback, hole).
    q = (views["reference used"] // 32).astype(int)
    codes, counts = np.unique(q.reshape(-1, 3), axis=0, return_counts=True)
    big = counts >= 0.01 * q.shape[0] * q.shape[1]
    assert big.sum() <= 6 and counts[big].sum() >= 0.95 * counts.sum(), codes[big]
    # Holes: the final picture, with red only where the warp found nothing.
    changed = np.abs(views["holes"] - final).max(axis=-1) > 12
    hole = views["holes"][changed]
    assert changed.mean() < 0.2 and (hole.size == 0 or (
        (hole[:, 2] > 150) & (hole[:, 1] < 90) & (hole[:, 0] < 90)).mean() > 0.9)


def test_moving_the_light_in_the_panel_reaches_the_farm_and_changes_the_image(viewer, viewer_farm,
                                                                              artifacts):
    before = shot(viewer)
    viewer.evaluate("document.querySelector('.lil-gui').style.display = ''")
    light_key = viewer.evaluate("window.__gimap.client.lightKey")
    # Type a new x into the light's panel field, as a visitor would.
    name = viewer.locator(".lil-name", has_text=re.compile(r"^x$"))
    field = viewer.locator(".lil-controller.lil-number", has=name).locator("input").first
    field.fill("0.6")
    field.press("Enter")
    deadline = time.time() + 30
    lights = {}
    while time.time() < deadline:
        lights = httpx.get(f"{viewer_farm.base}/api/v1/lights").json()
        if abs(lights["lights"]["ceiling_light"]["location"][0] - 0.6) < 1e-6:
            break
        time.sleep(0.2)
    assert lights["lights"]["ceiling_light"]["location"][0] == pytest.approx(0.6)
    assert lights["light_key"] != light_key
    # GI follows: the client switches to the new key and fresh maps arrive from the workers.
    viewer.wait_for_function(f"window.__gimap.client.lightKey === {lights['light_key']!r} && "
                             "window.__gimap.client.stats.fresh && "
                             f"window.__gimap.client.current.lightKey === {lights['light_key']!r}",
                             timeout=120000)
    viewer.evaluate("document.querySelector('.lil-gui').style.display = 'none'")
    settle(viewer)
    after = shot(viewer, artifacts / "viewer_light_moved.png")
    assert np.abs(after.astype(int) - before.astype(int)).mean() > 2
    # Put the light back (the farm is shared by the module's tests); its maps are still there.
    viewer.evaluate("window.__gimap.setLight('ceiling_light', {location: [0, 0, 1.98]})")
    viewer.wait_for_function(f"window.__gimap.client.lightKey === {light_key!r} && "
                             f"window.__gimap.client.current.lightKey === {light_key!r}",
                             timeout=60000)


def test_screenshot_matches_the_expected_image(viewer, artifacts):
    """Fixed camera, seeded bake, no animation: within a pixel tolerance of the expected image."""
    actual = shot(viewer)
    expected_path = EXPECTED / "cornell_ceiling.png"
    if os.environ.get("GIMAP_UPDATE_SCREENSHOTS"):
        EXPECTED.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(expected_path), actual)
    expected = cv2.imread(str(expected_path))
    assert expected is not None, f"{expected_path} is missing (GIMAP_UPDATE_SCREENSHOTS=1 makes it)"
    diff = np.abs(actual.astype(int) - expected.astype(int))
    bad = (diff.max(axis=-1) > 12).mean()
    if bad > 0.01:
        cv2.imwrite(str(artifacts / "screenshot_actual.png"), actual)
        cv2.imwrite(str(artifacts / "screenshot_expected.png"), expected)
        cv2.imwrite(str(artifacts / "screenshot_diff.png"), np.clip(diff * 4, 0, 255).astype(np.uint8))
    assert bad <= 0.01, f"{bad:.2%} of pixels differ by more than 12 levels"


def test_a_light_change_by_one_visitor_reaches_every_open_viewer(viewer, viewer_farm, browser):
    """Issue 27: a second viewer gets the new direct light (the `lights` of the event, not only
    its key) and ends on fresh GI for the new light key."""
    other = browser.new_page(viewport=VIEWPORT)
    other.goto(f"{viewer_farm.base}/")
    other.wait_for_function("window.__gimap && window.__gimap.state.giReady", timeout=90000)
    lamp = "window.__gimap.state.lights.ceiling_light"
    energy = other.evaluate(f"{lamp}.userData.blender.energy")
    before = other.evaluate(f"{lamp}.intensity")
    try:
        viewer.evaluate(f"window.__gimap.setLight('ceiling_light', {{energy: {2 * energy}}})")
        other.wait_for_function(f"Math.abs({lamp}.intensity - {2 * before}) < 1e-3 * {before}",
                                timeout=30000)
        key = httpx.get(f"{viewer_farm.base}/api/v1/lights").json()["light_key"]
        other.wait_for_function(f"window.__gimap.client.lightKey === {key!r} && "
                                "window.__gimap.client.stats.fresh && "
                                f"window.__gimap.client.current.lightKey === {key!r}",
                                timeout=120000)
        # Its light holds the new parameters (what its panel shows).
        assert other.evaluate(f"{lamp}.userData.blender.energy") == pytest.approx(2 * energy)
    finally:  # the farm is shared by the module's tests: put the lamp back
        viewer.evaluate(f"window.__gimap.setLight('ceiling_light', {{energy: {energy}}})")
        other.wait_for_function(f"Math.abs({lamp}.intensity - {before}) < 1e-3 * {before}",
                                timeout=30000)
        other.close()
