"""Viewer: frame time with GI warping against GI off (same browser run, ratio) at 1280 x 720,
and the time from a node-ready event to the first frame that uses the node.

Headless Chromium with WebGL2 on SwiftShader (CPU), so absolute frame times are far slower than
on a GPU; the ratio is the figure to read.
"""

from __future__ import annotations

import shutil
import statistics

from playwright.sync_api import sync_playwright

from common import WORK, table, write
from helpers import CHROMIUM, CHROMIUM_FLAGS, FarmServer, run_farm

ROUNDS, FRAMES = 4, 5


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
        times = {"warp": [], "off": []}
        for _ in range(ROUNDS):  # alternate, so drift in the machine's speed hits both alike
            for mode in ("warp", "off"):
                page.evaluate(f"window.__gimap.setMode('{mode}')")
                page.evaluate("window.__gimap.timeFrames(1)")
                times[mode].append(page.evaluate(f"window.__gimap.timeFrames({FRAMES})"))
        browser.close()
    warp, off = statistics.median(times["warp"]), statistics.median(times["off"])
    result = {"frame_ms": {"warp": warp, "off": off}, "ratio": warp / off,
              "rounds": times, "upgrades": upgrades}
    lines = ["# Viewer", "",
             "Headless Chromium, WebGL2 on SwiftShader (CPU rendering), 1280 x 720, the Cornell "
             f"box; median of {ROUNDS} alternating rounds of {FRAMES} frames.", "",
             *table(["measure", "value"], [
                 ["frame time, GI warp", f"{warp:.0f} ms"],
                 ["frame time, GI off", f"{off:.0f} ms"],
                 ["ratio warp / off", f"{warp / off:.2f}"],
                 ["node-ready event to upgraded frame",
                  ", ".join(f"node {u['key']}: {u['ms']:.0f} ms" for u in upgrades) or "none seen"],
             ])]
    write("viewer", result, lines)
    return result


if __name__ == "__main__":
    main()
