"""Viewer: frame time with GI warping against GI off (same browser run, ratio) at 1280 x 720,
with the GI computed at each resolution of the GI pass (viewer/src/gimap.js) and what each
costs the frame against the GI at every fragment (SSIM, mean error),
the time from a node-ready event to the first frame that uses the node, and the time to the
first lit frame and to the first GI frame on the demo and on the classroom (a real scene:
"Japanese Classroom" by NovaZeeke, CC-BY 3.0, see ../shared/scenes/README.md).

Headless Chromium with WebGL2 on SwiftShader (CPU), so absolute frame times are far slower than
on a GPU; the ratio is the figure to read.
"""

from __future__ import annotations

import json
import shutil
import statistics
import time
from pathlib import Path

import httpx
import numpy as np

from playwright.sync_api import sync_playwright

from common import WORK, in_order, table, write
from helpers import CHROMIUM, CHROMIUM_FLAGS, FarmServer, farm_idle, run_farm
from support.viewer_page import linear_frame

ROUNDS, FRAMES = 4, 5
#: The GI pass's resolutions timed (1: the GI at every fragment, no pass).
RESOLUTIONS = (1, 0.5, 0.25)
CLASSROOM = Path(__file__).resolve().parents[3] / "shared" / "scenes" / "classroom.blend"
#: A small prebake (the root, the camera's path and its rings): the first map is what is
#: measured.
FIRST_BAKE = ("--depth", "2", "--levels", "0", "--res", "16", "--samples", "8", "--no-denoise")


def first_frames(name: str, blend: Path) -> dict:
    """Milliseconds from navigation to each step of the first GI frame, in a fresh browser."""
    store = WORK / f"first_{name}"
    if not (store / "store.sqlite").is_file():
        run_farm("bake", blend, "--out", store, *FIRST_BAKE, check=True)
    with FarmServer(store, timeout=120) as server, sync_playwright() as p:
        # A visitor meets a running farm: its worker has loaded the scene (on two cores, a
        # worker loading it beside the browser slows both).
        deadline = time.time() + 300
        while time.time() < deadline and not httpx.get(f"{server.base}/api/v1/workers").json()["workers"]:
            time.sleep(0.5)
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        page.goto(f"{server.base}/")
        page.wait_for_function("window.__gimap.timing && window.__gimap.timing.firstGi",
                               timeout=300000)
        timing = page.evaluate("window.__gimap.timing")
        # SwiftShader draws a 1280 x 720 frame in seconds: the walk is drawn smaller, for more
        # frames (its requests depend on where the camera goes, not on the frame's size).
        page.set_viewport_size({"width": WALK_SIZE[0], "height": WALK_SIZE[1]})
        page.wait_for_function(CANVAS_WIDTH.format(width=WALK_SIZE[0]), timeout=60000)
        pose = page.evaluate(POSE)
        timing["walk"] = walk(page)
        if name == "classroom":
            page.set_viewport_size({"width": 1280, "height": 720})
            # The canvas follows the window's resize event, not the call: every frame read
            # after it is 1280 wide.
            page.wait_for_function(CANVAS_WIDTH.format(width=1280), timeout=60000)
            page.evaluate(f"({SET_POSE})({json.dumps(pose)})")  # back to the scene camera
            timing["settled_s"] = settle(page, server)
            timing["resolution_error"] = resolution_error(page)
            timing["frames"] = frame_times(page, ROOM_ROUNDS, ROOM_FRAMES)
        browser.close()
    timing["glb_bytes"] = (store / "scene.glb").stat().st_size
    return timing


#: The canvas is drawn at this width (CSS pixels).
CANVAS_WIDTH = "window.__gimap.renderer.domElement.style.width === '{width}px'"

#: The walk of walk(): this many seconds at this speed, level, to and fro between the scene
#: camera and its mirror image through the bounds' centre (the walk stays in the tree), drawn at
#: WALK_SIZE.
WALK_S, WALK_SPEED = 10.0, 0.8
WALK_SIZE = (320, 180)

#: No node is fading in (the viewer's frame at rest, not one that samples twice a node). On the
#: cold store every node rendered on demand fades in as it arrives: the wait lasts until they
#: are all in.
NO_FADE = "window.__gimap.client.fading.size === 0"
#: The stock three.js materials in place of the viewer's (GI patch and the app's soft shadows),
#: as a three.js app without this library draws the scene.
STOCK_MATERIALS = """() => { window.__gimap.scene.traverse((o) => {
  for (const m of (o.isMesh ? [].concat(o.material) : [])) {
    m.onBeforeCompile = () => {}; m.customProgramCacheKey = () => 'stock'; m.needsUpdate = true;
  } }); }"""


#: The client has every node its batches named: none downloading or queued, fading in, or
#: waiting to join the blend's candidates.
SETTLED = """(() => { const c = window.__gimap.client; return c.inflight.size === 0
  && c.queue.length === 0 && c.fading.size === 0 && !c.cellsDirty; })()"""


def settle(page, server, timeout: float = 600.0) -> float | None:
    """Waits until the farm renders nothing (its queue empty, no worker busy: on two cores a
    worker rendering beside the browser slows its frames) and the client holds what it asked
    for (SETTLED), twice a second apart; then the frames timed are the viewer's at rest.
    Returns the seconds it waited, None where it gave up after ``timeout`` (the report says
    so: the frames were timed beside renders)."""
    start = time.time()
    calm = 0
    while time.time() - start < timeout and calm < 2:
        calm = calm + 1 if farm_idle(server) and page.evaluate(SETTLED) else 0
        time.sleep(1)
    return time.time() - start if calm == 2 else None


def frame_times(page, rounds: int, frames: int) -> dict:
    """Milliseconds a frame, per round: GI warp at each of RESOLUTIONS and GI off alternating
    (so drift in the machine's speed hits all alike), then the stock three.js materials;
    "warp" is the library's default resolution. The viewer's materials do not come back after
    the stock round: call it last on a page."""
    default = page.evaluate("window.__gimap.gi.resolution")
    times = {f"warp@{r}": [] for r in RESOLUTIONS} | {"off": []}
    for _ in range(rounds):
        for key in times:
            mode, _, r = key.partition("@")
            # A frame at rest, not one while a node fades in (whose variant samples twice).
            page.wait_for_function(NO_FADE, timeout=600000)
            page.evaluate(f"window.__gimap.setMode('{mode}')")
            page.evaluate(f"window.__gimap.setResolution({r or default})")
            page.evaluate("window.__gimap.timeFrames(1)")
            times[key].append(page.evaluate(f"window.__gimap.timeFrames({frames})"))
    page.evaluate(f"window.__gimap.setResolution({default})")
    times["warp"] = times[f"warp@{default}"]
    times["default_resolution"] = default
    page.evaluate(STOCK_MATERIALS)
    page.evaluate("window.__gimap.timeFrames(1)")  # compiles the stock programs
    times["stock"] = [page.evaluate(f"window.__gimap.timeFrames({frames})") for _ in range(rounds)]
    return times


def resolution_error(page) -> dict:
    """What the GI pass at each of RESOLUTIONS costs the frame: its linear frame against the one
    with the GI at every fragment, SSIM of their grey (each tone-mapped x / (1 + x), gamma 2.2)
    and the mean absolute difference over the mean."""
    from skimage.metrics import structural_similarity
    default = page.evaluate("window.__gimap.gi.resolution")
    page.wait_for_function(NO_FADE, timeout=600000)
    frames = {}
    for r in RESOLUTIONS:
        page.evaluate(f"window.__gimap.setResolution({r})")
        frames[r] = linear_frame(page)
    page.evaluate(f"window.__gimap.setResolution({default})")
    grey = lambda f: (np.clip(f / (1 + f), 0, 1) ** (1 / 2.2)) @ [0.2126, 0.7152, 0.0722]  # noqa: E731
    full = frames[RESOLUTIONS[0]]
    return {str(r): {"ssim": float(structural_similarity(grey(full), grey(frames[r]), data_range=1.0)),
                     "error": float(np.abs(frames[r] - full).mean() / full.mean())}
            for r in RESOLUTIONS[1:]}


#: The camera's position and orbit target (three.js space), and setting them again.
POSE = "[window.__gimap.camera.position.toArray(), window.__gimap.controls.target.toArray()]"
SET_POSE = """([p, t]) => { const g = window.__gimap;
  g.camera.position.fromArray(p); g.controls.target.fromArray(t); g.controls.update(); }"""

#: The classroom's frame is timed too (a real room: glossy and matte materials, 1280 x 720), in
#: fewer rounds, since SwiftShader draws it in seconds.
ROOM_ROUNDS, ROOM_FRAMES = 2, 3


def walk(page) -> dict:
    """Walk the camera WALK_S seconds at WALK_SPEED m/s, level, to and fro through the centre of
    the tree's bounds (from the scene camera to its mirror image there), through the frame loop:
    the bytes of maps fetched a second, the batches sent, the nodes resident and their GPU
    memory; and the nodes the walk asks the farm for, the blended warp's batches
    (neighbourhood.around at each frame's position) against the camera's root path alone (the
    single-node design before it)."""
    from addon.core import neighbourhood
    from addon.core import octree as oct
    out = page.evaluate("""async ([seconds, speed]) => {
      const g = window.__gimap, c = g.client;
      const frame = () => new Promise((r) => requestAnimationFrame(() => r()));
      const start = g.camera.position.clone(), bytes0 = c.stats.bytes, asked0 = c.asked;
      const mid = c.bounds.min.map((v, a) => 0.5 * (v + c.bounds.max[a]));
      const dir = new g.camera.position.constructor(...c.space.toThree(mid)).sub(start);
      dir.y = 0;
      // To the mirror image of the start through the centre and back; a camera at the centre
      // walks along its view, one way.
      const leg = dir.length() > 1e-6 ? 2 * dir.length() : Infinity;
      if (leg === Infinity) { g.camera.getWorldDirection(dir); dir.y = 0; }
      dir.normalize();
      const t0 = performance.now(), path = [];
      while (performance.now() - t0 < seconds * 1000) {
        const t = (performance.now() - t0) / 1000;
        const u = (speed * t) % (2 * leg), back = u > leg;
        const p = start.clone().addScaledVector(dir, back ? 2 * leg - u : u);
        const target = p.clone().addScaledVector(dir, back ? -1 : 1);
        g.camera.position.copy(p); g.controls.target.copy(target); g.controls.update();
        path.push(c.space.toBlender(p.toArray()));
        await frame();
      }
      const s = (performance.now() - t0) / 1000;
      return { seconds: s, bytesPerSecond: (c.stats.bytes - bytes0) / s, batches: c.asked - asked0,
               resident: c.cache.size, residentBytes: c.resident.bytes, path,
               bounds: c.bounds, depth: c.tree.depth };
    }""", [WALK_S, WALK_SPEED])
    tree = oct.Octree(out["bounds"]["min"], out["bounds"]["max"], out["depth"])
    inside = [p for p in out.pop("path") if tree.locate_point_key(p)]
    single, blended = set(), set()
    for p in inside:
        single.update(tree.leaf_path(p))
        for ring in neighbourhood.around(tree, p, tree.depth):
            for cell in ring.tolist():
                blended.update(oct.path_keys(cell))
    out.update(nodes_single=len(single), nodes_blended=len(blended))
    return out


def walk_notes(firsts: dict) -> list[str]:
    """What the walk's table says: whether the frames kept pace with the walk, and whether its
    batches were needed (the nodes its cells ask for against those already resident)."""
    notes = []
    for name, t in firsts.items():
        w = t["walk"]
        pace = ("kept pace" if w["seconds"] <= 1.2 * WALK_S
                else f"took {w['seconds']:.1f} s (SwiftShader's frames are slower than the walk)")
        covered = (f"its cells ask for {w['nodes_blended']} nodes and {w['resident']} are resident "
                   "at its end" + (", all asked for by batches before it (the camera's "
                                   "neighbourhood)" if not w["batches"] else ""))
        batches = f"{w['batches']} batch" + ("" if w["batches"] == 1 else "es")
        notes.append(f"- {name}: the {WALK_S:.0f} s walk {pace}; {batches}, {covered}.")
    return notes


def main() -> dict:
    blend = WORK / "cornell.blend"
    if not blend.is_file():
        run_farm("scene", "cornell", blend, check=True)
    store = WORK / "viewer_cold"
    shutil.rmtree(store, ignore_errors=True)
    run_farm("bake", blend, "--out", store, "--depth", "2", "--res", "32", "--samples", "16",
             "--no-denoise", "--no-prebake", check=True)
    result = {}
    with FarmServer(store) as server, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        page.goto(f"{server.base}/")
        page.wait_for_function("window.__gimap.state.giReady", timeout=180000)
        # Cold store: the root, then each level down to the leaf, is rendered on demand.
        page.wait_for_function("window.__gimap.client.current.level === 2", timeout=180000)
        upgrades = page.evaluate("window.__gimap.client.upgrades")
        settled = settle(page, server)
        errors = resolution_error(page)
        times = frame_times(page, ROUNDS, FRAMES)
        browser.close()
    firsts = {"demo": first_frames("demo", _demo_blend())}
    if CLASSROOM.is_file():
        firsts["classroom"] = first_frames("classroom", CLASSROOM)
    warp, off = statistics.median(times["warp"]), statistics.median(times["off"])
    stock = statistics.median(times["stock"])
    result = {"frame_ms": {"warp": warp, "off": off, "stock": stock}, "ratio": warp / off,
              "ratio_stock": warp / stock, "resolution_error": errors,
              "rounds": times, "upgrades": upgrades, "first_frames": firsts, "settled_s": settled}
    write("viewer", result, report(result))
    return result


def settled_cell(run: dict) -> str:
    """How long the farm and the client took to settle before ``run``'s frames were timed
    (its "settled_s"; "-" for a run from before settle)."""
    if "settled_s" not in run:
        return "-"
    seconds = run["settled_s"]
    return "not at rest: timed beside renders" if seconds is None else f"{seconds:.0f} s"


def room_frames(firsts: dict) -> list[str]:
    """The classroom's frame times (first_frames' "frames"), where the run timed them."""
    rows, rows_res = [], []
    for name, t in firsts.items():
        if "frames" not in t:
            continue
        warp, off, stock = (statistics.median(t["frames"][k]) for k in ("warp", "off", "stock"))
        rows.append([name, f"{warp:.0f} ms", f"{off:.0f} ms", f"{stock:.0f} ms",
                     f"{warp / off:.2f}", f"{warp / stock:.2f}", settled_cell(t)])
        rows_res.append([name, *resolution_cells(t["frames"], t.get("resolution_error"))])
    if not rows:
        return []
    return [f"A real room, timed the same way after its walk (median of {ROOM_ROUNDS} rounds of "
            f"{ROOM_FRAMES} frames, 1280 x 720, its scene camera; its store is first_frames' "
            "small prebake): the Cornell box has no glossy material, so its frame has no "
            "reflection march compiled in (viewer/src/gi/material.js, mayReflect); the "
            "classroom's desks, window frames and floor have one.", "",
            *table(["scene", "warp", "GI off", "stock three.js", "warp / off", "warp / stock",
                    "at rest after"], rows), "", "Its frame at each resolution of the GI pass:", "",
            *table(["scene", *resolution_header()], rows_res), ""]


def resolution_header() -> list[str]:
    return [f"warp / off at {r}" for r in RESOLUTIONS] + [
        f"SSIM, error against 1, at {r}" for r in RESOLUTIONS[1:]]


def resolution_cells(times: dict, errors: dict | None) -> list[str]:
    """Each resolution's frame time over GI off, then what it costs the frame (resolution_error)."""
    if "warp@1" not in times:  # a run from before the GI pass
        return ["-"] * (2 * len(RESOLUTIONS) - 1)
    off = statistics.median(times["off"])
    cells = [f"{statistics.median(times[f'warp@{r}']) / off:.2f}" for r in RESOLUTIONS]
    for r in RESOLUTIONS[1:]:
        e = (errors or {}).get(str(r))
        cells.append(f"{e['ssim']:.4f}, {100 * e['error']:.2f}%" if e else "-")
    return cells


def report(result: dict) -> list[str]:
    """The markdown of a run's result (main's, or viewer.json's)."""
    warp, off, stock = (result["frame_ms"][k] for k in ("warp", "off", "stock"))
    upgrades = result["upgrades"]
    firsts = {n: result["first_frames"][n]
              for n in in_order(result["first_frames"], ("demo", "classroom"))}
    size = lambda b: f"{b / 2 ** 20:.1f} MiB" if b >= 2 ** 20 else f"{b / 1024:.0f} KiB"  # noqa: E731
    first_rows = [[name, size(t['glb_bytes']), f"{t['manifest']:.0f}",
                   f"{t['gltf']:.0f}", f"{t['firstFrame']:.0f}", f"{t['firstAnswer']:.0f}",
                   f"{t['firstMap']:.0f}", f"{t['firstGi']:.0f}"] for name, t in firsts.items()]
    lines = ["# Viewer", "",
             "Headless Chromium, WebGL2 on SwiftShader (CPU rendering), 1280 x 720, the Cornell "
             f"box; median of {ROUNDS} alternating rounds of {FRAMES} frames (the warp at each "
             "resolution, GI off), then "
             f"{ROUNDS} rounds with the stock three.js materials in place of the viewer's: the "
             "frame a three.js app draws without this library. Each GI mode is compiled into the "
             "materials' programs (viewer/src/gi/material.js), so \"GI off\" is three.js's "
             "shading with the viewer's soft shadows; the frames are timed at rest: the farm "
             "idle (no render beside the browser on two cores), every node the client's "
             "batches named resident, none fading in (a fade compiles a second sample a node "
             "in). The GI is computed at "
             f"{result['rounds'].get('default_resolution', 1)} of the frame's width and height "
             "(the library's default: a GI pass into a smaller target, upsampled by the "
             "materials, viewer/src/gimap.js); the second table times each resolution in the "
             "same rounds, and gives what it costs the frame against the GI computed at every "
             "fragment (resolution 1): SSIM of the two frames' grey and their mean absolute "
             "difference over the mean.", "",
             *table(["measure", "value"], [
                 ["frame time, GI warp", f"{warp:.0f} ms"],
                 ["frame time, GI off (the viewer's shader, its GI mode off)", f"{off:.0f} ms"],
                 ["frame time, stock three.js materials (no GI library)", f"{stock:.0f} ms"],
                 ["ratio warp / off", f"{warp / off:.2f}"],
                 ["ratio warp / stock", f"{warp / stock:.2f}"],
                 ["farm and client at rest after", settled_cell(result)],
                 ["node-ready event to upgraded frame",
                  ", ".join(f"node {u['key']}: {u['ms']:.0f} ms" for u in upgrades) or "none seen"],
             ]), "",
             *table(["scene", *resolution_header()],
                    [["Cornell box", *resolution_cells(result["rounds"], result.get("resolution_error"))]]), "",
             *room_frames(firsts),
             "## Time to the first frame", "",
             "A fresh browser at 1280 x 720, milliseconds from navigation start: the manifest, "
             "scene.glb fetched and parsed, the first lit frame (direct light, shaders "
             "compiled), the first frame with GI (the first map fetched and decoded). Stores "
             "with a small prebake (root, camera path and the cells around it, 16 px). The "
             "classroom is \"Japanese "
             "Classroom\" by NovaZeeke (CC-BY 3.0).", "",
             *table(["scene", "scene.glb", "manifest ms", "glb parsed ms", "first lit frame ms",
                     "first locate answered ms", "first map decoded ms", "first GI frame ms"],
                    first_rows), "",
             "## A walk", "",
             f"From the first GI frame, the camera walks {WALK_S:.0f} s at {WALK_SPEED} m/s, "
             "level, to and fro from the scene camera through the centre of the tree's bounds "
             f"to its mirror image there, drawn at {WALK_SIZE[0]} x {WALK_SIZE[1]}, through the "
             "frame loop (the farm renders what the batches queue meanwhile): bytes of maps "
             "fetched a second, batches sent, resident nodes and their GPU memory (the texture "
             "array), and the nodes the walk asks for: the blended warp's batches (the cells around each position, with their root paths) "
             "against the camera's root path alone (the single-node design).", "",
             *table(["scene", "seconds", "maps fetched", "batches", "resident nodes",
                     "resident set (GPU)", "nodes asked for, blended", "nodes asked for, single node"],
                    [[name, f"{t['walk']['seconds']:.1f}", f"{t['walk']['bytesPerSecond'] / 1024:.0f} KiB/s",
                      t["walk"]["batches"], t["walk"]["resident"],
                      f"{t['walk']['residentBytes'] / 2 ** 20:.1f} MiB",
                      t["walk"]["nodes_blended"], t["walk"]["nodes_single"]]
                     for name, t in firsts.items()]), "",
             *walk_notes(firsts),
             "",
             "The viewer asks for the camera's node before its first frame and waits up to "
             "1.5 s for the maps, so the first lit frame has GI and its shaders are compiled "
             "once. Before that change the first frame had no GI and the frame that first bound "
             "the cube textures re-compiled the fragment shader on SwiftShader (the first GI "
             "frame came at 8.8 s on the demo and 11.3 s on the classroom)."]
    return lines


if __name__ == "__main__":
    main()


def _demo_blend() -> Path:
    blend = WORK / "demo.blend"
    if not blend.is_file():
        run_farm("scene", "demo", blend, check=True)
    return blend
