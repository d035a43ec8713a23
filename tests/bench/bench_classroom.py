"""A real scene end to end: the viewer's frame against Cycles' own render of the same camera.

"Japanese Classroom" by NovaZeeke (CC-BY 3.0, ../shared/scenes/README.md): sun and sky through
windows. Baked with a bounds box around the room (the file's outdoor ground plane would make
the bounds 222 m wide): a box object added to a copy of the file, hidden, given to --bounds.
The viewer (headless Chromium, SwiftShader, GI warp) at the scene camera against Cycles'
Combined render of that camera (1024 samples, denoised, the file's AgX view transform), both
480 x 270; SSIM (scikit-image, on the grey images) and mean luminance, at two sun positions (the
file's, and the sun turned 60 degrees about Z and 15 degrees higher: a second bake). The picture
puts them side by side, one row per sun. `run_all.py classroom --sun 0` runs one sun alone (an
hour from nothing on a 2-core machine): the other rows are kept from the last results, each with
the bake it was made with.

Both frames are shown through the file's own view transform: Cycles' by Blender, the viewer's by
the table the bake makes with Blender's colour management (view.png). At rest the viewer
averages 64 frames, each with a sub-pixel offset from Cycles' pixel filter, the sun drawn over
its disc and the GI at every fragment (viewer/src/accumulate.js, gimap.js's atRest); the
screenshot is taken once they are in. A moving frame (one frame, its GI from the GI pass at the
library's default resolution) is scored too. Where the difference
lies: Cycles renders the lamps' direct light alone too (no bounce, the world seen by the camera
only; 1024 samples, denoised), and the viewer gives its frame without GI; each side's frame
minus that is "the rest" (GI, the sky's light, reflections). Mixing one side's direct light with
the other's rest, through the same table, says how far each term holds the SSIM back; so does
swapping the GI terms alone (cycles_gi renders Cycles' for the camera's pixels).

The viewer's GI is the blended warp (addon/core/blend.py: each fragment's GI from the 12
resident nodes whose capture points are nearest to it); the same page, same run, also
gives its frame with the single-node warp it replaced (GI mode "single node": the paper's
ranked references, the camera's node first), so the two stand side by side.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

import cv2
import numpy as np

import bench_warp_quality as quality
from common import RESULTS, WORK, table, write
from helpers import CHROMIUM, CHROMIUM_FLAGS, FarmServer, run_farm
from addon.core.store import VIEW_NAME, Store
from support.bpy_scenes import box_object
from support.viewer_page import resting_frame, settled

CLASSROOM = Path(__file__).resolve().parents[3] / "shared" / "scenes" / "classroom.blend"
ROOM = ((-4.6, -6.1, -0.05), (4.6, 6.1, 3.15))  # around the room's walls (Mesh042)
SIZE = (480, 270)
#: The bake: the tree's depth and the bounds box, every other setting the bake's default (what an
#: artist gets: 64 px faces, 64 samples with adaptive stopping, reflections).
BAKE = ("--depth", "3", "--levels", "1", "--bounds", "RoomBounds")
#: What a bake makes beyond its arguments, kept with each store (bench_bake.json): a store made
#: before the last change of it is baked again. 2 (24 December): the GI maps denoised with
#: Cycles' denoising albedo and normal as guides (addon/blender/compat.py). 3 (the same day):
#: the nodes above the leaves at 4x the samples (BakeSettings.coarse_sample_factor).
BAKE_REVISION = 3
#: Sun rotations (XYZ Euler, radians) added to the file's: its own, and turned and raised.
FILE_SUN = "the file's sun"
SUNS = {FILE_SUN: (0.0, 0.0, 0.0), "sun turned 60 deg, 15 deg higher": (-0.26, 0.0, 1.05)}
REFERENCE_SAMPLES = 1024
#: How long the viewer's 64 samples at rest may take (SwiftShader, the GI at every fragment).
RESTING_MS = 600000
#: The seed of a second draw of the reference (its own noise; the file's seed gives the first).
OTHER_SEED = 7
CREDIT = '"Japanese Classroom" by NovaZeeke, CC-BY 3.0'


def with_bounds_box(path: Path, turn=(0.0, 0.0, 0.0)) -> Path:
    """The classroom with its bounds box and the sun turned by ``turn``, saved at ``path``.
    Saved again only when what it is made of changed (the shared file, the room, the turn), so
    that its mtime, which keys bench_warp_quality's cached ground truth, stays put; the recipe
    is kept beside it. Returns ``path``; the scene is left open."""
    import bpy
    source = CLASSROOM.stat()
    recipe = json.dumps({"source": [source.st_mtime_ns, source.st_size],
                         "room": ROOM, "turn": list(turn)})
    kept = path.with_suffix(".recipe.json")
    if path.is_file() and kept.is_file() and kept.read_text() == recipe:
        bpy.ops.wm.open_mainfile(filepath=str(path), use_scripts=False)
        return path
    bpy.ops.wm.open_mainfile(filepath=str(CLASSROOM), use_scripts=False)
    box_object("RoomBounds", *ROOM, hide_viewport=True, hide_render=True)
    sun = bpy.data.objects["Sun"]
    sun.rotation_euler = [a + b for a, b in zip(sun.rotation_euler, turn)]
    path.parent.mkdir(parents=True, exist_ok=True)  # a fresh clone has no work folder yet
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    kept.write_text(recipe)
    return path


def cycles_reference(blend: Path, out: Path, lamps_only: bool = False, seed: int | None = None,
                     changes: dict | None = None) -> float:
    """Cycles' render of the scene camera (Combined, denoised): ``out`` (PNG, through the file's
    view transform) and ``out`` with .exr (linear). ``lamps_only``: the lamps' direct light alone
    (no bounce; the world is seen by the camera but lights nothing). ``seed``: Cycles' seed
    instead of the file's (another draw of the same render: its noise). ``changes``: dynamic
    lights' parameters set first (lights.apply_light_state)."""
    import bpy
    from addon.blender.export import _png_output
    from addon.blender.lights import apply_light_state
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    scene = bpy.context.scene
    if changes:
        apply_light_state(scene, changes)
    scene.render.engine = "CYCLES"
    scene.cycles.samples = REFERENCE_SAMPLES
    if seed is not None:
        scene.cycles.seed = seed
    scene.cycles.use_denoising = True
    scene.render.resolution_x, scene.render.resolution_y = SIZE
    scene.render.resolution_percentage = 100
    if lamps_only:
        scene.cycles.max_bounces = 0
        seen = scene.world.cycles_visibility
        seen.diffuse = seen.glossy = seen.transmission = seen.scatter = False
    t0 = time.perf_counter()
    bpy.ops.render.render()
    seconds = time.perf_counter() - t0
    result = bpy.data.images["Render Result"]
    with _png_output(scene):
        result.save_render(str(out), scene=scene)
    im = scene.render.image_settings
    im.media_type, im.file_format, im.color_depth = "IMAGE", "OPEN_EXR", "32"
    result.save_render(str(out.with_suffix(".exr")), scene=scene)
    return seconds


def cycles_gi(blend: Path, out: Path) -> tuple[np.ndarray, np.ndarray]:
    """Cycles' own GI term at the scene camera's pixels, as a bake defines a GI map's texels
    (bench_warp_quality.render_ground_truth), and Cycles' Diffuse Color (SIZE, linear); both
    kept in ``out`` (.npz)."""
    if out.is_file():
        saved = np.load(out)
        return saved["gi"], saved["colour"]
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    scene = bpy.context.scene
    (frame,) = quality.render_ground_truth(scene, [scene_view(scene.camera)])
    np.savez(out, gi=frame["gi"], colour=frame["albedo"])
    return frame["gi"], frame["albedo"]


def read_exr(path: Path) -> np.ndarray:
    import OpenEXR
    with OpenEXR.File(str(path)) as f:
        channels = f.channels()
        name = next((n for n in ("RGBA", "RGB") if n in channels), None)
        rgb = channels[name].pixels if name else np.stack([channels[c].pixels for c in "RGB"], -1)
    return rgb[..., :3].astype(np.float64)


def viewer_frame(store: Path, out: Path, lights: dict | None = None) -> dict:
    """The viewer's screenshot to ``out`` once its frame at rest has converged; its linear
    frames at rest (the mean of the samples, viewer/src/accumulate.js): the GI term alone, the
    frame with the blended warp, without GI, with the single-node warp and with the blended
    warp and no reflections. A moving frame's screenshot (not refined) to ``out`` with
    _moving. ``lights``: changes of dynamic lights (name -> parameters) put
    to the farm first, as an operator would (the store is changed by them)."""
    import httpx
    from playwright.sync_api import sync_playwright
    with FarmServer(store, workers=0, timeout=120) as server, sync_playwright() as p:
        for name, change in (lights or {}).items():
            httpx.put(f"{server.base}/api/v1/lights/{name}", json=change,
                      timeout=60).raise_for_status()
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        page = browser.new_page(viewport={"width": SIZE[0], "height": SIZE[1]})
        page.goto(f"{server.base}/")
        page.wait_for_function("window.__gimap && window.__gimap.state.giReady", timeout=300000)
        page.evaluate("document.querySelector('.lil-gui').style.display = 'none';"
                      "document.getElementById('stats').style.display = 'none'")
        page.wait_for_function("window.__gimap.client.fade >= 1", timeout=60000)

        settled(page, 2, RESTING_MS)
        page.screenshot(path=str(out))
        # A moving frame: one frame, not refined (no sub-pixel samples, the soft-shadow
        # estimate, the GI from its pass at the default resolution: gimap.js).
        page.evaluate("window.__gimap.state.refine = false")
        settled(page, 2)
        page.screenshot(path=str(out.with_name(out.stem + "_moving.png")))
        page.evaluate("window.__gimap.state.refine = true")
        resting = lambda: resting_frame(page, 2, RESTING_MS)  # noqa: E731

        # The warp's GI term alone, then the frames with and without GI, and with the
        # single-node warp (its screenshot too).
        page.evaluate("window.__gimap.setView('GI only')")
        linear = {"gi": resting()}
        page.evaluate("window.__gimap.setView('final')")
        for mode in ("warp", "off", "single node"):
            page.evaluate(f"window.__gimap.setMode('{mode}')")
            linear[mode] = resting()
        page.screenshot(path=str(out.with_name(out.stem + "_single.png")))
        # The blended warp with the reflections off (bench_classroom_reflections).
        page.evaluate("window.__gimap.setMode('warp'); window.__gimap.gi.reflections = false")
        linear["no reflections"] = resting()
        linear["resident_bytes"] = np.array(page.evaluate("window.__gimap.state.residentBytes"))
        linear["nodes"] = np.array(page.evaluate("window.__gimap.client.cache.size"))
        browser.close()
    return linear


def grey_ssim(a, b) -> float:
    from skimage.metrics import structural_similarity
    g = [cv2.cvtColor(np.clip(x, 0, 255).astype(np.float32), cv2.COLOR_RGB2GRAY) / 255.0
         for x in (a, b)]
    return float(structural_similarity(g[0].astype(np.float64), g[1].astype(np.float64),
                                       data_range=1.0))


def scene_view(cam):
    """The Blender camera ``cam`` as a warp.Camera of SIZE."""
    from addon.core import warp
    w, h = SIZE
    if (cam.data.shift_x or cam.data.shift_y or cam.data.type != "PERSP"
            or cam.data.sensor_fit == "VERTICAL" or w < h):
        raise SystemExit("bench_classroom: only an unshifted perspective camera whose sensor "
                         "fits the frame's width is handled")
    fov_x = 2.0 * math.atan(0.5 * cam.data.sensor_width / cam.data.lens)
    return warp.Camera(np.array(cam.matrix_world.translation),
                       np.array(cam.matrix_world.to_3x3().normalized()), fov_x, w, h)


def where_it_lies(store: Path, cycles: np.ndarray, cycles_lamps: np.ndarray, linear: dict,
                  cycles_gi_term: tuple) -> dict:
    """SSIMs of mixed frames through the store's view table (module docstring), of each side's
    frame with the other's GI term (``cycles_gi_term``: cycles_gi), and of the single-node
    warp's frame."""
    from addon.core import view_lut
    table = cv2.imread(str(store / VIEW_NAME))[..., ::-1]
    shown = lambda x: view_lut.apply(table, x)  # noqa: E731
    ours_lamps, ours_rest = linear["off"], linear["warp"] - linear["off"]
    cycles_rest = cycles - cycles_lamps
    truth = shown(cycles)
    lum = lambda x: float((x @ [0.2126, 0.7152, 0.0722]).mean())  # noqa: E731
    parts = {"linear_frames": grey_ssim(shown(linear["warp"]), truth),
             "single_node": grey_ssim(shown(linear["single node"]), truth),
             "ours_lamps_cycles_rest": grey_ssim(shown(ours_lamps + cycles_rest), truth),
             "cycles_lamps_ours_rest": grey_ssim(shown(cycles_lamps + ours_rest), truth),
             "lamps_luminance_ratio": lum(ours_lamps) / lum(cycles_lamps),
             "rest_luminance_ratio": lum(ours_rest) / lum(cycles_rest)}
    # The GI terms swapped, each times Cycles' Diffuse Color (the light a diffuse surface sends
    # back): the viewer's frame with Cycles' GI is what a perfect bake and warp would give it.
    gi, colour = cycles_gi_term
    swap = colour * (gi - linear["gi"])
    parts["ours_with_cycles_gi"] = grey_ssim(shown(linear["warp"] + swap), truth)
    parts["cycles_with_our_gi"] = grey_ssim(shown(cycles - swap), truth)
    return parts


def baked_once(blend: Path, store: Path, bake, also: str | None = None) -> float:
    """``store`` baked from ``blend`` with the bake arguments ``bake``: baked again only when
    those or BAKE_REVISION changed (or the store lacks the file ``also``). Returns the bake's
    time, kept with the store it made (bench_bake.json)."""
    baked = store / "bench_bake.json"
    kept = json.loads(baked.read_text()) if baked.is_file() else {}
    if not (kept.get("bake") == list(bake) and kept.get("revision") == BAKE_REVISION
            and (also is None or (store / also).is_file())):
        shutil.rmtree(store, ignore_errors=True)
        t0 = time.perf_counter()
        run_farm("bake", blend, "--out", store, *bake, check=True, timeout=3600)
        baked.write_text(json.dumps({"seconds": time.perf_counter() - t0, "bake": list(bake),
                                     "revision": BAKE_REVISION}))
    return json.loads(baked.read_text())["seconds"]


def one_sun(index: int, turn) -> dict:
    from skimage.metrics import structural_similarity
    blend = with_bounds_box(WORK / f"classroom_box_{index}.blend", turn)
    store = WORK / f"classroom_store_{index}"
    # Also baked again for a store made before the bake wrote the view transform's table.
    bake_s = baked_once(blend, store, BAKE, also=VIEW_NAME)
    ref_path, view_path = WORK / f"classroom_cycles_{index}.png", WORK / f"classroom_viewer_{index}.png"
    # The reference depends on the file, the sun and the samples only: rendered once (7 min).
    timing = ref_path.with_suffix(".json")
    if ref_path.is_file() and ref_path.with_suffix(".exr").is_file() and timing.is_file():
        ref_s = json.loads(timing.read_text())["seconds"]
    else:
        ref_s = cycles_reference(blend, ref_path)
        timing.write_text(json.dumps({"seconds": ref_s, "samples": REFERENCE_SAMPLES}))
    lamps_path = WORK / f"classroom_cycles_lamps_{index}.png"
    if not lamps_path.with_suffix(".exr").is_file():
        cycles_reference(blend, lamps_path, lamps_only=True)
    linear = viewer_frame(store, view_path)
    np.savez_compressed(WORK / f"classroom_linear_{index}.npz", **linear)  # for diagnoses
    # Depends on the file, the sun and the samples only: rendered once (9 min).
    gi_term = cycles_gi(blend, WORK / f"classroom_gt_{index}_{quality.GT_SAMPLES}.npz")
    parts = where_it_lies(store, read_exr(ref_path.with_suffix(".exr")),
                          read_exr(lamps_path.with_suffix(".exr")), linear, gi_term)
    single_path = view_path.with_name(view_path.stem + "_single.png")
    moving_path = view_path.with_name(view_path.stem + "_moving.png")
    ref, view, single, moving = (cv2.imread(str(p))
                                 for p in (ref_path, view_path, single_path, moving_path))
    grey_of = lambda img: cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64) / 255  # noqa: E731
    grey = [grey_of(ref), grey_of(view), grey_of(single), grey_of(moving)]
    ssim, single_ssim, moving_ssim = (float(structural_similarity(grey[0], g, data_range=1.0))
                                      for g in grey[1:])
    lum = float(grey[1].mean() / grey[0].mean())
    with Store(store) as st:
        nodes = sum(1 for n in st.nodes() if st.is_baked(n.key, st.meta["light_key"]))
    run = {"ssim": ssim, "single_node_ssim": single_ssim, "moving_ssim": moving_ssim,
           "luminance_ratio": lum,
           "bake_seconds": bake_s, "baked_nodes": nodes,
           "reference_seconds": ref_s, "where": parts,
           "resident_bytes": int(linear["resident_bytes"]), "resident_nodes": int(linear["nodes"]),
           "pair": np.concatenate([ref, single, view], axis=1)}
    if index == 0:
        # The reference's own noise: the same render with another seed, compared alike (once, 7 min).
        again = WORK / f"classroom_cycles_seed{OTHER_SEED}_{index}.png"
        if not again.is_file():
            cycles_reference(blend, again, seed=OTHER_SEED)
        run["reference_against_itself"] = float(structural_similarity(
            grey[0], grey_of(cv2.imread(str(again))), data_range=1.0))
    return run


def chosen_suns(argv: list[str] | None, prog: str):
    """The suns a classroom benchmark's command line names with --sun (indices), or all."""
    import argparse
    parser = argparse.ArgumentParser(prog=prog)
    parser.add_argument("--sun", type=int, action="append", choices=range(len(SUNS)),
                        help="run this sun alone (0: the file's; repeatable); the others' rows "
                             "are kept from the last results")
    return parser.parse_args(argv or []).sun or range(len(SUNS))


def kept_sun(results: str, index: int, name: str, height: int):
    """Sun ``index``'s results from benchmark ``results``' last run (RESULTS/results.json),
    that whole file, and the sun's ``height`` rows of its picture (results.png, BGR)."""
    try:
        last = json.loads((RESULTS / f"{results}.json").read_text())
        run = dict(last["suns"][name])
        rows = cv2.imread(str(RESULTS / f"{results}.png"))[index * height:(index + 1) * height]
    except (OSError, KeyError, ValueError, TypeError):
        raise SystemExit(f"bench_{results}: no earlier results for {name!r} to keep: run every "
                         "sun (no --sun)") from None
    return run, last, rows


def kept_run(index: int, name: str) -> dict:
    """Sun ``index``'s row (and its row of the picture, as "pair") from the last results."""
    run, last, rows = kept_sun("classroom", index, name, SIZE[1])
    run["pair"] = rows
    run.setdefault("bake", last["bake"])  # results written before each sun named its bake
    return run


def bakes_line(runs: dict) -> list[str]:
    """The bake's arguments, or each sun's where they differ."""
    bakes = {name: "`" + " ".join(r["bake"]) + "`" for name, r in runs.items()}
    if len(set(bakes.values())) == 1:
        return [f"Bake: {next(iter(bakes.values()))}."]
    return ["Bakes (each sun's row was made in its own run):", "",
            *[f"- {name}: {bake}" for name, bake in bakes.items()]]


def main(argv: list[str] | None = None) -> dict:
    chosen = chosen_suns(argv, "bench_classroom")
    WORK.mkdir(parents=True, exist_ok=True)
    runs = {name: {**one_sun(i, turn), "bake": list(BAKE)} if i in chosen else kept_run(i, name)
            for i, (name, turn) in enumerate(SUNS.items())}
    pair = np.concatenate([r.pop("pair") for r in runs.values()], axis=0)
    pair = cv2.copyMakeBorder(pair, 0, 22, 0, 0, cv2.BORDER_CONSTANT, value=(255, 255, 255))
    cv2.putText(pair, f"Cycles {REFERENCE_SAMPLES} spp | viewer, single-node warp | viewer, "
                      f"blended warp | {CREDIT}", (6, pair.shape[0] - 7), cv2.FONT_HERSHEY_SIMPLEX,
                0.4, (0, 0, 0), 1, cv2.LINE_AA)
    RESULTS.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(RESULTS / "classroom.png"), pair)
    result = {"suns": runs, "size": SIZE, "bake": list(BAKE)}
    rows = [[name, f"**{r['ssim']:.3f}**", f"{r['single_node_ssim']:.3f}",
             f"{r['moving_ssim']:.3f}" if "moving_ssim" in r else "not run",
             f"{r['where']['ours_with_cycles_gi']:.3f}",
             f"{r['ssim'] / r['where']['ours_with_cycles_gi']:.3f}",
             f"{r['luminance_ratio']:.2f}",
             f"{r['bake_seconds']:.0f} s, {r['baked_nodes']} nodes",
             f"{r['resident_nodes']} nodes, {r['resident_bytes'] / 2 ** 20:.1f} MiB",
             f"{r['reference_seconds']:.0f} s"] for name, r in runs.items()]
    lines = ["# A real scene: the viewer against Cycles", "", __doc__.strip(), "",
             *bakes_line(runs), "",
             *table(["sun", "SSIM, viewer (blended warp) against Cycles",
                     "SSIM, viewer with the single-node warp",
                     "SSIM, a moving frame (one frame, not refined; GI from its pass)",
                     "SSIM, viewer with Cycles' own GI term (a perfect GI term)",
                     "blended / perfect", "mean luminance, viewer / Cycles", "bake",
                     "resident set (GPU)", f"Cycles reference ({REFERENCE_SAMPLES} spp)"],
                    rows), "",
             f"Cycles against itself (the file's sun, seed {OTHER_SEED} against the file's seed, "
             f"compared alike): SSIM {runs[FILE_SUN]['reference_against_itself']:.3f}; what "
             "the reference's own noise costs.", "",
             "Where the difference lies (SSIM against Cycles of the viewer's and Cycles' linear "
             "frames, and of frames mixed from both, through the view table):", "",
             *table(["sun", "the viewer's frame", "our direct light + Cycles' rest",
                     "Cycles' direct light + our rest", "direct light, ours / Cycles' (luminance)",
                     "rest, ours / Cycles'"],
                    [[name, f"{w['linear_frames']:.3f}", f"{w['ours_lamps_cycles_rest']:.3f}",
                      f"{w['cycles_lamps_ours_rest']:.3f}", f"{w['lamps_luminance_ratio']:.2f}",
                      f"{w['rest_luminance_ratio']:.2f}"]
                     for name, w in ((n, r["where"]) for n, r in runs.items())]), "",
             "The GI term alone: each side's frame with the other's GI term in place of its own, "
             "each times Cycles' Diffuse Color. Cycles' GI term is the one a bake puts in a GI "
             "map (Diffuse Indirect, plus the world's Diffuse Direct light; denoised), rendered "
             f"for the camera's own pixels ({quality.GT_SAMPLES} samples, no adaptive stopping; "
             "bench_warp_quality's ground truth). The viewer's frame with it is "
             "what a perfect bake and warp would give the viewer.", "",
             *table(["sun", "the viewer's frame", "the viewer's frame with Cycles' GI term",
                     "Cycles' frame with the viewer's GI term"],
                    [[name, f"{w['linear_frames']:.3f}", f"{w['ours_with_cycles_gi']:.3f}",
                      f"{w['cycles_with_our_gi']:.3f}"]
                     for name, w in ((n, r["where"]) for n, r in runs.items())]), "",
             "Left to right: Cycles, the viewer with the single-node warp, the viewer with the "
             "blended warp; one row per sun.", "",
             "![Cycles and the viewer, side by side](classroom.png)", "",
             f"Scene: {CREDIT}."]
    write("classroom", result, lines)
    return result
