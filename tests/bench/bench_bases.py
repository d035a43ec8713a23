"""GI bases (issue 29): GI composed from the bases against GI rendered for the state directly,
what a bake with bases costs, and what a light change renders.

Each scene is baked twice with the same settings and nodes, in one run: with bases (the rest and
one basis per dynamic light, `--bases`) and without (today's one map per light state). Then, for
three intensity settings (dimmed, coloured, one light off), the tree is baked again directly for
that setting, and its per-node GI compared with the GI composed from the bases (PSNR over each
node's six faces, peak = the direct node's brightest texel). Noise floor: the baked setting
rendered twice with two Cycles seeds, compared alike. On the demo the walk's GI term is also
warped (the blended warp, bench_skipping.warp_walk) from the composed and from the direct tree
and scored against Cycles' ground truth of that setting (bench_warp_quality's walk, cameras and
ground truth, rendered for each setting).

Scenes: the demo apartment (two dynamic lamps: the living-room area light and the bedside lamp;
the sun through its window is static), and a copy of the Japanese Classroom (CC-BY, its sun made
dynamic as the file marks it, plus a point lamp added under the ceiling, marked dynamic: the
issue's "a lamp you mark dynamic in a copy"). Renders per light change: a real farm (one worker)
over the demo's trees, an intensity change and a move of the bedside lamp, counted from its
metrics, with bases against without.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path

import numpy as np

from addon.core import bases, warp
from addon.core.octree import Octree
from addon.core.planning import plan_prebake
from addon.core.settings import BakeSettings
from addon.core.store import BAKED, PLACEMENT_KEYS, STATE_KEYS, Store

from bench_skipping import open_scene
from common import RESULTS, WORK, demo_blend, table, write

SETTINGS = BakeSettings(resolution=32, samples=32, noise_threshold=0.05, max_bounces=4,
                        denoise=True)
#: Per scene: tree depth, prebaked levels (every node of levels 0..K), Cycles samples.
SCENES = {"demo": (2, 2, 32), "classroom": (2, 1, 64)}
CLASSROOM_LAMP = "ceiling_lamp"
#: The exactness run (demo): levels 0..1 at enough samples (no adaptive stopping) that two
#: seeds of one render agree past the issue's 40 dB: where the composition's own error shows.
EXACT = (1, 1, 512)


def classroom_copy() -> Path:
    """The classroom with its bounds box (bench_classroom) and a dynamic point lamp added."""
    import bpy
    from addon.blender.lights import DYNAMIC_PROP
    from bench_classroom import with_bounds_box
    path = WORK / "bases_classroom.blend"
    if path.is_file():
        return path
    with_bounds_box(path)
    bpy.ops.wm.open_mainfile(filepath=str(path), use_scripts=False)
    from bench_classroom import ROOM
    lo, hi = np.array(ROOM[0]), np.array(ROOM[1])
    lamp = bpy.data.objects.new(CLASSROOM_LAMP, bpy.data.lights.new(CLASSROOM_LAMP, "POINT"))
    lamp.data.energy, lamp.data.shadow_soft_size = 300.0, 0.1
    lamp.location = tuple((lo + hi) / 2 + np.array([0.0, 0.0, 0.4 * (hi[2] - lo[2])]))
    lamp[DYNAMIC_PROP] = True
    bpy.context.scene.collection.objects.link(lamp)
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def settings_for(name: str) -> list[tuple[str, dict]]:
    """The three intensity settings of a scene's dynamic lights (name -> parameter changes)."""
    if name == "demo":
        return [("dimmed", {"room_light": {"energy": 45.0}, "bedside_lamp": {"energy": 12.0}}),
                ("coloured", {"room_light": {"color": [0.35, 0.55, 1.0]},
                              "bedside_lamp": {"color": [1.0, 0.25, 0.2]}}),
                ("one off", {"room_light": {"on": False}})]
    return [("dimmed", {"Sun": {"energy": 3.0}, CLASSROOM_LAMP: {"energy": 100.0}}),
            ("coloured", {"Sun": {"color": [1.0, 0.55, 0.3]},
                          CLASSROOM_LAMP: {"color": [0.4, 0.6, 1.0]}}),
            ("one off", {"Sun": {"on": False}})]


def bake(blend, root, depth, levels, settings, bounds=None, changes=None, seed=None):
    """Bake every node of levels 0..``levels`` into a fresh store at ``root``; the dynamic
    lights changed by ``changes`` first, Cycles' seed set to ``seed``. (light key, state,
    seconds, summary)."""
    from addon.blender import export, lights, runner, scene_query
    scene = open_scene(blend)
    if changes:
        lights.apply_light_state(scene, changes)
    if seed is not None:
        scene.cycles.seed = seed
    lo, hi = scene_query.scene_bounds(scene, bounds)
    tree = Octree(lo, hi, depth)
    shutil.rmtree(root, ignore_errors=True)
    keys = PLACEMENT_KEYS if settings.bases else STATE_KEYS
    with Store.create(root, Path(blend).stem, tree, settings.resolution, keys) as store:
        store.set_meta("excluded_objects", [bounds] if bounds else [])
        state = lights.dynamic_light_state(scene)
        light = store.put_light_state(state)
        store.set_meta("light_key", light)
        store.set_meta("dynamic_lights", sorted(state))
        store.set_meta("bake_settings", json.loads(settings.to_json()))
        store.set_meta("blend_path", str(Path(blend).resolve()))  # what a farm renders from
        t0 = time.perf_counter()
        summary = runner.bake(scene, store, plan_prebake(tree, levels), settings, light)
        seconds = time.perf_counter() - t0
    export.export_gltf(root, scene, exclude=[bounds] if bounds else [])
    return light, state, seconds, summary


def node_maps(root, light) -> dict:
    with Store(root) as store:
        return {n.key: (np.array(n.centre), store.read_map(n.key, light))
                for n in store.nodes() if store.status(n.key, light) == BAKED}


def psnr(reference: np.ndarray, test: np.ndarray) -> float:
    """PSNR with the reference's brightest texel as the peak (100 for equal images)."""
    from skimage.metrics import peak_signal_noise_ratio
    ref, got = reference.astype(np.float64), test.astype(np.float64)
    peak = float(ref.max())
    if peak == 0 or np.array_equal(ref, got):
        return 100.0
    return float(peak_signal_noise_ratio(ref, got, data_range=peak))


def per_node(direct: dict, composed: dict) -> dict:
    """PSNR per node present in both, summarised."""
    values = [psnr(direct[k], composed[k]) for k in sorted(set(direct) & set(composed))]
    return {"nodes": len(values), "median_db": float(np.median(values)),
            "min_db": float(np.min(values)), "p10_db": float(np.percentile(values, 10))}


def transport_bytes(maps: dict) -> int:
    from addon.core.publish import encode_maps
    return sum(len(encode_maps(m)) for _, m in maps.values())


def walk_scores(blend, tree, cubes_by_tree: dict, state_label: str, changes) -> dict:
    """The walk's GI term SSIM against Cycles' ground truth for the setting, per tree."""
    import walks
    from addon.blender import lights, scene_query
    from bench_skipping import warp_walk
    from bench_warp_quality import FRAMES, WAYPOINTS, cached_ground_truth, walk_cameras
    scene = open_scene(blend)
    if changes:
        lights.apply_light_state(scene, changes)
    walk = walks.scene_walk(scene, scene_query.scene_bounds(scene, None), WAYPOINTS)
    _, cams = walk_cameras(walk, FRAMES)
    frames, _ = cached_ground_truth(f"bases_demo_{state_label}", blend, scene, cams, seed=0)
    return {name: warp_walk(tree, cubes, cams, frames) for name, cubes in cubes_by_tree.items()}


def ref_cubes(maps: dict, gi_of) -> dict:
    return {k: warp.RefCube(c, gi_of(m).astype(np.float32), m.depth) for k, (c, m) in maps.items()}


def scene_run(name: str, exact: bool = False) -> dict:
    """One scene's figures; ``exact``: the EXACT nodes and samples (per node only)."""
    depth, levels, samples = EXACT if exact else SCENES[name]
    plain = dataclasses.replace(SETTINGS, samples=samples,
                                noise_threshold=0.0 if exact else SETTINGS.noise_threshold)
    with_bases = dataclasses.replace(plain, bases=True)
    name_in_work = f"{name}_exact" if exact else name
    if name == "demo":
        blend, bounds = demo_blend(), None
    else:
        blend, bounds = classroom_copy(), "RoomBounds"
    work = lambda label: WORK / f"bases_{name_in_work}_{label}"
    run = lambda label, s, **kw: bake(blend, work(label), depth, levels, s, bounds, **kw)
    out = {"depth": depth, "levels": levels, "samples": samples}
    light_b, state, sec_b, sum_b = run("with", with_bases)
    light_p, _, sec_p, sum_p = run("without", plain)
    maps_b = node_maps(work("with"), light_b)
    maps_p = node_maps(work("without"), light_p)
    exr = lambda label: sum(p.stat().st_size for p in work(label).glob("maps/**/*.exr"))
    out["bake"] = {"lights": sorted(state), "nodes": sum_b.baked,
                   "seconds_with": sec_b, "seconds_without": sec_p,
                   "time_ratio": sec_b / sec_p,
                   "exr_bytes_per_node_with": exr("with") / max(1, sum_b.baked),
                   "exr_bytes_per_node_without": exr("without") / max(1, sum_p.baked),
                   "published_bytes_per_node_with": transport_bytes(maps_b) / max(1, len(maps_b)),
                   "published_bytes_per_node_without":
                       transport_bytes(maps_p) / max(1, len(maps_p))}
    print(f"{name}: bake with bases {sec_b:.0f}s, without {sec_p:.0f}s", flush=True)
    # The baked setting, composed, against the tree baked without bases (two renders' noise),
    # and that tree against itself with another seed (the floor).
    _, _, _, _ = run("seed", plain, seed=7)
    maps_s = node_maps(work("seed"), light_p)
    gi = lambda maps: {k: m.gi for k, (_, m) in maps.items()}
    composed_now = {k: bases.compose(m.bases, state) for k, (_, m) in maps_b.items()}
    out["baked"] = {"composed": per_node(gi(maps_p), composed_now),
                    "another_seed": per_node(gi(maps_p), gi(maps_s))}
    out["settings"] = {}
    tree = None
    for label, changes in settings_for(name):
        new_state = {n: {**p, **changes.get(n, {})} for n, p in state.items()}
        light_d, _, sec_d, _ = run(label.replace(" ", "_"), plain, changes=changes)
        maps_d = node_maps(work(label.replace(" ", "_")), light_d)
        composed = {k: bases.compose(m.bases, new_state) for k, (_, m) in maps_b.items()}
        row = {"changes": changes, "per_node": per_node(gi(maps_d), composed),
               "direct_bake_seconds": sec_d}
        if name == "demo" and not exact:
            with Store(work("with")) as store:
                tree = store.tree
            walk = walk_scores(blend, tree, {
                "direct": ref_cubes(maps_d, lambda m: m.gi),
                "composed": ref_cubes(maps_b, lambda m: bases.compose(m.bases, new_state))},
                label.replace(" ", "_"), changes)
            row["walk"] = walk
            row["walk_ssim_change"] = walk["composed"]["ssim_gi"] - walk["direct"]["ssim_gi"]
        out["settings"][label] = row
        print(f"{name} {label}: median PSNR {row['per_node']['median_db']:.1f} dB"
              + (f", walk SSIM change {row['walk_ssim_change']:+.4f}" if "walk" in row else ""),
              flush=True)
    return out


#: The setting whose frame the viewer shows against Cycles (the issue: "after a colour change").
FRAME_SETTING = "coloured"


def colour_change_frames() -> dict:
    """The viewer's frame after a colour change against Cycles' render of that state, with the
    classroom bench's method (bench_classroom: its camera, size, reference samples, view table and
    screenshot at rest): the tree baked with bases, its lights changed through the farm (the
    shader composes the bases), beside the tree baked directly for the state. Copies of the
    classroom's stores from scene_run, given the view table and the world cube the viewer
    shows the frame with."""
    import cv2
    from addon.blender import export, lights
    from bench_classroom import CREDIT, REFERENCE_SAMPLES, cycles_reference, viewer_frame
    from skimage.metrics import structural_similarity
    blend = classroom_copy()
    changes = dict(settings_for("classroom"))[FRAME_SETTING]
    ref_path = WORK / f"bases_classroom_cycles_{FRAME_SETTING}.png"
    timing = ref_path.with_suffix(".json")
    if not (ref_path.is_file() and timing.is_file()):
        timing.write_text(json.dumps({"seconds": cycles_reference(blend, ref_path,
                                                                  changes=changes)}))
    grey = lambda path: cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2GRAY) / 255.0  # noqa: E731
    truth = grey(ref_path)
    out = {"setting": FRAME_SETTING, "changes": changes, "reference_samples": REFERENCE_SAMPLES,
           "reference_seconds": json.loads(timing.read_text())["seconds"]}
    shots, gi_terms = [cv2.imread(str(ref_path))], {}
    for label, source, put in (("composed", "with", changes),
                               ("direct", FRAME_SETTING.replace(" ", "_"), None)):
        store = WORK / f"bases_classroom_frames_{label}"
        shutil.rmtree(store, ignore_errors=True)
        shutil.copytree(WORK / f"bases_classroom_{source}", store)
        scene = open_scene(blend)
        if put is None:
            lights.apply_light_state(scene, changes)  # the state this tree was baked in
        export.export_view(store, scene)
        export.export_world(store, scene)
        shot = WORK / f"bases_classroom_viewer_{label}.png"
        linear = viewer_frame(store, shot, lights=put)
        gi_terms[label] = linear["gi"]
        frame = grey(shot)
        out[label] = {"ssim": float(structural_similarity(truth, frame, data_range=1.0)),
                      "luminance_ratio": float(frame.mean() / truth.mean())}
        shots.append(cv2.imread(str(shot)))
        print(f"classroom frame, {label}: {out[label]}", flush=True)
    out["ssim_change"] = out["composed"]["ssim"] - out["direct"]["ssim"]
    # The two GI terms against each other (linear, grey, scaled by the direct one's peak).
    a, b = (cv2.cvtColor(gi_terms[k].astype(np.float32), cv2.COLOR_RGB2GRAY).astype(np.float64)
            for k in ("composed", "direct"))
    peak = float(np.percentile(b, 99.5)) or 1.0
    out["gi_term_ssim"] = float(structural_similarity(np.clip(a / peak, 0, 1),
                                                      np.clip(b / peak, 0, 1), data_range=1.0))
    picture = np.concatenate(shots, axis=1)
    picture = cv2.copyMakeBorder(picture, 0, 22, 0, 0, cv2.BORDER_CONSTANT, value=(255,) * 3)
    cv2.putText(picture, f"Cycles {REFERENCE_SAMPLES} spp, {FRAME_SETTING} | viewer, bases "
                         f"composed | viewer, baked for it | {CREDIT}",
                (6, picture.shape[0] - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                cv2.LINE_AA)
    RESULTS.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(RESULTS / "bases_classroom.png"), picture)
    return out


def light_change_renders() -> dict:
    """Renders a real farm (one worker) makes for an intensity change and for a move of the
    bedside lamp, over the demo trees baked with and without bases (copies)."""
    import httpx
    from helpers import FarmServer, farm_idle

    def settle(server, timeout=1800):
        """Until the queue has been empty and the worker idle for 5 s running."""
        deadline, idle = time.monotonic() + timeout, 0
        while time.monotonic() < deadline and idle < 5:
            time.sleep(1.0)
            idle = idle + 1 if farm_idle(server) else 0

    out = {}
    for label in ("with", "without"):
        store = WORK / f"bases_demo_farm_{label}"
        shutil.rmtree(store, ignore_errors=True)
        shutil.copytree(WORK / f"bases_demo_{label}", store)
        counts = {}
        with FarmServer(store, "--write-rate", "0", "--no-progressive", workers=1,
                        timeout=300) as server:
            if label == "with":
                out["slider"] = slider_to_screen(server)
                print(f"slider to screen: {out['slider']}", flush=True)
            put = lambda change: httpx.put(f"{server.base}/api/v1/lights/bedside_lamp",
                                           json=change, timeout=60).raise_for_status()
            for step, change in (("intensity", {"energy": 15.0, "color": [1.0, 0.6, 0.4]}),
                                 ("move", {"location": [7.0, 1.6, 0.9]})):
                before = {n: stat(server, n) for n in ("renders_total", "probe_renders_total",
                                                       "carried_over_total", "bases_carried_total")}
                t0 = time.perf_counter()
                put(change)
                settle(server)
                counts[step] = {n.removesuffix("_total"): stat(server, n) - v
                                for n, v in before.items()}
                counts[step]["seconds"] = time.perf_counter() - t0
        out[label] = counts
        print(f"light changes {label} bases: {counts}", flush=True)
    return out


SLIDER = """async ([name, energy]) => {
  const g = window.__gimap, c = g.client;
  const t0 = performance.now();
  let tEvent = null, fEvent = null;
  const applied = new Promise((resolve) => c.onLights((lights) => {
    if (tEvent === null && lights[name] && lights[name].energy === energy) {
      tEvent = performance.now(); fEvent = g.state.frames; resolve();
    }
  }));
  const r = await g.gi.changeLight(name, { energy });
  await applied;
  await new Promise((resolve) => requestAnimationFrame(() => resolve()));
  return { status: r.status, request_to_event_ms: tEvent - t0,
           event_to_next_frame_ms: performance.now() - tEvent,
           frames_to_draw_it: g.state.frames - fEvent,
           fetches_after: c.stats.bytes };
}"""


def slider_to_screen(server, repeats: int = 5) -> dict:
    """A visitor's intensity change in headless Chromium (the viewer app on the farm): ms
    from the PUT to the light event that sets the basis scales, and from there to the next
    frame drawn (which uses them: the uniforms are set in the event's handler); bytes fetched
    meanwhile (none)."""
    from helpers import CHROMIUM, CHROMIUM_FLAGS
    from playwright.sync_api import sync_playwright
    from support.viewer_page import open_viewer
    runs = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        page = open_viewer(browser, server.base, {"width": 320, "height": 180})
        # Every map of the first batch in (the bytes after it are the light changes' alone).
        page.wait_for_function("window.__gimap.client.downloading === 0 && "
                               "window.__gimap.client.queue.length === 0", timeout=120000)
        bytes_before = page.evaluate("window.__gimap.client.stats.bytes")
        for i in range(repeats):
            runs.append(page.evaluate(SLIDER, ["bedside_lamp", 20.0 + i]))
        fetched = page.evaluate("window.__gimap.client.stats.bytes") - bytes_before
        browser.close()
    return {"runs": runs, "bytes_fetched": fetched,
            "median_request_to_event_ms": float(np.median([r["request_to_event_ms"]
                                                           for r in runs])),
            "median_event_to_next_frame_ms": float(np.median([r["event_to_next_frame_ms"]
                                                              for r in runs])),
            "max_frames_to_draw_it": max(r["frames_to_draw_it"] for r in runs)}


def report(result: dict, out: Path) -> None:
    lines = ["# GI bases: composed against rendered, and what they cost", "",
             __doc__.split("\n\n", 1)[1].strip(), "",
             f"Bake settings: {SETTINGS.resolution} px faces, denoised, adaptive sampling at "
             f"{SETTINGS.noise_threshold}; samples and tree per scene below. One run, this "
             "machine (2 cores, CPU Cycles).", ""]
    rows = []
    for name, r in result["scenes"].items():
        b = r["bake"]
        rows.append([name, ", ".join(b["lights"]), b["nodes"], r["samples"],
                     f"{b['seconds_with']:.0f}",
                     f"{b['seconds_without']:.0f}", f"{b['time_ratio']:.2f}",
                     f"{b['exr_bytes_per_node_with'] / 1024:.1f} / "
                     f"{b['exr_bytes_per_node_without'] / 1024:.1f}",
                     f"{b['published_bytes_per_node_with'] / 1024:.1f} / "
                     f"{b['published_bytes_per_node_without'] / 1024:.1f}"])
    lines += ["## Bake cost, with bases against without (same run)", ""]
    lines += table(["scene", "dynamic lights", "nodes", "samples", "bake s, with",
                    "bake s, without",
                    "time ratio", "EXR KiB/node with / without",
                    "published KiB/node with / without"], rows)
    lines += ["", "## Composed against rendered", "",
              "Per-node GI PSNR (dB; median, 10th percentile, minimum over the nodes) of the GI "
              "composed from the bases against the GI baked directly for the setting. The "
              "first row of each scene is the noise floor: the baked setting rendered twice "
              "with two seeds.", ""]
    rows = []
    for name, r in result["scenes"].items():
        f, c = r["baked"]["another_seed"], r["baked"]["composed"]
        rows.append([name, "baked, another seed (floor)", f"{f['median_db']:.1f}",
                     f"{f['p10_db']:.1f}", f"{f['min_db']:.1f}", ""])
        rows.append([name, "baked, composed", f"{c['median_db']:.1f}", f"{c['p10_db']:.1f}",
                     f"{c['min_db']:.1f}", ""])
        for label, s in r["settings"].items():
            p = s["per_node"]
            walk = (f"{s['walk']['composed']['ssim_gi']:.4f} / "
                    f"{s['walk']['direct']['ssim_gi']:.4f} ({s['walk_ssim_change']:+.4f})"
                    if "walk" in s else "")
            rows.append([name, label, f"{p['median_db']:.1f}", f"{p['p10_db']:.1f}",
                         f"{p['min_db']:.1f}", walk])
    lines += table(["scene", "setting", "median PSNR", "p10", "min",
                    "walk GI SSIM, composed / direct (change)"], rows)
    floors = {n: r["baked"]["another_seed"]["median_db"] for n, r in result["scenes"].items()}
    worst = {n: min(s["per_node"]["median_db"] for s in r["settings"].values())
             for n, r in result["scenes"].items()}
    lines += ["", "Reading: the direct bake is itself a render with noise, so a PSNR near the "
              "floor (a second seed of the baked setting) is as close as two renders of one "
              "setting get. Worst setting's median against the floor: "
              + "; ".join(f"{n} {worst[n]:.1f} dB against {floors[n]:.1f}" for n in floors)
              + ". The floor is measured at the baked setting only; another setting's render "
              "has noise of its own (a dimmer sun: less light, the same absolute noise)."]
    frames = result.get("frames")
    if frames:
        c, d = frames["composed"], frames["direct"]
        lines += ["", f"## The viewer's frame after a colour change, against Cycles (the "
                  "classroom)", "",
                  "bench_classroom's method: its scene camera, 480 x 270, the viewer's frame at "
                  "rest through the file's view transform against Cycles' Combined render of "
                  f"the state ({frames['reference_samples']} samples, denoised, "
                  f"{frames['reference_seconds']:.0f} s), grey SSIM. The setting: "
                  f"{FRAME_SETTING} ({json.dumps(frames['changes'])}). Composed: the tree "
                  "baked with bases, the colours put to the farm (same key, nothing "
                  "rendered; the shader composes). Direct: the tree baked for that state. "
                  "Both trees are the classroom's above (depth 2, levels 0..1).", ""]
        lines += table(["viewer's tree", "SSIM against Cycles", "mean luminance / Cycles"],
                       [["bases, composed in the shader", f"{c['ssim']:.3f}",
                         f"{c['luminance_ratio']:.2f}"],
                        ["baked directly for the state", f"{d['ssim']:.3f}",
                         f"{d['luminance_ratio']:.2f}"]])
        lines += ["", f"Change: {frames['ssim_change']:+.3f} SSIM (target: within 0.01). "
                  f"The two viewer GI terms against each other: SSIM "
                  f"{frames['gi_term_ssim']:.3f}.", "",
                  "![Cycles, composed, direct](bases_classroom.png)", "",
                  "Scene: \"Japanese Classroom\" by NovaZeeke, CC-BY 3.0 (a lamp added)."]
    farm = result.get("light_changes")
    slider = (farm or {}).get("slider")
    if slider:
        lines += ["", "## A slider to the screen (Chromium, SwiftShader, the viewer app on the "
                  "farm, 320 x 180)", "",
                  f"An energy change of the bedside lamp, {len(slider['runs'])} times: the PUT "
                  f"to the light event {slider['median_request_to_event_ms']:.0f} ms (median), "
                  f"the event to the next frame {slider['median_event_to_next_frame_ms']:.0f} "
                  f"ms (a SwiftShader frame); frames from the event to the frame that draws "
                  f"it: at most {slider['max_frames_to_draw_it']} (1: the next; the basis "
                  f"scales are set in the event's handler); bytes fetched meanwhile: "
                  f"{slider['bytes_fetched']}."]
        farm = {k: v for k, v in farm.items() if k != "slider"}
    if farm:
        lines += ["", "## What a light change renders (a real farm, one worker, the demo)", ""]
        rows = []
        for label, counts in farm.items():
            for step, c in counts.items():
                rows.append([f"{label} bases", step, int(c["renders"]), int(c["probe_renders"]),
                             int(c["carried_over"]), int(c["bases_carried"]),
                             f"{c['seconds']:.1f}"])
        lines += table(["tree", "change of the bedside lamp", "node renders", "probe renders",
                        "carried over", "bases carried", "seconds until 5 s idle"], rows)
    write("bases", result, lines, out)


def main(argv=None) -> dict:
    import argparse
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scene", action="append", help=f"of {', '.join(SCENES)} (default all)")
    p.add_argument("--no-farm", action="store_true", help="leave out the farm's light changes")
    p.add_argument("--farm-only", action="store_true",
                   help="rerun the farm's light changes only, on the trees a full run left")
    p.add_argument("--frames-only", action="store_true",
                   help="rerun the classroom's frames after a colour change only, on the trees "
                        "a full run left")
    p.add_argument("--quick", action="store_true",
                   help="a smoke run: depth 1, level 0 only, 8 samples (the report says so)")
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args([] if argv is None else argv)
    if args.quick:
        for name in SCENES:
            SCENES[name] = (1, 0, 8)
    result = {"scenes": {}}
    if args.farm_only or args.frames_only:
        result = json.loads((args.out / "bases.json").read_text())
        if args.farm_only:
            result["light_changes"] = light_change_renders()
        if args.frames_only:
            result["frames"] = colour_change_frames()
        report(result, args.out)
        return result
    for name in args.scene or SCENES:
        result["scenes"][name] = scene_run(name)
        report(result, args.out)
    if "classroom" in result["scenes"] and not args.quick:
        result["frames"] = colour_change_frames()
        report(result, args.out)
    if "demo" in (args.scene or SCENES) and not args.quick:
        result["scenes"]["demo, 512 samples"] = scene_run("demo", exact=True)
        report(result, args.out)
    if not args.no_farm and "demo" in result["scenes"]:
        result["light_changes"] = light_change_renders()
    report(result, args.out)
    return result


if __name__ == "__main__":
    import sys
    main(sys.argv[1:])
