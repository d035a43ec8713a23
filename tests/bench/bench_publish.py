"""Publishing for the web (issue 28): how big a published tree is, how soon its first GI frame
shows from a static host on a slow network, against the same through the farm, and what a
three.js app using the package pays for it (its frame time, the main thread's longest task).

The demo and the classroom ("Japanese Classroom" by NovaZeeke, CC-BY 3.0, ../shared/scenes),
both baked to depth 3 with the camera's rings (`--levels 1`), published with
`python -m farm publish`, served by nginx (no farm process) and, for comparison, by the farm
itself (`farm serve --workers 0`: the same maps, no renders). Headless Chromium with the
network emulated by the DevTools protocol (10 Mbit/s down and up, 40 ms round trip), a fresh
browser each run, 1280 x 720. SwiftShader renders on the CPU, so the frame times are far
slower than on a GPU: the ratio with GI off is the figure to read.
"""

from __future__ import annotations

import json
import shutil
import statistics
import subprocess
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

from bench_classroom import with_bounds_box
from common import WORK, demo_store, table, write
from helpers import CHROMIUM, CHROMIUM_FLAGS, ROOT, TEST_VIEWER, FarmServer, run_farm
from support.nginx import IMMUTABLE, Nginx

CLASSROOM = Path(__file__).resolve().parents[3] / "shared" / "scenes" / "classroom.blend"
DEMO_BAKE = ("--depth", "3", "--levels", "1", "--res", "32", "--samples", "32")
CLASSROOM_BAKE = ("--depth", "3", "--levels", "1", "--res", "32", "--samples", "16",
                  "--bounds", "RoomBounds")
NETWORK = {"offline": False, "latency": 40, "downloadThroughput": 10e6 / 8,
           "uploadThroughput": 10e6 / 8}
TARGETS_S = {"demo": 3.0, "classroom": 5.0}
ROUNDS = 3
SIZE = {"width": 1280, "height": 720}
USER_APP = ROOT / "tests" / "viewer" / "user_app" / "index.html"


def stores() -> dict[str, Path]:
    _, demo = demo_store("demo_d3", *DEMO_BAKE)
    classroom = WORK / "publish_classroom"
    if not (classroom / "store.sqlite").is_file():
        blend = with_bounds_box(CLASSROOM)
        run_farm("bake", blend, "--out", classroom, *CLASSROOM_BAKE, check=True, timeout=7200)
    return {"demo": demo, "classroom": classroom}


def sizes(site: Path) -> dict:
    manifest = json.loads((site / "gimap.json").read_text())
    maps = [p.stat().st_size for p in (site / "maps").rglob("*.png")]
    index = sum((site / p).stat().st_size for p in manifest["nodes"].values())
    app = sum(p.stat().st_size for p in [site / "index.html", *(site / "assets").rglob("*")]
              if p.is_file())
    total = sum(p.stat().st_size for p in site.rglob("*") if p.is_file())
    return {"nodes": len(maps), "maps_bytes": sum(maps), "per_node_bytes": sum(maps) / len(maps),
            "index_bytes": index, "glb_bytes": (site / manifest["gltf_url"]).stat().st_size,
            "app_bytes": app, "total_bytes": total}


def first_gi(url: str) -> dict:
    """Seconds from navigation to the viewer's first GI frame, on the emulated network."""
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        page = browser.new_page(viewport=SIZE)
        cdp = page.context.new_cdp_session(page)
        cdp.send("Network.enable")
        cdp.send("Network.emulateNetworkConditions", NETWORK)
        page.goto(url)
        page.wait_for_function("window.__gimap && window.__gimap.timing && window.__gimap.timing.firstGi",
                               timeout=300000)
        timing = page.evaluate("window.__gimap.timing")
        browser.close()
    return {k: timing[k] / 1000 for k in ("manifest", "gltf", "firstFrame", "firstGi")
            if isinstance(timing.get(k), (int, float))}


#: The user page's walk: seconds, metres a second (along the camera's view, level).
WALK_S, WALK_SPEED = 6.0, 0.8


def user_page(app_url: str, tree: str, worker: bool) -> dict:
    """The package in a plain three.js page: the main thread's longest task while the first
    maps load and while a walk loads more (maps decoded in the worker, or on the main thread
    as before), and its frame time with GI against GI off (same page, same run)."""
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        page = browser.new_page(viewport=SIZE)
        page.goto(f"{app_url}?tree={tree}&w={SIZE['width']}&h={SIZE['height']}"
                  f"&worker={int(worker)}")
        page.wait_for_function("window.result && (window.result.ready || window.result.error)",
                               timeout=300000)
        result = page.evaluate("window.result")
        if result["error"]:
            raise RuntimeError(result["error"])
        page.wait_for_function("window.result.idle", timeout=120000)
        loading = page.evaluate("window.result.longestTaskMs")
        walk = page.evaluate(f"window.walk({WALK_S}, {WALK_SPEED})")
        frames = page.evaluate("window.timeFrames(8)")
        browser.close()
    return {"longest_task_loading_ms": loading, "longest_task_walk_ms": walk["longestTaskMs"],
            "walk_bytes": walk["bytes"], **frames}


def user_app(work: Path) -> Path:
    app = work / "user_app"
    shutil.rmtree(app, ignore_errors=True)
    app.mkdir(parents=True)
    packed = subprocess.run(["npm", "pack", "--json", "--pack-destination", str(work)],
                            cwd=ROOT / "viewer", check=True, capture_output=True, text=True)
    tarball = work / json.loads(packed.stdout)[0]["filename"]
    (app / "package.json").write_text('{"name": "user-app", "private": true, "type": "module"}')
    subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--prefer-offline",
                    "--loglevel=error", str(tarball), "three@0.187.0"], cwd=app, check=True,
                   capture_output=True)
    shutil.copy(USER_APP, app / "index.html")
    return app


def main() -> dict:
    work = WORK / "publish"
    work.mkdir(parents=True, exist_ok=True)
    app = user_app(work)
    result = {"network": NETWORK, "size": SIZE, "scenes": {}}
    for name, store in stores().items():
        site = work / f"site_{name}"
        t0 = time.perf_counter()
        run_farm("publish", store, site, "--viewer", TEST_VIEWER, check=True)
        publish_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_farm("publish", store, site, "--viewer", TEST_VIEWER, check=True)
        again_s = time.perf_counter() - t0
        row = {"publish_s": publish_s, "publish_again_s": again_s, **sizes(site)}
        with Nginx(work / f"nginx_{name}", {"/site/": (site, IMMUTABLE), "/app/": (app, None)}) as ng:
            row["static"] = [first_gi(f"{ng.base}/site/") for _ in range(ROUNDS)]
            row["user_page"] = {k: user_page(f"{ng.base}/app/index.html", "/site/", k == "worker")
                                for k in ("main thread", "worker")}
        with FarmServer(store, workers=0, timeout=120) as farm:
            row["farm"] = [first_gi(f"{farm.base}/") for _ in range(ROUNDS)]
        result["scenes"][name] = row
    return report(result)


def report(result: dict) -> dict:
    med = lambda runs, k: statistics.median(r[k] for r in runs)  # noqa: E731
    lines = ["# Publishing for the web", "", __doc__.split("\n\n", 1)[1].strip(), "",
             "## Size of a published tree", ""]
    rows = []
    for name, r in result["scenes"].items():
        rows.append([name, r["nodes"], f"{r['total_bytes'] / 1e6:.2f} MB",
                     f"{r['per_node_bytes'] / 1e3:.1f} KB", f"{r['index_bytes'] / 1e3:.1f} KB",
                     f"{r['glb_bytes'] / 1e6:.2f} MB", f"{r['app_bytes'] / 1e6:.2f} MB",
                     f"{r['publish_s']:.1f} s", f"{r['publish_again_s']:.1f} s"])
    lines += table(["scene", "nodes", "total", "per node (maps)", "node index", "scene.glb",
                    "viewer app", "publish", "publish again (nothing new)"], rows)
    lines += ["", "## Time to the first GI frame (median of "
              f"{ROUNDS} fresh browsers, 10 Mbit/s, 40 ms RTT)", ""]
    rows = []
    for name, r in result["scenes"].items():
        s, f = r["static"], r["farm"]
        rows.append([name, f"{med(s, 'manifest'):.2f} s", f"{med(s, 'gltf'):.2f} s",
                     f"**{med(s, 'firstGi'):.2f} s**", f"{med(f, 'firstGi'):.2f} s",
                     f"{med(s, 'firstGi') / med(f, 'firstGi'):.2f}",
                     f"<= {TARGETS_S[name]:.0f} s",
                     "met" if med(s, "firstGi") <= TARGETS_S[name] else "missed"])
    lines += table(["scene", "static: manifest", "static: scene.glb", "static: first GI",
                    "farm: first GI", "static / farm", "target", ""], rows)
    lines += ["", "## The package in a plain three.js page (1280 x 720, from nginx)", "",
              "tests/viewer/user_app/index.html: three.js, GLTFLoader, gimap-three installed from "
              "its packed tarball. The main thread's longest task (PerformanceObserver "
              "'longtask') while the first batch's maps load, and during a walk of "
              f"{WALK_S:.0f} s at {WALK_SPEED} m/s that loads more; maps decoded on the main "
              "thread (as before: OffscreenCanvas pixels, rgbe8 and half floats in the page) "
              "against in the decoding worker (gi/decode_worker.js, now the default).", ""]
    rows = []
    for name, r in result["scenes"].items():
        for how, u in r["user_page"].items():
            rows.append([name, how, f"{u['longest_task_loading_ms']:.0f} ms",
                         f"{u['longest_task_walk_ms']:.0f} ms ({u['walk_bytes'] / 1e3:.0f} KB loaded)",
                         f"{u['warp_ms']:.0f} ms", f"{u['off_ms']:.0f} ms",
                         f"{u['warp_ms'] / u['off_ms']:.2f}"])
    lines += table(["scene", "maps decoded on", "longest task, loading", "longest task, walking",
                    "frame, GI", "frame, GI off", "ratio"], rows)
    lines += ["", 'Scene: "Japanese Classroom" by NovaZeeke, CC-BY 3.0.']
    write("publish", result, lines)
    return result


if __name__ == "__main__":
    main()
