"""A published tree on a static host, and the package in a three.js app of its own (issue 28).

`python -m farm publish` writes a folder; nginx serves it with no farm process running. The
viewer app from that folder shows the frame the same app shows on the farm, and a walk loads
the neighbours' maps. A plain three.js page (tests/viewer/user_app/index.html: three, its
GLTFLoader and gimap-three installed with npm from the packed tarball, no file of the app) loads
the same folder, shows GI, and disposes without leaving a texture or a program behind.
"""

from __future__ import annotations

import io
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from helpers import ROOT, TEST_VIEWER, FarmServer, run_farm
from support.nginx import Nginx
from support.viewer_page import open_viewer, settled

VIEWER = ROOT / "viewer"
USER_APP = Path(__file__).with_name("user_app") / "index.html"
#: The oldest and the newest three.js of the package's peer range (viewer/package.json).
THREE_VERSIONS = ("0.170.0", "0.187.0")
SMALL = {"width": 240, "height": 180}


@pytest.fixture(scope="module")
def published(cornell_store, tmp_path_factory):
    root, _ = cornell_store
    out = tmp_path_factory.mktemp("published") / "site"
    run_farm("publish", root, out, "--viewer", TEST_VIEWER, check=True)
    return out


@pytest.fixture(scope="module")
def user_apps(tmp_path_factory):
    """Project folders apps/<three version>/, each with that three.js and gimap-three installed
    from `npm pack`'s tarball, and the tarball."""
    if shutil.which("npm") is None:
        pytest.fail("npm is not installed")
    work = tmp_path_factory.mktemp("user_app")
    packed = subprocess.run(["npm", "pack", "--json", "--pack-destination", str(work)],
                            cwd=VIEWER, check=True, capture_output=True, text=True)
    tarball = work / json.loads(packed.stdout)[0]["filename"]
    for version in THREE_VERSIONS:
        app = work / "apps" / version
        app.mkdir(parents=True)
        (app / "package.json").write_text(json.dumps({"name": "user-app", "private": True,
                                                      "type": "module"}))
        subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--prefer-offline",
                        "--loglevel=error", str(tarball), f"three@{version}"],
                       cwd=app, check=True, capture_output=True, text=True, timeout=300)
        shutil.copy(USER_APP, app / "index.html")
    return work / "apps", tarball


@pytest.fixture(scope="module")
def host(published, user_apps, tmp_path_factory):
    apps, _ = user_apps
    with Nginx(tmp_path_factory.mktemp("nginx"), {"/tree/": (published, None),
                                                  "/apps/": (apps, None)}) as nginx:
        yield nginx


def gi_only_frame(browser, base: str, size: dict):
    """The viewer at ``base`` (its page, to go on with) and its GI view at the scene camera,
    as an RGB array."""
    from PIL import Image
    page = open_viewer(browser, base, size)
    page.evaluate("window.__gimap.setView('GI only')")
    page.wait_for_function("window.__gimap.client.fade >= 1 && window.__gimap.client.queue.length === 0"
                           " && window.__gimap.client.downloading === 0", timeout=60000)
    # Both frames at rest, their samples averaged: a frame caught mid-average on a loaded
    # machine differs from a converged one by its anti-aliasing alone.
    settled(page)
    return page, np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))


def test_the_folder_is_complete_and_content_named(published):
    manifest = json.loads((published / "gimap.json").read_text())
    assert manifest["format"] == 1 and manifest["farm"] is None
    for url in (manifest["gltf_url"], manifest["view"]["url"], *manifest["nodes"].values()):
        assert (published / url).is_file(), url
    index = json.loads((published / manifest["nodes"][manifest["light_key"]]).read_text())
    for key, content_hash, *centre in index["nodes"]:
        level = len(bin(key)) // 3 - 1  # the tag bit's position / 3
        assert (published / f"maps/{manifest['light_key']}/{level}/{key}-{content_hash}.png").is_file()
        assert len(centre) == 3
    assert (published / "index.html").is_file() and any((published / "assets").iterdir())


def test_published_viewer_on_nginx_shows_the_farms_frame(browser, cornell_store, host, artifacts):
    root, _ = cornell_store
    size = SMALL
    with FarmServer(root, workers=0) as farm:
        page, on_farm = gi_only_frame(browser, farm.base, size)
        page.close()
    page, static = gi_only_frame(browser, f"{host.base}/tree", size)  # nginx alone from here on
    assert page.evaluate("window.__gimap.state.source") == "published folder"
    from skimage.metrics import structural_similarity
    ssim = structural_similarity(on_farm, static, channel_axis=2)
    from PIL import Image
    Image.fromarray(np.concatenate([on_farm, static], axis=1)).save(
        artifacts / "publish_farm_vs_nginx.png")
    assert on_farm.mean() > 10, "the farm's frame shows no GI to compare"
    assert ssim >= 0.99, ssim
    # A walk across the box loads the nodes around where it goes, from the folder.
    before = page.evaluate("({r: window.__gimap.client.stats.requests, b: window.__gimap.client.stats.bytes})")
    page.evaluate("""async () => {
      const g = window.__gimap;
      for (let i = 0; i <= 20; i++) {
        g.camera.position.set(-0.8 + 0.08 * i, 1.0, 0.5);
        g.controls.target.set(-0.8 + 0.08 * i, 1.0, -0.5);
        await new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
      }
    }""")
    page.wait_for_function("window.__gimap.client.downloading === 0", timeout=30000)
    after = page.evaluate("({r: window.__gimap.client.stats.requests, b: window.__gimap.client.stats.bytes, "
                          "failed: window.__gimap.client.stats.failedDownloads})")
    assert after["r"] > before["r"] and after["failed"] == 0
    page.close()


@pytest.mark.parametrize("three, worker", [(v, True) for v in THREE_VERSIONS]
                         + [(THREE_VERSIONS[-1], False)])
def test_a_plain_three_app_shows_gi_from_the_package_and_disposes_cleanly(browser, host, user_apps,
                                                                         three, worker, artifacts):
    """The oldest and the newest three.js of the range, maps decoded in the worker; and where
    no worker is wanted, on the main thread."""
    _, tarball = user_apps
    page = browser.new_page(viewport={"width": 256, "height": 192})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{host.base}/apps/{three}/index.html?tree=/tree/&worker={int(worker)}")
    page.wait_for_function("window.result && (window.result.ready || window.result.error)",
                           timeout=90000)
    result = page.evaluate("window.result")
    assert result["error"] is None, result["error"]
    assert result["isStatic"] and result["patched"] > 0
    seen = page.evaluate("window.measure()")
    page.screenshot(path=str(artifacts / f"publish_user_app_three_{three}_worker_{int(worker)}.png"))
    assert seen["resident"] > 0 and seen["bytes"] > 0
    assert seen["worker"] == worker  # off the main thread, unbundled too (or not, when asked)
    assert seen["warp"] > seen["off"] + 5, seen  # the GI lights the box
    assert seen["precompiled"] >= 2, seen  # attach's auto mode compiled a fade's variant ahead
    after = page.evaluate("window.disposeAll()")
    before = result["before"]
    assert after == before, (before, after)
    assert not errors, errors
    page.close()
    # The tarball holds the package, not the app.
    listing = subprocess.run(["tar", "tzf", str(tarball)], capture_output=True, text=True,
                             check=True).stdout.split()
    assert "package/src/index.js" in listing and "package/index.d.ts" in listing
    assert not any(name.endswith(("main.js", "lights.js", ".html")) for name in listing)


def test_a_folder_with_two_light_states_switches_between_them(browser, cornell_store, tmp_path):
    from addon.core.store import BAKED, Store
    root = tmp_path / "store"
    shutil.copytree(cornell_store[0], root)
    with Store(root) as store:  # a second state: the lamp dimmed (its maps carried over as is)
        old = store.meta["light_key"]
        dimmed = {name: {**p, "energy": p["energy"] / 4} for name, p in store.light_state(old).items()}
        new = store.put_light_state(dimmed)
        for node in store.nodes():
            if store.status(node.key, old) == BAKED:
                store.adopt_map(node.key, old, new, 0.0)
    (tmp_path / "lights.json").write_text(json.dumps([old, new]))
    site = tmp_path / "site"
    run_farm("publish", root, site, "--lights", tmp_path / "lights.json", "--viewer", TEST_VIEWER,
             check=True)
    with Nginx(tmp_path / "nginx", {"/site/": (site, None)}) as nginx:
        asked = []
        page = open_viewer(browser, f"{nginx.base}/site", SMALL, asked.append)
        assert page.evaluate("window.__gimap.gi.lightKeys") == [old, new]
        name = next(iter(dimmed))
        before = page.evaluate(f"window.__gimap.state.lights[{name!r}].intensity")
        page.evaluate(f"window.__gimap.gi.setLightState({new!r})")
        page.wait_for_function(f"window.__gimap.client.current && window.__gimap.client.current.lightKey === {new!r}",
                               timeout=30000)
        after = page.evaluate(f"window.__gimap.state.lights[{name!r}].intensity")
        assert after == pytest.approx(before / 4)  # the direct light follows the state
        assert any(f"/site/maps/{new}/" in url for url in asked)  # and the GI is the state's
        page.close()


def test_a_folder_naming_a_farm_takes_its_renders_and_light_changes_from_it(browser, cornell_store,
                                                                            tmp_path):
    """The folder on one origin (nginx), the farm on another that allows it: the viewer asks
    the farm (its answers, its maps, its events) and shows the farm's light state."""
    root, _ = cornell_store
    site = tmp_path / "site"
    with Nginx(tmp_path / "nginx", {"/site/": (site, None)}) as nginx:
        with FarmServer(root, "--allowed-origins", nginx.base, workers=0) as farm:
            run_farm("publish", root, site, "--farm", f"{farm.base}/", "--viewer", TEST_VIEWER,
                     check=True)
            asked = []
            page = open_viewer(browser, f"{nginx.base}/site", SMALL, asked.append)
            assert page.evaluate("window.__gimap.state.source") == "farm"
            assert any(u.startswith(f"{farm.base}/api/v1/around") for u in asked)
            assert any(u.startswith(f"{farm.base}/maps/") for u in asked)
            assert page.evaluate("window.__gimap.client.stats.events") >= 1  # the farm's hello
            page.close()
