"""Skipping what a scene does not need: node renders, bake time and warping SSIM, full octree
against the adaptive tree, and re-renders after a light change.

Two scenes at depth 3: the demo apartment (closed rooms) and the courtyard (large empty air).
Full tree: every node of levels 0..3 (capture points moved off geometry, invalid ones skipped,
as in any bake). Adaptive: levels 0..1 always, deeper nodes only where the parent's warped cube
misses the node's probe by more than the split tolerance. Both trees are warped (3 references +
hole fill + parent fallback, the viewer's method) along the same walk and compared with Cycles
ground truth. Then the demo's living-room light moves by a metre and dims: every baked node of
the adaptive tree is checked with probes, and the re-renders are counted per room.
"""

from __future__ import annotations

import json
import math
import shutil
import time

import numpy as np

from addon.core import octree as oct, warp
from addon.core.octree import Octree
from addon.core.settings import BakeSettings
from addon.core.store import BAKED, Store
from addon.core.tolerances import LIGHT_CHANGE_TOLERANCE, SPLIT_TOLERANCE

from common import WORK, demo_store, plot, table, write

DEPTH = 3
BAKE = BakeSettings(resolution=32, samples=32, noise_threshold=0.05, max_bounces=4, denoise=True)
WALKS = {
    "demo": [(1.2, 3.2, 1.6), (3.5, 1.5, 1.6), (4.6, 1.25, 1.6), (6.2, 1.25, 1.6)],
    "courtyard": [(-4.0, -9.0, 1.7), (0.0, -3.0, 1.7), (1.0, 4.0, 1.7), (-6.0, -4.0, 1.7)],
}
FRAMES = 10


def walk_cameras(points):
    from bench_warp_quality import FOV, HEIGHT, WIDTH
    pts = np.asarray(points, np.float64)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.linspace(0, seg.sum(), FRAMES)
    cams = []
    for v in s:
        i = min(np.searchsorted(np.cumsum(seg), v), len(seg) - 1)
        u = (v - np.concatenate([[0], np.cumsum(seg)])[i]) / seg[i]
        fwd = pts[i + 1] - pts[i]
        cams.append(warp.Camera(pts[i] + u * fwd, warp.look_at_rotation(fwd), FOV, WIDTH, HEIGHT))
    return cams


def scene_blend(name):
    import os
    import subprocess
    import sys
    if name == "demo":
        return demo_store()[0]
    blend = WORK / f"{name}.blend"
    if not blend.is_file():
        root = WORK.parents[2]
        subprocess.run([sys.executable, "-m", "farm", "scene", name, str(blend)], check=True,
                       cwd=root, capture_output=True, env={**os.environ, "PYTHONPATH": str(root)})
    return blend


def open_scene(blend):
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    return bpy.context.scene


def bake_tree(blend, root, adaptive: bool):
    from addon.blender import bake
    from addon.core.planning import plan_prebake
    scene = open_scene(blend)
    lo, hi = bake.scene_bounds(scene)
    tree = Octree(lo, hi, DEPTH)
    shutil.rmtree(root, ignore_errors=True)
    with Store.create(root, blend.stem, tree, BAKE.resolution) as store:
        state = bake.dynamic_light_state(scene)
        light = store.put_light_state(state)
        store.set_meta("light_key", light)
        t0 = time.perf_counter()
        if adaptive:
            summary = bake.bake_adaptive(scene, store, BAKE, light, SPLIT_TOLERANCE,
                                         keep=plan_prebake(tree, 1))
        else:
            summary = bake.bake(scene, store, plan_prebake(tree, DEPTH), BAKE, light)
        seconds = time.perf_counter() - t0
    return tree, light, summary, seconds


def load_cubes(root, light):
    cubes = {}
    with Store(root) as store:
        for node in store.nodes():
            if store.status(node.key, light) == BAKED:
                m = store.read_map(node.key, light)
                cubes[node.key] = warp.RefCube(np.array(node.centre), m.gi.astype(np.float32),
                                               m.depth)
    return cubes


def warp_walk(tree, cubes, cams, frames):
    """Mean SSIM/PSNR of the viewer's method along the walk, with the leaf-ready tree."""
    from bench_warp_quality import scores, warp_order
    rows = []
    for i, (cam, frame) in enumerate(zip(cams, frames)):
        path = [k for k in tree.leaf_path(cam.position) if k in cubes]
        served = cubes[path[-1]]
        parent = cubes[path[-2]] if len(path) > 1 else None
        ahead_pos = cams[min(i + 1, len(cams) - 1)].position
        ahead = [k for k in tree.leaf_path(ahead_pos) if k in cubes]
        nxt = cubes[ahead[-1]] if ahead else None
        cands = [served] + ([nxt] if nxt is not None and nxt is not served else [])
        cands += [parent] if parent is not None else []
        order = warp_order(cam, cands, tree.node_diagonal(path[-1]))
        gi, _ = warp.warp(frame["positions"], [cands[j] for j in order], fill=True,
                          fallback=parent)
        rows.append(scores(np.asarray(gi, np.float64), frame))
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


def demo_room(tree, key):
    """Which demo room a node lies in (by its box), or 'several' when it spans walls."""
    lo, hi = tree.node_box(key)
    if hi[0] <= 5.0 + 1e-9:
        return "living room"
    if lo[0] >= 5.0 - 1e-9:
        if hi[1] <= 2.5 + 1e-9:
            return "bedroom"
        if lo[1] >= 2.5 - 1e-9:
            return "kitchen"
    return "several rooms"


def light_move(blend, root, light):
    """Move and dim the living-room light; probe every baked node; count re-renders per room."""
    from addon.blender import bake
    scene = open_scene(blend)
    with Store(root) as store:
        old_state = store.light_state(light)
        new_state = json.loads(json.dumps(old_state))
        new_state["room_light"]["location"][0] += 1.0
        new_state["room_light"]["energy"] *= 0.5
        bake.apply_light_state(scene, new_state)
        new = store.put_light_state(bake.dynamic_light_state(scene))
        keys = sorted((n.key for n in store.nodes() if store.is_baked(n.key, light)),
                      key=lambda k: (oct.key_level(k), k))
        skip = bake.Skipping(change_tolerance=LIGHT_CHANGE_TOLERANCE,
                             previous_light=(light, old_state))
        t0 = time.perf_counter()
        rerendered, carried = {}, {}
        tree = store.tree
        for k in keys:  # one at a time, to tell re-rendered from carried over per node
            s = bake.bake(scene, store, [k], BAKE, new, check_validity=False, skip=skip)
            room = demo_room(tree, k)
            target = carried if s.carried_over else rerendered
            target[room] = target.get(room, 0) + 1
        seconds = time.perf_counter() - t0
    return {"nodes": len(keys), "rerendered": rerendered, "carried_over": carried,
            "seconds": seconds}


def main() -> dict:
    from bench_warp_quality import render_ground_truth
    result = {"depth": DEPTH, "split_tolerance": SPLIT_TOLERANCE,
              "light_change_tolerance": LIGHT_CHANGE_TOLERANCE, "scenes": {}}
    for name, points in WALKS.items():
        blend = scene_blend(name)
        cams = walk_cameras(points)
        frames = render_ground_truth(open_scene(blend), cams)
        per = {}
        for mode in ("full", "adaptive"):
            root = WORK / f"skipping_{name}_{mode}"
            tree, light, summary, seconds = bake_tree(blend, root, mode == "adaptive")
            quality = warp_walk(tree, load_cubes(root, light), cams, frames)
            per[mode] = {"renders": summary.baked, "probes": summary.probes,
                         "probe_seconds": summary.probe_seconds, "seconds": seconds,
                         "skipped_invalid": summary.skipped_invalid,
                         "skipped_not_needed": summary.skipped_not_needed,
                         "moved": summary.moved, "background_faces": summary.background_faces,
                         "disk_bytes": sum(p.stat().st_size for p in root.glob("maps/**/*.exr")),
                         **quality}
            print(f"{name} {mode}: {summary.baked} renders, {seconds:.0f}s, "
                  f"SSIM {quality['ssim_gi']:.4f}", flush=True)
            if name == "demo" and mode == "adaptive":
                result["light_move"] = light_move(blend, root, light)
        result["scenes"][name] = per
    return report(result)


def report(result) -> dict:
    lines = ["# Skipping what a scene does not need", "",
             f"Depth {result['depth']}, faces {BAKE.resolution} px, {BAKE.samples} samples, "
             f"denoised. Full: every node of levels 0..{result['depth']}. Adaptive: levels 0..1, "
             f"then a node only where its ancestor's warped cube misses its probe (16 px, 16 "
             f"samples) by more than {result['split_tolerance']:.0%}. SSIM/PSNR of the GI term "
             "(composite in brackets) along a walk, 3 references + hole fill, against Cycles.", ""]
    header = ["scene", "tree", "node renders", "probes", "bake s", "not needed", "invalid",
              "moved", "sky faces", "disk MB", "SSIM GI (composite)", "PSNR GI"]
    rows = []
    for name, per in result["scenes"].items():
        for mode, r in per.items():
            rows.append([name, mode, r["renders"], r["probes"], f"{r['seconds']:.0f}",
                         r["skipped_not_needed"], r["skipped_invalid"], r["moved"],
                         r["background_faces"], f"{r['disk_bytes'] / 1e6:.1f}",
                         f"{r['ssim_gi']:.4f} ({r['ssim_composite']:.4f})", f"{r['psnr_gi']:.1f}"])
        f, a = per["full"], per["adaptive"]
        rows.append([name, "adaptive / full", f"{a['renders'] / f['renders']:.2f}", "",
                     f"{a['seconds'] / f['seconds']:.2f}", "", "", "", "",
                     f"{a['disk_bytes'] / f['disk_bytes']:.2f}",
                     f"{a['ssim_gi'] - f['ssim_gi']:+.4f} ({a['ssim_composite'] - f['ssim_composite']:+.4f})",
                     f"{a['psnr_gi'] - f['psnr_gi']:+.1f}"])
    lines += table(header, rows) + [""]
    lm = result.get("light_move")
    if lm:
        rooms = sorted(set(lm["rerendered"]) | set(lm["carried_over"]))
        lines += ["## After moving the living-room light (1 m east, half the power)", "",
                  f"Every baked node of the adaptive demo tree ({lm['nodes']}) checked with two "
                  f"probes (old and new light state); re-rendered when they differ by more than "
                  f"{result['light_change_tolerance']:.0%}, else its maps carried over "
                  f"({lm['seconds']:.0f} s in all).", "",
                  *table(["room", "re-rendered", "carried over"],
                         [[r, lm["rerendered"].get(r, 0), lm["carried_over"].get(r, 0)]
                          for r in rooms]), ""]

    def draw(ax):
        names = list(result["scenes"])
        x = np.arange(len(names))
        for i, mode in enumerate(("full", "adaptive")):
            ax.bar(x + 0.35 * i, [result["scenes"][n][mode]["renders"] for n in names], 0.35,
                   label=mode)
        ax.set_xticks(x + 0.175, names)
        ax.set_ylabel("node renders")
        ax.set_title(f"Node renders at depth {result['depth']}")
        ax.legend()

    png = plot("skipping", draw)
    lines += [f"![node renders]({png})"]
    write("skipping", result, lines)
    return result


if __name__ == "__main__":
    main()
