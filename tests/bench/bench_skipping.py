"""Skipping what a scene does not need: node renders, bake time and warping SSIM, full octree
against the adaptive tree, and re-renders after a light change.

Three scenes at depth 3: the demo apartment (closed rooms), the courtyard (large empty air) and
the Japanese Classroom (sun and sky through windows), on bench_warp_quality's walks.
Full tree: every node of levels 0..3 (capture points moved off geometry, invalid ones skipped,
as in any bake). Adaptive: levels 0..1 always, deeper nodes only where the parent's warped cube
misses the node's probe by more than the split tolerance. Both trees are warped with the
viewer's method, the blended warp (a skipped node's cells served by its nearest baked ancestor,
the paper's references as its fallback), along the same walk and compared with Cycles ground
truth. Then the demo's bedside lamp moves by half a metre and dims: every baked node of
the adaptive tree is checked with probes, and the re-renders are counted per room.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np

from addon.core import octree as oct, warp
from addon.core.octree import Octree
from addon.core.settings import BakeSettings
from addon.core.store import BAKED, Store
from addon.core.tolerances import LIGHT_CHANGE_TOLERANCE, SCENE_LEVEL_FLOOR, SPLIT_TOLERANCE

from common import WORK, demo_store, in_order, plot, scene_blend, table, write

DEPTH = 3
#: The GI term is what this measures: no glossy pass (the bake's default stores one too).
BAKE = BakeSettings(resolution=32, samples=32, noise_threshold=0.05, max_bounces=4, denoise=True,
                    glossy=False)
#: The scenes (bench_warp_quality's, with its walks and cached ground truth).
SCENES = ("demo", "courtyard", "classroom")
#: Split tolerances of the sweep (derived from the full tree and a probe of every node).
SWEEP = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4)


def open_scene(blend):
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    return bpy.context.scene


def bake_tree(blend, root, adaptive: bool, bounds: str | None = None):
    from addon.blender import lights, runner, scene_query
    from addon.core.planning import plan_prebake
    scene = open_scene(blend)
    lo, hi = scene_query.scene_bounds(scene, bounds)
    tree = Octree(lo, hi, DEPTH)
    shutil.rmtree(root, ignore_errors=True)
    with Store.create(root, blend.stem, tree, BAKE.resolution) as store:
        store.set_meta("excluded_objects", [bounds] if bounds else [])
        state = lights.dynamic_light_state(scene)
        light = store.put_light_state(state)
        store.set_meta("light_key", light)
        t0 = time.perf_counter()
        if adaptive:
            summary = runner.bake_adaptive(scene, store, BAKE, light, SPLIT_TOLERANCE,
                                         always_bake=plan_prebake(tree, 1))
        else:
            summary = runner.bake(scene, store, plan_prebake(tree, DEPTH), BAKE, light)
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
    """Mean SSIM/PSNR of the viewer's method along the walk, with the leaf-ready tree: the
    blended warp (addon/core/blend.py) at the level serving the camera, every baked node
    available (a skipped node's ancestor serves its cells), the paper's references as its
    fallback."""
    from addon.core import blend
    from bench_warp_quality import scores, viewer_references
    rows = []
    for i, (cam, frame) in enumerate(zip(cams, frames)):
        ahead = cams[min(i + 1, len(cams) - 1)].position
        _, ranked, parent = viewer_references(tree, cubes, cam, cam.position, ahead)
        gi, _ = blend.blended_warp(frame["positions"], frame.get("normals"), cubes,
                                   refs=ranked, fallback=parent)
        rows.append(scores(np.asarray(gi, np.float64), frame))
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


def probe_every_node(blend, root, light, seed: int = 0):
    """A probe cube at every baked node's capture point: {key: CubeMaps}, seconds per probe
    (``seed`` offsets Cycles' seed, as the bake's second probe does)."""
    from addon.blender import render
    from addon.core.settings import probe_settings
    scene = open_scene(blend)
    probes = {}
    with Store(root) as store:
        keys = [n.key for n in store.nodes() if store.is_baked(n.key, light)]
        with render.render_setup(scene, BAKE) as face_camera:
            scene.cycles.seed += seed
            t0 = time.perf_counter()
            for k in keys:
                probes[k] = render.render_node(scene, *face_camera, store.node_centre(k),
                                             probe_settings(BAKE))
            seconds = (time.perf_counter() - t0) / max(len(keys), 1)
        invalid = {n.key for n in store.nodes() if n.skip == "invalid"}
    return probes, invalid, seconds


def simulate_adaptive(tree, cubes, probes, invalid, tolerance, keep_level=1, again=None):
    """The nodes bake_adaptive keeps at ``tolerance``, replayed on the full tree's maps (the
    bake is deterministic, so an adaptive bake's maps are the full tree's): top-down, a node
    whose parent was kept (or is invalid) is kept when its nearest kept ancestor's cube misses
    its probe, or one of its children's, by more than the tolerance; with ``again`` (the probes
    with another seed) a miss is judged again through the probes' own noise, as the bake does.
    Returns (kept keys, second probes used)."""
    from addon.core import skipping
    used = 0

    def error(ref, g):
        nonlocal used
        e = skipping.split_error(cubes[ref], cubes[g].centre, probes[g].gi, probes[g].depth,
                                 scene_level)
        if e > tolerance and again is not None:
            used += 1
            e = skipping.split_error(cubes[ref], cubes[g].centre, probes[g].gi, probes[g].depth,
                                     scene_level, again[g].gi)
        return e

    kept = {k for k in cubes if oct.key_level(k) <= keep_level}
    scene_level = float(np.mean(np.abs(cubes[1].gi)))  # the root's mean GI, as bake uses
    for level in range(keep_level + 1, tree.depth + 1):
        for k in sorted(k for k in cubes if oct.key_level(k) == level):
            parent = oct.parent_key(k)
            if parent not in kept and parent not in invalid:
                continue
            ref = next((a for a in reversed(oct.path_keys(k)[:-1]) if a in kept), None)
            if ref is None:
                continue
            group = [k] + ([c for c in oct.children_keys(k) if c in probes]
                           if level < tree.depth else [])
            if any(error(ref, g) > tolerance for g in group):
                kept.add(k)
    return kept, used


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
    """Move and dim the bedroom's lamp; probe every baked node; count re-renders per room."""
    from addon.blender import lights
    from support.light_change import rebake_for_light
    scene = open_scene(blend)
    with Store(root) as store:
        old_state = store.light_state(light)
        new_state = json.loads(json.dumps(old_state))
        new_state["bedside_lamp"]["location"][1] += 0.5
        new_state["bedside_lamp"]["energy"] *= 0.5
        lights.apply_light_state(scene, new_state)
        new = store.put_light_state(lights.dynamic_light_state(scene))
        keys = sorted((n.key for n in store.nodes() if store.is_baked(n.key, light)),
                      key=lambda k: (oct.key_level(k), k))
        t0 = time.perf_counter()
        rerendered, carried = {}, {}
        tree = store.tree
        for k in keys:  # one at a time, to tell re-rendered from carried over per node
            s = rebake_for_light(scene, store, [k], BAKE, new, light, LIGHT_CHANGE_TOLERANCE,
                                 check_validity=False)
            room = demo_room(tree, k)
            target = carried if s.carried_over else rerendered
            target[room] = target.get(room, 0) + 1
        seconds = time.perf_counter() - t0
    return {"nodes": len(keys), "rerendered": rerendered, "carried_over": carried,
            "seconds": seconds}


def main(argv=None) -> dict:
    """Every scene at DEPTH (no arguments), or `--scene NAME --depth D --out DIR` (a quick run)."""
    import argparse
    import walks
    from addon.blender import scene_query
    from bench_warp_quality import FRAMES, cached_ground_truth, scene_setup, walk_cameras
    from common import RESULTS
    global DEPTH
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scene", action="append", help=f"of {', '.join(SCENES)} (default all)")
    p.add_argument("--depth", type=int, default=DEPTH)
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--keep", action="store_true",
                   help="keep the other scenes of the report already in --out (rerun some only)")
    args = p.parse_args([] if argv is None else argv)
    DEPTH = args.depth
    result = {"depth": DEPTH, "split_tolerance": SPLIT_TOLERANCE,
              "light_change_tolerance": LIGHT_CHANGE_TOLERANCE, "scenes": {}}
    old = args.out / "skipping.json"
    if args.keep and old.is_file():
        kept = json.loads(old.read_text())
        result["light_move"] = kept.get("light_move")
        result["scenes"] = {k: {"depth": kept["depth"], **v} for k, v in kept["scenes"].items()
                            if k not in (args.scene or SCENES)}
    for name in args.scene or SCENES:
        blend, bounds, waypoints, _, _ = scene_setup(name, None)
        scene = open_scene(blend)
        walk = walks.scene_walk(scene, scene_query.scene_bounds(scene, bounds), waypoints)
        _, cams = walk_cameras(walk, FRAMES)
        frames, _ = cached_ground_truth(name, blend, scene, cams, seed=0)
        per = {"depth": DEPTH}
        sweep = []
        for mode in ("full", "adaptive"):
            root = WORK / f"skipping_{name}_{mode}"
            tree, light, summary, seconds = bake_tree(blend, root, mode == "adaptive", bounds)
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
            if mode == "full":
                cubes = load_cubes(root, light)
                probes, invalid, probe_seconds = probe_every_node(blend, root, light)
                again, _, _ = probe_every_node(blend, root, light, seed=1)
                per_node = float(np.mean(summary.node_seconds)) if summary.node_seconds else 0.0
                for tol in SWEEP:
                    row = {"tolerance": tol}
                    for test, second in (("one probe", None), ("noise-aware", again)):
                        kept, used = simulate_adaptive(tree, cubes, probes, invalid, tol,
                                                       again=second)
                        q = warp_walk(tree, {k: cubes[k] for k in kept}, cams, frames)
                        row[test] = {"renders": len(kept), "share": len(kept) / len(cubes),
                                     "second_probes": used, "ssim_gi": q["ssim_gi"],
                                     "ssim_composite": q["ssim_composite"],
                                     "ssim_gi_change": q["ssim_gi"] - quality["ssim_gi"]}
                    sweep.append(row)
                per["probe_seconds_each"] = probe_seconds
                per["node_seconds_each"] = per_node
            if name == "demo" and mode == "adaptive":
                result["light_move"] = light_move(blend, root, light)
        per["sweep"] = sweep
        result["scenes"][name] = per
        report(result, args.out)  # after each scene: a long run keeps what it has done
    return report(result, args.out)


def report(result, out) -> dict:
    depths = " / ".join(str(per.get("depth", result["depth"]))
                        for per in result["scenes"].values())
    lines = ["# Skipping what a scene does not need", "",
             f"Depth {depths} (per scene below), faces {BAKE.resolution} px, {BAKE.samples} "
             f"samples, denoised. Full: every node of levels 0..depth. Adaptive: levels 0..1, "
             f"then a node only where its ancestor's warped cube misses its probe (16 px, 16 "
             f"samples), or one of its children's, on some face by more than "
             f"{result['split_tolerance']:.0%} (relative RMS of 4 x 4 texel block means; the "
             f"floor is {SCENE_LEVEL_FLOOR:.0%} of the root cube's mean GI). SSIM/PSNR of the GI term "
             "(composite in brackets) along a walk, the blended warp (the viewer's: a skipped "
             "node's cells are served by its nearest baked ancestor), against Cycles.", ""]
    header = ["scene (depth)", "tree", "node renders", "probes", "bake s", "not needed", "invalid",
              "moved", "sky faces", "disk MB", "SSIM GI (composite)", "PSNR GI"]
    rows = []
    names = in_order(result["scenes"], SCENES)
    for name in names:
        per = result["scenes"][name]
        for mode in ("full", "adaptive"):
            r = per[mode]
            label = f"{name} ({per.get('depth', result['depth'])})"
            rows.append([label, mode, r["renders"], r["probes"], f"{r['seconds']:.0f}",
                         r["skipped_not_needed"], r["skipped_invalid"], r["moved"],
                         r["background_faces"], f"{r['disk_bytes'] / 1e6:.1f}",
                         f"{r['ssim_gi']:.4f} ({r['ssim_composite']:.4f})", f"{r['psnr_gi']:.1f}"])
        f, a = per["full"], per["adaptive"]
        rows.append([label, "adaptive / full", f"{a['renders'] / f['renders']:.2f}", "",
                     f"{a['seconds'] / f['seconds']:.2f}", "", "", "", "",
                     f"{a['disk_bytes'] / f['disk_bytes']:.2f}",
                     f"{a['ssim_gi'] - f['ssim_gi']:+.4f} ({a['ssim_composite'] - f['ssim_composite']:+.4f})",
                     f"{a['psnr_gi'] - f['psnr_gi']:+.1f}"])
    lines += table(header, rows) + [""]
    lines += ["## Split tolerance sweep", "",
              "Replayed on the full tree's maps with a probe at every node, and a second probe "
              "with another seed (an adaptive bake is deterministic: its maps are the full "
              "tree's). One probe: split where the probe misses by more than the tolerance. "
              "Noise-aware (what the bake does): a point that misses is probed again with "
              "another seed and judged on the two probes' mean, less their own spread "
              "(skipping.noise_corrected_difference). Node renders as a share of the full tree, "
              "second probes taken, and the walk's GI SSIM change against the full tree's.", ""]
    header = ["tolerance"] + [f"{n} {t}" for n in names for t in ("one probe", "noise-aware")]
    sweep_rows = []
    for i, tol in enumerate(SWEEP):
        row = [f"{tol:.2f}"]
        for name in names:
            sw = result["scenes"][name]["sweep"][i]
            for test in ("one probe", "noise-aware"):
                x = sw[test]
                extra = f", {x['second_probes']} 2nd" if test == "noise-aware" else ""
                row.append(f"{x['renders']} ({x['share']:.0%}{extra}) {x['ssim_gi_change']:+.4f}")
        sweep_rows.append(row)
    lines += table(header, sweep_rows) + [""]
    # Issue 15's skipping target: at most half the full tree's renders, GI SSIM within 0.005.
    lines += ["Target: at most half the full tree's renders with the walk's GI SSIM within "
              "0.005 of the full tree's. Largest saving that holds it, per scene:", ""]
    target_rows = []
    for name in names:
        for test in ("one probe", "noise-aware"):
            ok = [(sw[test]["share"], sw["tolerance"]) for sw in result["scenes"][name]["sweep"]
                  if sw[test]["ssim_gi_change"] >= -0.005]
            share, tol = min(ok) if ok else (None, None)
            target_rows.append([name, test, "-" if tol is None else f"{tol:.2f}",
                                "-" if share is None else f"{share:.0%}",
                                "met" if share is not None and share <= 0.5 else "missed"])
    lines += table(["scene", "split test", "tolerance", "renders", "target"], target_rows) + [""]
    for name in names:  # where missed: how the loss depends on the tolerance (what it is not)
        sweep = [x for x in result["scenes"][name]["sweep"] if x["noise-aware"]["share"] <= 0.5]
        if not sweep or max(x["noise-aware"]["ssim_gi_change"] for x in sweep) >= -0.005:
            continue
        changes = [x["noise-aware"]["ssim_gi_change"] for x in sweep]
        lines += [f"Where {name} misses: every tolerance that halves the renders "
                  f"({sweep[0]['tolerance']:.2f} to {sweep[-1]['tolerance']:.2f}) loses "
                  f"{-max(changes):.4f} to {-min(changes):.4f} of the walk's GI SSIM. Nodes "
                  f"whose probes their ancestor predicts to within {sweep[0]['tolerance']:.0%} "
                  "still carry that much of the walk: the blended warp takes each surface's GI "
                  "from the nodes around it, so a skipped node's own detail is missed wherever "
                  "it would have served.", ""]
    for name in names:
        per = result["scenes"][name]
        lines.append(f"- {name}: a probe costs {per['probe_seconds_each']:.3f} s, a node "
                     f"{per['node_seconds_each']:.3f} s "
                     f"({per['probe_seconds_each'] / max(per['node_seconds_each'], 1e-9):.2f} of it).")
    lines.append("")
    lm = result.get("light_move")
    if lm:
        rooms = sorted(set(lm["rerendered"]) | set(lm["carried_over"]))
        lines += ["## After moving the bedroom's lamp (0.5 m north, half the power)", "",
                  f"Every baked node of the adaptive demo tree ({lm['nodes']}) checked with two "
                  f"probes (old and new light state); re-rendered when they differ by more than "
                  f"{result['light_change_tolerance']:.0%}, else its maps carried over "
                  f"({lm['seconds']:.0f} s in all).", "",
                  *table(["room", "re-rendered", "carried over"],
                         [[r, lm["rerendered"].get(r, 0), lm["carried_over"].get(r, 0)]
                          for r in rooms]), ""]

    def draw(ax):
        for name in names:
            for test, style in (("one probe", ":"), ("noise-aware", "-")):
                sw = [x[test] for x in result["scenes"][name]["sweep"]]
                line, = ax.plot([x["share"] for x in sw], [x["ssim_gi_change"] for x in sw],
                                marker="o", ls=style, label=f"{name}, {test}")
        ax.axhline(-0.005, color="grey", lw=0.8, ls="--")
        ax.axvline(0.5, color="grey", lw=0.8, ls=":")
        ax.set_xlabel("node renders, share of the full tree")
        ax.set_ylabel("SSIM change of the GI term")
        ax.set_title(f"Split tolerance sweep, depth {depths}")
        ax.legend(fontsize=7)

    png = plot("skipping", draw, out)
    lines += [f"![node renders]({png})"]
    write("skipping", result, lines, out)
    return result


if __name__ == "__main__":
    main()
