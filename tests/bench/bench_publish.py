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
    return {k: timing[k] / 1000 for k in ("manifest", "gltf", "firstLocate", "firstAnswer",
                                          "firstMap", "firstFrame", "firstGi")
            if isinstance(timing.get(k), (int, float))}


def transfer_sizes(base: str, site: Path) -> dict:
    """Bytes on the wire, from a compressing host, of the scene and of the viewer app's scripts
    (all of them together)."""
    import httpx
    manifest = json.loads((site / "gimap.json").read_text())
    out = {"glb": {"bytes": 0, "wire_bytes": 0}, "scripts": {"bytes": 0, "wire_bytes": 0}}
    scripts = sorted((site / "assets").glob("*.js"))
    for label, rel in (("glb", manifest["gltf_url"]),
                       *(("scripts", f"assets/{p.name}") for p in scripts)):
        with httpx.stream("GET", f"{base}/site/{rel}", headers={"Accept-Encoding": "gzip"},
                          timeout=60) as r:
            r.raise_for_status()
            wire = sum(len(chunk) for chunk in r.iter_raw())
        out[label]["bytes"] += (site / rel).stat().st_size
        out[label]["wire_bytes"] += wire
    return out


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
        shutil.rmtree(site, ignore_errors=True)  # a first publish (and its size) from nothing
        t0 = time.perf_counter()
        run_farm("publish", store, site, "--viewer", TEST_VIEWER, check=True)
        publish_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_farm("publish", store, site, "--viewer", TEST_VIEWER, check=True)
        again_s = time.perf_counter() - t0
        row = {"publish_s": publish_s, "publish_again_s": again_s, **sizes(site)}
        locations = {"/site/": (site, IMMUTABLE), "/app/": (app, None)}
        with Nginx(work / f"nginx_{name}_gzip", locations, gzip=True) as ng:
            row["static_gzip"] = [first_gi(f"{ng.base}/site/") for _ in range(ROUNDS)]
            row["transfer_gzip"] = transfer_sizes(ng.base, site)
        with Nginx(work / f"nginx_{name}", locations) as ng:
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
              f"{ROUNDS} fresh browsers, 10 Mbit/s, 40 ms RTT)", "",
              "From navigation, in the viewer app: the manifest read, scene.glb loaded, the first "
              "map in (decoded, on the GPU), the first frame drawn with GI. The last column is "
              "that first frame's own cost once both the scene and a map are in: what the page "
              "does for its first frame on SwiftShader, this machine's CPU renderer (compiling "
              "the shaders, the shadow maps, the frame itself). The compressing host: the same folder from nginx with "
              "gzip on for scripts, JSON and .glb, as many static hosts and CDNs serve.", ""]
    rows = []
    for name, r in result["scenes"].items():
        for label, runs in (("nginx", r["static"]), ("nginx, gzip", r.get("static_gzip")),
                            ("the farm", r["farm"])):
            if not runs:
                continue
            first = med(runs, "firstGi")
            ready = statistics.median(max(x["gltf"], x.get("firstMap", 0.0)) for x in runs)
            rows.append([name, label, f"{med(runs, 'manifest'):.2f} s",
                         f"{med(runs, 'gltf'):.2f} s",
                         f"{med(runs, 'firstMap'):.2f} s" if all("firstMap" in x for x in runs)
                         else "", f"**{first:.2f} s**", f"{first - ready:.2f} s",
                         f"<= {TARGETS_S[name]:.0f} s",
                         "met" if first <= TARGETS_S[name] else "missed"])
    lines += table(["scene", "served by", "manifest", "scene.glb", "first map in",
                    "first GI frame", "of which the first frame itself", "target", ""], rows)
    wire = [(name, r["transfer_gzip"]) for name, r in result["scenes"].items()
            if "transfer_gzip" in r]
    if wire:
        lines += ["", "Bytes on the wire from the compressing host: " + "; ".join(
            f"{name}: " + ", ".join(f"{k} {v['bytes'] / 1e6:.2f} -> {v['wire_bytes'] / 1e6:.2f} MB"
                                    for k, v in w.items()) for name, w in wire) + "."]
    reading = []
    for name, r in result["scenes"].items():
        runs = r.get("static_gzip") or r["static"]
        data = med(runs, "firstMap") if all("firstMap" in x for x in runs) else None
        first = med(runs, "firstGi")
        if data is None:
            continue
        reading.append(f"{name}: the first GI frame {first:.2f} s (target {TARGETS_S[name]:.0f} "
                       f"s, {'met' if first <= TARGETS_S[name] else 'missed'}); what the "
                       f"network and the page decide, up to the first map in, {data:.2f} s "
                       f"({'within' if data <= TARGETS_S[name] else 'over'} the target), the "
                       f"rest the first frame's own work on this CPU renderer")
    if reading:
        lines += ["", "Reading, from the compressing host: " + "; ".join(reading) + "."]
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
