"""Warping quality against GI latency (the paper's section 5.5, figure 12), on any scene.

Scenes: the demo apartment (its walk at 1.2 m/s: living room, through the doorway, into the
bedroom), the courtyard and the Japanese Classroom (../shared/scenes, with a bounds box around
the room), or any .blend (`run_all.py warp_quality --scene FILE.blend [--bounds BOX] --out DIR`); the walk is the scene
camera's animation when it has one, else a walk generated through free space (walks.py).
Ground truth: Cycles renders at each walk camera (the GI term as our maps hold it, denoised,
plus the lamps' Diffuse Direct and Diffuse Color for the composite). GI available at time t: the
maps of the leaf the camera was in at t - latency (what the farm would have delivered), for
latencies of 250, 125, 80, 50 and 40 ms and tree depths 2 to 4; "leaf ready" uses the leaf of
the camera itself. Methods side by side on the same maps:

- copy: the cube looked up along the view ray, without parallax (the paper's baseline);
- 3D image warping: the reference texels forward-splatted into the view with a z-buffer, each
  splat as wide as the texel's footprint, holes inpainted by OpenCV (the classic method, done
  fairly: the paper's "traditional" baseline);
- texture warp, 1 ref: our depth-tested warp with the served node only, no hole fill;
- texture warp, 3 refs + fill: served node, its parent and the next node on the walk, ranked by
  equation 3, hole fill and the parent as fallback (what the viewer does);
- blended warp: each point's GI from the nodes serving the eight lattice corners around it
  (addon/core/blend.py, what the viewer does now), with the served node's references as its
  fallback; the nodes it has are those a batch (neighbourhood.around at the served level) at
  t - latency brought;
- three.js LightProbeGrid, the peer a web developer would pick today (its own table).

SSIM and PSNR on Reinhard-tone-mapped images, of the GI term and of the composite
albedo x (direct + GI), over the pixels where the GI term is defined (:func:`scores`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from addon.core import cube, octree as oct, warp
from addon.core.octree import Octree
from addon.core.settings import BakeSettings
from addon.core.store import Store
from support.preview import tonemap

from common import RESULTS, WORK, demo_store, plot, scene_blend, table, write

SCENES = ("demo", "courtyard", "classroom")
#: The demo's walk (living room, through the doorway, into the bedroom), at walks.SPEED.
WAYPOINTS = np.array([(1.5, 3.2, 1.6), (3.5, 1.5, 1.6), (4.6, 1.25, 1.6), (6.2, 1.25, 1.6)])
FRAMES = 12
#: Frames rendered again with another seed to measure the ground truth's own noise.
NOISE_FRAMES = 4
LATENCIES_MS = (250, 125, 80, 50, 40)
DEPTHS = (2, 3, 4)
WIDTH, HEIGHT, FOV = 128, 72, math.radians(75)
GT_SAMPLES = 1024  # no adaptive stopping: every pixel gets them all
#: The GI term is what this measures: no glossy pass (the bake's default stores one too).
BAKE = BakeSettings(resolution=48, samples=64, noise_threshold=0.02, max_bounces=4, denoise=True,
                    glossy=False)
METHODS = ("copy", "3D image warping", "texture warp, 1 ref", "texture warp, 3 refs + fill",
           "blended warp")
#: three.js LightProbeGrid spacings (metres). Our depth-3 maps take 2.2 MB, a 0.15 m grid as
#: much, but LightProbeGridWebGL bakes at most MAX_TEXTURE_SIZE probes (8192 on SwiftShader,
#: 16384 on most GPUs): 0.3 m (5040 probes) is the densest that bakes here.
GRID_SPACINGS = (0.5, 0.3)
#: LightProbeGridWebGL's limit on this machine (SwiftShader's MAX_TEXTURE_SIZE).
PROBE_LIMIT = 8192
#: ... and the bake time this benchmark affords it: probes x scene triangles.
GRID_WORK = 250_000_000
#: Bytes a texel of our maps takes in rgbe8 before PNG compression (GI, exponent, depth).
MAP_TEXEL_BYTES = 9


def render_ground_truth(scene, cams, seed: int = 0):
    """Per camera: the GI term as our maps define it (denoised Diffuse Indirect, plus the Diffuse
    Direct light of the sources the viewer does not render, the world and emissive surfaces, as
    the bake adds it: addon/blender/render.py), the lamps' Diffuse Direct (what the viewer renders
    itself), Diffuse Color and world positions (all of one size and field of view, the first's;
    Cycles' ``seed``: two seeds measure the ground truth's own noise)."""
    import bpy
    import OpenEXR
    from mathutils import Matrix
    from addon.blender import render
    vl = bpy.context.view_layer
    for attr in ("use_pass_diffuse_indirect", "use_pass_diffuse_direct", "use_pass_diffuse_color",
                 "use_pass_z", "use_pass_normal"):
        setattr(vl, attr, True)
    vl.cycles.denoising_store_passes = True  # the denoiser's guides (compat.DenoiseCompositor)
    r = scene.render
    r.engine, scene.cycles.device = "CYCLES", "CPU"
    r.resolution_x, r.resolution_y, r.resolution_percentage = cams[0].width, cams[0].height, 100
    scene.cycles.samples, scene.cycles.use_denoising = GT_SAMPLES, False
    scene.cycles.use_adaptive_sampling, scene.cycles.max_bounces = False, 8
    scene.cycles.seed = seed
    im = r.image_settings
    im.media_type, im.file_format, im.color_depth = "MULTI_LAYER_IMAGE", "OPEN_EXR_MULTILAYER", "32"
    from addon.blender import compat
    denoiser = compat.DenoiseCompositor(scene, vl, "Diffuse Indirect")
    denoiser.use(True)
    data = bpy.data.cameras.new("gt")
    data.sensor_fit, data.angle, data.clip_start = "HORIZONTAL", cams[0].fov_x, 0.01
    obj = bpy.data.objects.new("gt", data)
    scene.collection.objects.link(obj)
    scene.camera = obj
    out = Path(WORK) / "gt.exr"
    r.filepath = str(out)

    def render_at(cam) -> dict:
        """Every channel of the render at ``cam``, by name."""
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = cam.rotation, cam.position
        obj.matrix_world = Matrix(m.tolist())
        bpy.ops.render.render(write_still=True)
        ch = {}
        for part in OpenEXR.File(str(out), separate_channels=True).parts:
            ch.update({k: v.pixels for k, v in part.channels.items()})
        return ch

    frames = []
    for cam in cams:
        ch = render_at(cam)
        get = lambda name: np.stack([ch[f"{vl.name}.{name}.{c}"] for c in "RGB"], -1)
        depth = ch[f"{vl.name}.Depth.Z"].astype(np.float64)
        depth[depth >= 1e9] = np.inf
        frames.append({"gi": np.stack([ch[f"Composite.Combined.{c}"] for c in "RGB"], -1),
                       "direct": get("Diffuse Direct"), "albedo": get("Diffuse Color"),
                       "normals": np.stack([ch[f"{vl.name}.Normal.{c}"] for c in "XYZ"],
                                           -1).astype(np.float64),
                       "positions": cam.positions_from_depth(depth)})
    if render.unrendered_sources(scene):
        # Their direct light: the same cameras with every lamp hidden and no bounce, moved from
        # the direct term to the GI term.
        lamps = [o for o in scene.objects if o.type == "LIGHT" and not o.hide_render]
        for o in lamps:
            o.hide_render = True
        scene.cycles.max_bounces = 0
        denoiser.feed("Diffuse Direct")
        for cam, frame in zip(cams, frames):
            ch = render_at(cam)
            world = np.stack([ch[f"Composite.Combined.{c}"] for c in "RGB"], -1)
            frame["gi"] = frame["gi"] + world
            frame["direct"] = np.maximum(frame["direct"] - world, 0.0)
        for o in lamps:
            o.hide_render = False
    return frames


#: Set by a bench's --reuse-bakes: bake_nodes keeps a store it made before for the same request.
REUSE_BAKES = False
REUSE_BAKES_HELP = ("read the maps of the last run where nothing they depend on changed "
                    "(after a change to the warp, not to the bake)")


def bake_nodes(scene, tree: Octree, keys, root: Path, bounds: str | None = None,
               settings: BakeSettings | None = None):
    """Bake ``keys`` into a fresh store at ``root`` with ``settings`` (default BAKE):
    ({key: RefCube}, summary, seconds). The ``bounds`` box object is not scene (hidden from
    renders and rays, as the CLI does).

    With REUSE_BAKES, a store at ``root`` that this function made for the same scene lights,
    tree, keys, bounds and settings is read instead (its summary and bake time as recorded):
    for rerunning a bench after a change to the warp, not to the bake."""
    settings = settings or BAKE
    from addon.blender import lights, runner
    state = lights.dynamic_light_state(scene)
    request = {"tree": [list(tree.bounds_min), list(tree.bounds_max), tree.depth],
               "keys": sorted(int(k) for k in keys), "bounds": bounds,
               "settings": json.loads(settings.to_json()), "lights": state}
    made = None
    if REUSE_BAKES and (root / "store.sqlite").is_file():
        with Store(root) as store:
            made = store.meta.get("bench_bake")
    if made is not None and made["request"] == json.loads(json.dumps(request)):
        summary = runner.BakeSummary(**made["summary"])
        seconds = made["seconds"]
        print(f"{root.name}: reusing the {summary.baked} maps baked before", flush=True)
    else:
        shutil.rmtree(root, ignore_errors=True)
        with Store.create(root, root.name, tree, settings.resolution) as store:
            store.set_meta("excluded_objects", [bounds] if bounds else [])
            light = store.put_light_state(state)
            t0 = time.perf_counter()
            summary = runner.bake(scene, store, sorted(keys, key=lambda k: (oct.key_level(k), k)),
                                  settings, light)
            seconds = time.perf_counter() - t0
            store.set_meta("bench_bake", {"request": request, "seconds": seconds, "summary": {
                k: getattr(summary, k) for k in ("planned", "baked", "already", "skipped",
                                                 "failed")}})
    with Store(root) as store:
        light = store.light_key_of(state)
        cubes = {}
        for k in keys:
            if store.is_baked(k, light):
                m = store.read_map(k, light)
                cubes[k] = warp.RefCube(store.node_centre(k), m.gi.astype(np.float32), m.depth)
    return cubes, summary, seconds


def copy_lookup(ref, cam, positions):
    """The cube looked up along the view ray (no parallax)."""
    d = (positions - cam.position).reshape(-1, 3)
    ok = np.all(np.isfinite(d), axis=1)
    out = np.zeros_like(d)
    face, row, col = cube.direction_to_texel(d[ok], ref.resolution)
    n = ref.resolution
    out[ok] = ref.gi[face, np.clip(row.astype(int), 0, n - 1), np.clip(col.astype(int), 0, n - 1)]
    return out.reshape(positions.shape)


#: Largest splat, in pixels either side of its centre (a texel right in front of the camera).
MAX_SPLAT_RADIUS = 6


def _inpaint(channel, holes):
    """OpenCV's Telea inpainting of one linear channel, through 16 bits scaled to its peak: on
    float32 input cv2.inpaint invents values (measured: 1.45 out of an image of 1e-6)."""
    import cv2
    peak = max(float(channel.max()), 1e-30)
    q = np.round(np.clip(channel / peak, 0, 1) * 65535).astype(np.uint16)
    return cv2.inpaint(q, holes, 3, cv2.INPAINT_TELEA).astype(np.float64) / 65535 * peak


def forward_splat(ref, cam, positions=None):
    """Classic 3D image warping, done fairly (the paper's "traditional" method): every reference
    texel forward-projected into the view with a z-buffer, as a square splat as wide as the
    texel's footprint there (its width across its ray, 2 z / (N |d|) at planar depth z, over its
    depth in the view), and the holes left where the view sees a surface filled by OpenCV's
    inpainting (Telea) per channel. ``positions`` (the view's surfaces, NaN for sky) say which
    pixels are holes; without them every pixel without a splat is one."""
    import cv2
    n = ref.resolution
    pts, cols, sizes = [], [], []
    for f in range(6):
        d = cube.pixel_directions(f, n).reshape(-1, 3)
        z = ref.depth[f].reshape(-1)
        ok = np.isfinite(z)
        pts.append(ref.centre + d[ok] * z[ok, None])
        cols.append(ref.gi[f].reshape(-1, 3)[ok])
        # The texel's width across its ray: 2 z / N in the face plane, foreshortened by 1/|d|.
        sizes.append(2.0 * z[ok] / n / np.linalg.norm(d[ok], axis=1))
    pts, cols, sizes = np.concatenate(pts), np.concatenate(cols), np.concatenate(sizes)
    local = (pts - cam.position) @ np.asarray(cam.rotation)  # camera axes: right, up, back
    depth = -local[:, 2]
    front = depth > 1e-6
    t = math.tan(0.5 * cam.fov_x)
    px_per_unit = 0.5 * cam.width / t  # pixels per unit of x / depth
    x = local[front, 0] / depth[front] / t
    y = local[front, 1] / depth[front] / (t * cam.height / cam.width)
    col = np.floor((x + 1) * 0.5 * cam.width).astype(int)
    row = np.floor((1 - y) * 0.5 * cam.height).astype(int)
    radius = np.clip(np.ceil(0.5 * sizes[front] / depth[front] * px_per_unit - 0.5), 0,
                     MAX_SPLAT_RADIUS).astype(int)
    colours, zs = cols[front], depth[front]
    cand_pix, cand_z, cand_i = [], [], []
    for dr in range(-MAX_SPLAT_RADIUS, MAX_SPLAT_RADIUS + 1):
        for dc in range(-MAX_SPLAT_RADIUS, MAX_SPLAT_RADIUS + 1):
            use = radius >= max(abs(dr), abs(dc))
            r, c = row[use] + dr, col[use] + dc
            inside = (c >= 0) & (c < cam.width) & (r >= 0) & (r < cam.height)
            cand_pix.append((r * cam.width + c)[inside])
            cand_z.append(zs[use][inside])
            cand_i.append(np.flatnonzero(use)[inside])
    pix, zc, idx = (np.concatenate(a) for a in (cand_pix, cand_z, cand_i))
    order = np.lexsort((zc, pix))  # by pixel, nearest first
    first = np.ones(len(order), bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    img = np.zeros((cam.height * cam.width, 3))
    covered = np.zeros(cam.height * cam.width, bool)
    img[pix[order][first]] = colours[idx[order][first]]
    covered[pix[order][first]] = True
    img, covered = img.reshape(cam.height, cam.width, 3), covered.reshape(cam.height, cam.width)
    surface = np.ones_like(covered) if positions is None else np.all(np.isfinite(positions), -1)
    holes = (surface & ~covered).astype(np.uint8)
    if holes.any() and covered.any():
        img = np.stack([_inpaint(img[..., ch], holes) for ch in range(3)], -1)
    img[~surface] = 0.0
    return img


def gi_defined(frame) -> np.ndarray:
    """(H, W) bool: the pixels where the ground truth's GI term is defined. Not where Cycles'
    depth finds no surface: the sky, and glass it sees through (the classroom's windows; 4% of
    its pixels), where no method has a point to warp, yet Cycles' GI pass holds the glass's
    diffuse light. Not where the Diffuse Color is 0 (metal, clear glass: 1.3% of the
    classroom's pixels): Cycles' light passes are divided by that colour and left 0 where it
    is 0, while a warp gives the light arriving there, which the viewer multiplies by 0."""
    return np.all(np.isfinite(frame["positions"]), -1) & np.any(frame["albedo"] > 0, -1)


def scores(gi, frame):
    """SSIM and PSNR of the GI term ``gi`` and of its composite against the ground truth's,
    where the GI term is defined (gi_defined): both sides' GI are 0 elsewhere, and the SSIM map
    and the squared error are averaged over the defined pixels alone. Before 23 December every
    pixel counted: the classroom's windows and chrome cost every method alike (the blended
    warp's walk GI 0.73 then, 0.82 now, on the same maps)."""
    defined = gi_defined(frame)
    keep = defined[..., None]
    gi, gt_gi = np.where(keep, gi, 0.0), np.where(keep, frame["gi"], 0.0)
    comp = frame["albedo"] * (frame["direct"] + gi)
    gt_comp = frame["albedo"] * (frame["direct"] + gt_gi)
    out = {}
    for name, a, b in (("gi", gi, gt_gi), ("composite", comp, gt_comp)):
        ta, tb = tonemap(a).astype(np.float64) / 255, tonemap(b).astype(np.float64) / 255
        _, ssim = structural_similarity(ta, tb, channel_axis=-1, data_range=1.0, win_size=7,
                                        full=True)
        ta, tb, ssim = ta[defined], tb[defined], ssim[defined]
        same = np.array_equal(ta, tb)  # nothing defined, or no difference
        out[f"ssim_{name}"] = 1.0 if same else float(ssim.mean())
        out[f"psnr_{name}"] = 100.0 if same else float(
            peak_signal_noise_ratio(tb, ta, data_range=1.0))
    return out


def main(argv=None) -> dict:
    """Every benchmark scene (no arguments, as run_all does) or the one given (see --help)."""
    global DEPTHS, GT_SAMPLES, REUSE_BAKES
    import argparse
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scene", action="append",
                   help=f"one of {', '.join(SCENES)} or a .blend file (repeatable; default all three)")
    p.add_argument("--bounds", help="for a .blend: the box object to take the octree's bounds from")
    p.add_argument("--out", type=Path, default=RESULTS, help="folder for the tables and plots")
    p.add_argument("--frames", type=int, default=FRAMES)
    p.add_argument("--depths", type=int, nargs="+", default=list(DEPTHS),
                   help="tree depths (a quick run: one)")
    p.add_argument("--gt-samples", type=int, default=GT_SAMPLES,
                   help="ground-truth samples (a quick run: fewer; the report says how many)")
    p.add_argument("--keep", action="store_true",
                   help="keep the other scenes of the report already in --out (rerun some only)")
    p.add_argument("--reuse-bakes", action="store_true", help=REUSE_BAKES_HELP)
    p.add_argument("--no-limits", action="store_true",
                   help="leave out what limits ours (its bakes at twice the face size and four "
                        "times the samples take most of a run)")
    args = p.parse_args([] if argv is None else argv)
    REUSE_BAKES = args.reuse_bakes
    DEPTHS, GT_SAMPLES = tuple(args.depths), args.gt_samples
    names = args.scene or list(SCENES)
    results = {}
    old = args.out / "warp_quality.json"
    if args.keep and old.is_file():
        import json
        results = {k: v for k, v in json.loads(old.read_text()).items()
                   if k not in map(scene_label, names)}
    for name in names:
        results[scene_label(name)] = run_scene(name, args.bounds, args.frames,
                                               limits_too=not args.no_limits)
        report(results, args.out)  # after each scene: a long run keeps what it has done
    return report(results, args.out)


def scene_label(name: str) -> str:
    return name if name in SCENES else Path(name).stem


def scene_setup(name: str, bounds: str | None):
    """(blend, bounds object or None, waypoints or None, store with scene.glb or None, title)."""
    if name == "demo":
        blend, store = demo_store()
        return blend, None, WAYPOINTS, store, "Demo apartment (its walk through three rooms)"
    if name == "courtyard":
        return scene_blend("courtyard"), None, None, None, "Courtyard (generated walk)"
    if name == "classroom":
        from bench_classroom import CREDIT, with_bounds_box
        blend = WORK / "classroom_box_0.blend"
        if not blend.is_file():
            with_bounds_box(blend)
        return blend, "RoomBounds", None, None, f"{CREDIT} (generated walk)"
    blend = Path(name)
    if not blend.is_file():
        raise SystemExit(f"no such scene: {name} (one of {', '.join(SCENES)} or a .blend file)")
    return blend, bounds, None, None, f"{blend.name} (its camera's path or a generated walk)"


def glb_store(label: str, blend: Path, bounds: str | None) -> Path:
    """A store holding the scene's scene.glb and lights (nothing baked), for the peer's page."""
    store = WORK / f"glb_{label}"
    if not (store / "store.sqlite").is_file():
        shutil.rmtree(store, ignore_errors=True)
        from helpers import run_farm
        run_farm("bake", blend, "--out", store, "--no-prebake", "--depth", "1",
                 *(("--bounds", bounds) if bounds else ()), check=True)
    return store


def walk_cameras(walk, frames: int):
    times = walk.frame_times(frames)
    cams = []
    for t in times:
        pos, fwd = walk.at(t)
        cams.append(warp.Camera(pos, warp.look_at_rotation(fwd), FOV, WIDTH, HEIGHT))
    return times, cams


#: Seconds ahead on the walk of the neighbour the viewer prefetches.
LOOKAHEAD = 0.5


@dataclasses.dataclass
class SceneWalk:
    """A benchmark scene opened in bpy, with its walk and the walk's cameras."""
    label: str
    blend: Path
    bounds: str | None
    store: Path | None  # a store with the scene's scene.glb, where one is at hand
    title: str
    lo: np.ndarray
    hi: np.ndarray
    walk: object  # walks.Walk
    times: list
    cams: list


def open_walk(name: str, bounds: str | None = None, frames: int = FRAMES) -> SceneWalk:
    """Open scene ``name`` (SCENES or a .blend) in bpy; its bounds, walk and ``frames`` cameras."""
    import bpy
    import walks
    from addon.blender import scene_query
    blend, bounds, waypoints, store, title = scene_setup(name, bounds)
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    scene = bpy.context.scene
    lo, hi = scene_query.scene_bounds(scene, bounds)
    walk = walks.scene_walk(scene, (lo, hi), waypoints)
    times, cams = walk_cameras(walk, frames)
    return SceneWalk(scene_label(name), blend, bounds, store, title, lo, hi, walk, times, cams)


def reopened_scene(blend: Path):
    """``blend`` opened again: a clean scene to bake (the ground truth's renders changed it)."""
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    return bpy.context.scene


def walk_nodes(tree: Octree, walk, times) -> set:
    """The nodes a walk's viewer meets at any latency benchmarked: the leaf paths it stands in
    and prefetches, and the cells its blended warp's batches name (their rings at the leaf
    level) with their ancestors."""
    needed = set()
    for t in times:
        for lat in (0, *LATENCIES_MS):
            for when in (t - lat / 1000, t - lat / 1000 + LOOKAHEAD):
                needed.update(tree.leaf_path(walk.at(max(when, 0))[0]))
    for t in times:
        for cell in batch_cells(tree, walk.at(t)[0]):
            needed.update(oct.path_keys(cell))
    return needed


def quality_work(label: str, depth: int) -> Path:
    """The work folder of a scene's bake at ``depth`` (bench_fallback reads it again)."""
    return WORK / (f"quality_d{depth}" if label == "demo" else f"quality_{label}_d{depth}")


def run_scene(name: str, bounds: str | None = None, frames: int = FRAMES,
              limits_too: bool = True) -> dict:
    w = open_walk(name, bounds, frames)
    label, blend, bounds, store, walk, times, cams = (w.label, w.blend, w.bounds, w.store,
                                                      w.walk, w.times, w.cams)
    import bpy
    frames_gt, gt_seconds = cached_ground_truth(label, blend, bpy.context.scene, cams, seed=0)
    # The ground truth's own noise: some of the frames with another seed, scored like a method.
    every = max(1, len(cams) // NOISE_FRAMES)
    again, _ = cached_ground_truth(label, blend, bpy.context.scene, cams[::every], seed=1)
    noise = [scores(b["gi"].astype(np.float64), a) for a, b in zip(frames_gt[::every], again)]
    scene = reopened_scene(blend)
    result = {"title": w.title, "frames": len(cams), "latencies_ms": LATENCIES_MS, "depths": {},
              "bake": {}, "walk": {"source": walk.source, "length_m": walk.length,
                                   "seconds": walk.duration,
                                   "points": np.round(walk.points, 3).tolist()},
              "bounds": [list(w.lo), list(w.hi)], "ground_truth_seconds": gt_seconds,
              "ground_truth_noise": {k: float(np.mean([r[k] for r in noise])) for k in noise[0]},
              "noise_frames": len(again)}
    worst = None
    for depth in DEPTHS:
        tree = Octree(w.lo, w.hi, depth)
        needed = walk_nodes(tree, walk, times)
        work = quality_work(label, depth)
        cubes, summary, seconds = bake_nodes(scene, tree, needed, work, bounds)
        result["bake"][depth] = {"nodes": len(needed), "baked": summary.baked,
                                 "skipped": summary.skipped, "seconds": seconds}
        per = {}
        for lat in (*LATENCIES_MS, 0):
            rows = {m: [] for m in METHODS}
            for i, (t, cam, frame) in enumerate(zip(times, cams, frames_gt)):
                then = max(t - lat / 1000, 0)
                refs = viewer_references(tree, cubes, cam, walk.at(then)[0],
                                         walk.at(then + LOOKAHEAD)[0])
                if refs is None:
                    continue
                served, ranked, parent = refs
                positions = frame["positions"]
                results = {
                    "copy": copy_lookup(served, cam, positions),
                    "3D image warping": forward_splat(served, cam, positions),
                    "texture warp, 1 ref": warp.warp(positions, [served], fill=False)[0],
                    "texture warp, 3 refs + fill": warp.warp(positions, ranked, fill=True,
                                                             fallback=parent)[0],
                    "blended warp": blended(tree, cubes, walk.at(then)[0], frame, ranked, parent),
                }
                for m, gi in results.items():
                    rows[m].append(scores(np.asarray(gi, np.float64), frame))
                if depth == max(DEPTHS) and lat == LATENCIES_MS[0]:
                    ours = rows[METHODS[-1]][-1]["ssim_gi"]
                    if worst is None or ours < worst[0]:
                        worst = (ours, i, {m: np.asarray(g, np.float64) for m, g in results.items()})
            per["leaf ready" if lat == 0 else str(lat)] = {
                m: {k: float(np.mean([r[k] for r in v])) for k in v[0]} for m, v in rows.items() if v}
        result["depths"][depth] = per
        result["bake"][depth]["bytes"] = summary.baked * 6 * BAKE.resolution ** 2 * MAP_TEXEL_BYTES
        print(f"{label} depth {depth}: {len(needed)} nodes baked in {seconds:.0f}s", flush=True)
    if worst is not None:
        result["worst"] = {"frame": worst[1], "ssim_gi": worst[0]}
        result["_worst_images"] = (frames_gt[worst[1]], worst[2])
    if store is None:
        store = glb_store(label, blend, bounds)
    result["probe_grid"] = probe_grid_scores(store, cams, frames_gt,
                                           grid_spacings(w.lo, w.hi, glb_triangles(store)))
    if limits_too:
        result["limits"] = limits(label, scene, Octree(w.lo, w.hi, LIMITS_DEPTH), walk, times,
                                  cams, frames_gt, bounds)
    return result


#: The depth at which "what limits it" is measured (maps baked again finer and cleaner).
LIMITS_DEPTH = 3


def limits(label, scene, tree, walk, times, cams, frames, bounds) -> dict:
    """What limits ours (3 refs + fill, leaf ready) at LIMITS_DEPTH: the same nodes baked at
    twice the face resolution and at four times the samples, and the holes (pixels that no
    reference sees, filled or from the parent) given the ground truth's GI."""
    needed = set()
    for t in times:
        for when in (t, t + 0.5):
            needed.update(tree.leaf_path(walk.at(when)[0]))
    variants = {"as benchmarked": BAKE,
                f"{2 * BAKE.resolution} px faces": dataclasses.replace(
                    BAKE, resolution=2 * BAKE.resolution),
                f"{4 * BAKE.samples} samples": dataclasses.replace(BAKE, samples=4 * BAKE.samples)}
    out = {}
    for n, (name, settings) in enumerate(variants.items()):
        cubes, _, seconds = bake_nodes(scene, tree, needed, WORK / f"limits_{label}_{n}", bounds,
                                       settings)
        rows, oracle, holes = [], [], []
        for i, (cam, frame) in enumerate(zip(cams, frames)):
            refs = viewer_references(tree, cubes, cam, cam.position,
                                     walk.at(times[i] + 0.5)[0])
            if refs is None:
                continue
            _, ranked, parent = refs
            gi, used = warp.warp(frame["positions"], ranked, fill=True, fallback=parent)
            gi = np.asarray(gi, np.float64)
            rows.append(scores(gi, frame))
            if name == "as benchmarked":
                filled = used >= warp.FILLED
                holes.append(float(filled.sum() / max((used != warp.BACKGROUND).sum(), 1)))
                oracle.append(scores(np.where(filled[..., None], frame["gi"], gi), frame))
        out[name] = {"nodes": len(needed), "seconds": seconds,
                     **{k: float(np.mean([r[k] for r in rows])) for k in rows[0]}}
        if oracle:
            out["holes given the ground truth"] = {
                "hole_share": float(np.mean(holes)),
                **{k: float(np.mean([r[k] for r in oracle])) for k in oracle[0]}}
    return out


def grid_spacings(lo, hi, triangles: int) -> tuple[float, float]:
    """GRID_SPACINGS where those bake here, else the densest LightProbeGrid that does (at most
    PROBE_LIMIT probes, and at most GRID_WORK probes x triangles: every probe renders the whole
    scene, and on SwiftShader the classroom's 143k triangles take 0.12 s a probe at 1500
    probes, measured), to 0.05 m, and one twice as coarse."""
    size = np.asarray(hi, np.float64) - np.asarray(lo, np.float64)
    limit = min(PROBE_LIMIT, GRID_WORK // max(triangles, 1))

    def probes(s):
        return int(np.prod(np.maximum(1, np.round(size / s))))

    if probes(min(GRID_SPACINGS)) <= limit:
        return GRID_SPACINGS
    dense = math.ceil((np.prod(size) / limit) ** (1 / 3) / 0.05) * 0.05
    while probes(dense) > limit:
        dense += 0.05
    return (round(2 * dense, 2), round(dense, 2))


def glb_triangles(store: Path) -> int:
    import trimesh
    return int(sum(len(g.faces) for g in trimesh.load(store / "scene.glb").geometry.values()))


def cached_ground_truth(label, blend, scene, cams, seed):
    """render_ground_truth, kept under WORK keyed by the file, the cameras and the settings
    (a classroom frame takes half a minute): (frames, seconds the render took)."""
    import hashlib
    import pickle
    key = hashlib.sha256(repr((Path(blend).stat().st_mtime_ns, GT_SAMPLES, seed,
                               [(np.round(c.position, 6).tolist(), np.round(c.rotation, 6).tolist(),
                                 c.fov_x, c.width, c.height) for c in cams])).encode()).hexdigest()
    path = WORK / f"gt_{label}_{key[:16]}.pickle"
    if path.is_file():
        kept = pickle.loads(path.read_bytes())
        return (kept, None) if isinstance(kept, list) else (kept["frames"], kept["seconds"])
    t0 = time.perf_counter()
    frames = render_ground_truth(scene, cams, seed)
    seconds = time.perf_counter() - t0
    path.write_bytes(pickle.dumps({"frames": frames, "seconds": seconds}))
    return frames, seconds


def probe_grid_scores(store, cams, frames, spacings) -> dict:
    """three.js's LightProbeGrid on the same scene.glb and lights, baked in headless Chromium,
    scored at the walk's cameras like the other methods (its GI does not depend on latency: it
    is baked once for the light state)."""
    from probe_grid import probe_grid_pages
    out = {}
    with probe_grid_pages(store, WIDTH, HEIGHT) as open_grid:
        for spacing in spacings:
            grid = open_grid(spacing, bounces=1)
            rows = [scores(grid.gi(cam, frame["albedo"]), frame) for cam, frame in zip(cams, frames)]
            out[spacing] = {**grid.info, **{k: float(np.mean([r[k] for r in rows])) for k in rows[0]}}
    return out


def viewer_references(tree, cubes, cam, here, ahead):
    """The references the viewer warps with, from the baked ``cubes`` (key -> RefCube): the
    deepest on the path at ``here`` (served), its parent, and the deepest on the path at
    ``ahead`` (the prefetched neighbour), ranked by equation 3. Returns (served, ranked refs,
    parent or None), or None when nothing on the path is baked."""
    path = [k for k in tree.leaf_path(here) if k in cubes]
    if not path:
        return None
    served = cubes[path[-1]]
    parent = cubes[path[-2]] if len(path) > 1 else None
    ahead_path = [k for k in tree.leaf_path(ahead) if k in cubes]
    nxt = cubes[ahead_path[-1]] if ahead_path else None
    candidates = [served] + ([nxt] if nxt is not None and nxt is not served else [])
    candidates += [parent] if parent is not None else []
    order = warp_order(cam, candidates, tree.node_diagonal(path[-1]))
    return served, [candidates[i] for i in order], parent


def batch_cells(tree, position) -> list[int]:
    """The cells a viewer at ``position`` asks the farm for (neighbourhood.around at the leaf
    level: the camera's served level once its leaf is in)."""
    from addon.core import neighbourhood
    return [int(k) for ring in neighbourhood.around(tree, position, tree.depth) for k in ring]


def blended(tree, cubes, position, frame, ranked, parent):
    """The blended warp of ``frame`` with the nodes a batch at ``position`` brought (the cells'
    serving nodes and their ancestors among ``cubes``), the paper's references as fallback."""
    from addon.core import blend
    return blend.blended_warp(frame["positions"], frame.get("normals"),
                              batch_cubes(tree, cubes, position), refs=ranked,
                              fallback=parent)[0]


def batch_cubes(tree, cubes, position) -> dict:
    """Of ``cubes``, those a batch at ``position`` brings: its cells' nodes and their ancestors."""
    have = set()
    for cell in batch_cells(tree, position):
        have.update(k for k in oct.path_keys(cell) if k in cubes)
    return {k: cubes[k] for k in have}


def warp_order(cam, candidates, diagonal):
    from addon.core.similarity import rank_references
    return rank_references(cam.position, cam.forward, [c.centre for c in candidates], diagonal)


#: What ours (the blended warp) is held against: the baselines a user would otherwise run (the
#: single-node texture warps are ours, shown beside it).
BASELINES = ("copy", "3D image warping")
#: Issue 15's targets for ours at 4 updates/s: GI SSIM per scene, composite (issue 26 asks the
#: classroom for 0.80).
TARGET_GI = {"demo": 0.95, "classroom": 0.80}
TARGET_COMPOSITE = 0.95


def report(results: dict, out: Path = RESULTS) -> dict:
    """results/warp_quality.md: a summary over the scenes, then each scene's tables."""
    ours = METHODS[-1]
    lines = ["# Warping quality against latency (paper section 5.5)", "",
             f"Walks at {SPEED_NOTE}, {FRAMES} frames of {WIDTH} x {HEIGHT}. Ground truth: Cycles "
             f"at {GT_SAMPLES} samples, no adaptive stopping, GI denoised; the GI term is what "
             "our maps hold (Diffuse Indirect, plus the world's and emitters' direct light where "
             "a scene has them). Node maps "
             f"{BAKE.resolution} px, {BAKE.samples} samples, denoised. SSIM of the GI term "
             "(and of the composite albedo x (direct + GI)), Reinhard-tone-mapped, over the "
             "pixels where the GI term is defined: a surface Cycles' depth finds, with a "
             "diffuse colour (since 23 December; before, every pixel counted, and the "
             "classroom's windows, seen through, and its chrome cost every method alike); "
             "updates per second = 1000 / latency. Run one scene: `tests/bench/run_all.py warp_quality "
             "--scene FILE.blend [--bounds BOX] --out DIR`.", "",
             "## Summary: at 4 updates/s (250 ms), deepest tree", ""]
    rows = []
    for label, r in results.items():
        depth = max(r["depths"])
        m = r["depths"][depth]["250"]
        base = max(BASELINES, key=lambda x: m[x]["ssim_gi"])
        grid = max(r["probe_grid"].values(), key=lambda g: g["ssim_gi"])
        target = TARGET_GI.get(label)
        ahead = all(r["depths"][d][lat][ours]["ssim_gi"] > max(
            [r["depths"][d][lat][x]["ssim_gi"] for x in BASELINES] + [grid["ssim_gi"]])
            for d in r["depths"] for lat in r["depths"][d])
        met = (target is None or m[ours]["ssim_gi"] >= target) and \
            m[ours]["ssim_composite"] >= TARGET_COMPOSITE and ahead
        rows.append([label, depth, f"{m[ours]['ssim_gi']:.3f} ({m[ours]['ssim_composite']:.3f})",
                     f"{base}: {m[base]['ssim_gi']:.3f}", f"{grid['ssim_gi']:.3f}",
                     f"{r['ground_truth_noise']['ssim_gi']:.4f}",
                     "-" if target is None else f"{target:.2f}",
                     "yes" if ahead else "no", "met" if met else "missed"])
    lines += table(["scene", "depth", "ours GI (composite)", "best baseline GI",
                    "LightProbeGrid GI (best spacing)", "ground truth's own noise",
                    "GI target", "ours ahead everywhere", "targets"], rows) + [""]
    lines += [f"Targets (issue 15): ours >= the scene's GI target, composite >= "
              f"{TARGET_COMPOSITE}, and ahead of every baseline and the LightProbeGrid at every "
              "latency and depth.", ""]
    out.mkdir(parents=True, exist_ok=True)
    clean = {}
    for label, r in results.items():
        lines += scene_section(label, r, out)
        clean[label] = {k: v for k, v in r.items() if not k.startswith("_")}
    write("warp_quality", clean, lines, out)
    return clean


SPEED_NOTE = "1.2 m/s (walks.SPEED)"


def scene_section(label: str, r: dict, out: Path) -> list[str]:
    w = r["walk"]
    noise = r["ground_truth_noise"]
    gt_time = (f"{r['ground_truth_seconds']:.0f} s" if r.get("ground_truth_seconds")
               else "from the cache of an earlier run")
    lines = [f"## {r['title']}", "",
             f"Walk: {w['source']}, {w['length_m']:.1f} m in {w['seconds']:.1f} s; bounds "
             f"{np.round(r['bounds'][0], 2).tolist()} to {np.round(r['bounds'][1], 2).tolist()}. "
             f"Ground truth {gt_time}; its own noise ({r['noise_frames']} "
             f"frames again with another seed): SSIM {noise['ssim_gi']:.4f} GI "
             f"({noise['ssim_composite']:.4f} composite): differences below 1 - that are noise.",
             ""]
    for depth, per in r["depths"].items():
        header = ["latency", "updates/s", *METHODS]
        rows = []
        for lat, methods in per.items():
            ups = "leaf ready" if lat == "leaf ready" else f"{1000 / int(lat):.0f}"
            rows.append([f"{lat} ms" if lat != "leaf ready" else "0", ups] +
                        [f"{methods[m]['ssim_gi']:.3f} ({methods[m]['ssim_composite']:.3f})"
                         for m in METHODS])
        b = r["bake"][depth]
        lines += [f"### Depth {depth} ({b['baked']} nodes baked, {b['skipped']} skipped, "
                  f"{b['seconds']:.0f} s; maps {b['bytes'] / 1e6:.1f} MB as rgbe8 texels)", "",
                  *table(header, rows), ""]
    grid_rows = [[f"{sp} m", g["probes"], f"{g['bytes'] / 1e6:.2f} MB", f"{g['seconds']:.1f} s",
                  f"{g['ssim_gi']:.3f} ({g['ssim_composite']:.3f})",
                  f"{g['psnr_gi']:.1f}"] for sp, g in r["probe_grid"].items()]
    lines += ["### three.js LightProbeGrid, the peer", "",
              "`LightProbeGridWebGL` (three 0.187: L2 SH irradiance probes, trilinear), baked in "
              "headless Chromium (SwiftShader) on the same scene.glb with the same lights and the "
              "world's sky (viewer/probe_grid.html), one bounce, 8 px capture cubes; its GI is "
              "the frame with the grid less the frame without, over Cycles' Diffuse Color of the "
              f"view. Baked once for the light state, so the same at every latency. At most "
              f"{PROBE_LIMIT} probes bake here, and its bake time grows with probes x triangles "
              f"(capped at {GRID_WORK:.1e}): the spacing follows from those and the bounds.", "",
              *table(["probe spacing", "probes", "texture memory", "bake", "SSIM GI (composite)",
                      "PSNR GI"], grid_rows), ""]
    lim = r.get("limits")
    if lim:
        base = lim["as benchmarked"]
        rows = [[k, f"{v['ssim_gi']:.3f} ({v['ssim_composite']:.3f})",
                 f"{v['ssim_gi'] - base['ssim_gi']:+.3f}",
                 f"{v['hole_share']:.1%} of pixels" if "hole_share" in v else
                 f"{v['nodes']} nodes, {v['seconds']:.0f} s"] for k, v in lim.items()]
        lines += [f"### What limits ours (3 refs + fill, leaf ready, depth {LIMITS_DEPTH})", "",
                  "The same nodes baked again with twice the face resolution, and with four "
                  "times the samples; and the pixels no reference sees (hole fill and the "
                  "parent's fallback) given the ground truth's GI.", "",
                  *table(["maps", "SSIM GI (composite)", "change", "cost"], rows), ""]
    deepest = max(r["depths"])

    def draw(ax):
        per = r["depths"][deepest]
        lats = [x for x in per if x != "leaf ready"]
        for m in METHODS:
            ax.plot([1000 / int(x) for x in lats], [per[x][m]["ssim_gi"] for x in lats],
                    marker="o", label=m)
        for sp, g in r["probe_grid"].items():
            ax.axhline(g["ssim_gi"], ls="--", lw=0.8, color="grey")
            ax.annotate(f"LightProbeGrid {sp} m", (1000 / int(lats[-1]), g["ssim_gi"]), fontsize=7,
                        ha="right", va="bottom")
        ax.set_xlabel("GI updates per second (1000 / latency)")
        ax.set_ylabel("SSIM of the GI term")
        ax.set_title(f"{label}: warping quality against latency, depth {deepest}")
        ax.legend(fontsize=8)

    png = plot(f"warp_quality_{label}", draw, out)
    lines += [f"![{label}: SSIM against updates per second]({png})", ""]
    if "worst" in r:
        pic = (worst_frame_picture(label, r, out) if "_worst_images" in r
               else f"warp_quality_{label}_worst.png")
        lines += [f"Worst frame of ours (frame {r['worst']['frame']}, depth {deepest}, 250 ms: "
                  f"GI SSIM {r['worst']['ssim_gi']:.3f}); left to right Cycles' GI term, ours, "
                  f"3D image warping, copy:", "", f"![worst frame]({pic})", ""]
    return lines


def worst_frame_picture(label: str, r: dict, out: Path) -> str:
    import cv2
    frame, images = r["_worst_images"]
    row = [tonemap(frame["gi"])] + [tonemap(images[m]) for m in
                                    (METHODS[-1], "3D image warping", "copy")]
    pic = np.concatenate(row, axis=1)[..., ::-1]
    pic = cv2.resize(pic, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    name = f"warp_quality_{label}_worst.png"
    cv2.imwrite(str(out / name), pic)
    return name


if __name__ == "__main__":
    main()
