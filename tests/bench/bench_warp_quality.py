"""Warping quality against GI latency (the paper's section 5.5, figure 12).

A walk at 1.2 m/s through the demo apartment (living room, through the doorway, into the
bedroom). Ground truth: Cycles renders at each path camera (Diffuse Indirect, denoised, plus
Diffuse Direct and Diffuse Color for the composite). GI available at time t: the maps of the
leaf the camera was in at t - latency (what the farm would have delivered), for latencies of
250, 125, 80, 50 and 40 ms and tree depths 2 to 4; "leaf ready" uses the leaf of the camera
itself. Methods side by side on the same maps:

- copy: the cube looked up along the view ray, without parallax (the paper's baseline);
- 3D image warping: the reference texels forward-splatted into the view with a z-buffer, each
  splat as wide as the texel's footprint, holes inpainted by OpenCV (the classic method, done
  fairly: the paper's "traditional" baseline);
- texture warp, 1 ref: our depth-tested warp with the served node only, no hole fill;
- texture warp, 3 refs + fill: served node, its parent and the next node on the walk, ranked by
  equation 3, hole fill and the parent as fallback (what the viewer does);
- three.js LightProbeGrid, the peer a web developer would pick today (its own table).

SSIM and PSNR on Reinhard-tone-mapped images, of the GI term and of the composite
albedo x (direct + GI).
"""

from __future__ import annotations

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

from common import WORK, demo_store, plot, table, write

WAYPOINTS = np.array([(1.5, 3.2, 1.6), (3.5, 1.5, 1.6), (4.6, 1.25, 1.6), (6.2, 1.25, 1.6)])
SPEED = 1.2            # m/s
FRAMES = 12
LATENCIES_MS = (250, 125, 80, 50, 40)
DEPTHS = (2, 3, 4)
WIDTH, HEIGHT, FOV = 128, 72, math.radians(75)
GT_SAMPLES = 1024  # no adaptive stopping: every pixel gets them all
BAKE = BakeSettings(resolution=48, samples=64, noise_threshold=0.02, max_bounces=4, denoise=True)
METHODS = ("copy", "3D image warping", "texture warp, 1 ref", "texture warp, 3 refs + fill")
#: three.js LightProbeGrid spacings (metres). Our depth-3 maps take 2.2 MB, a 0.15 m grid as
#: much, but LightProbeGridWebGL bakes at most MAX_TEXTURE_SIZE probes (8192 on SwiftShader,
#: 16384 on most GPUs): 0.3 m (5040 probes) is the densest that bakes here.
GRID_SPACINGS = (0.5, 0.3)
#: Bytes a texel of our maps takes in rgbe8 before PNG compression (GI, exponent, depth).
MAP_TEXEL_BYTES = 9


def walk():
    """Times and camera positions/forwards along the waypoints at walking speed."""
    seg = np.linalg.norm(np.diff(WAYPOINTS, axis=0), axis=1)
    total = seg.sum() / SPEED
    times = np.linspace(0.0, total, FRAMES)

    def at(t):
        s = np.clip(t, 0, total) * SPEED
        i = min(np.searchsorted(np.cumsum(seg), s), len(seg) - 1)
        s0 = np.concatenate([[0], np.cumsum(seg)])[i]
        u = (s - s0) / seg[i]
        return WAYPOINTS[i] + u * (WAYPOINTS[i + 1] - WAYPOINTS[i]), WAYPOINTS[i + 1] - WAYPOINTS[i]

    return times, at


def render_ground_truth(scene, cams, seed: int = 0):
    """Denoised Diffuse Indirect, Diffuse Direct, Diffuse Color and world positions per camera
    (all of one size and field of view, the first's; Cycles' ``seed``: two seeds measure the
    ground truth's own noise)."""
    import bpy
    import OpenEXR
    from mathutils import Matrix
    from addon.blender import render
    vl = bpy.context.view_layer
    for attr in ("use_pass_diffuse_indirect", "use_pass_diffuse_direct", "use_pass_diffuse_color",
                 "use_pass_z", "use_pass_normal"):
        setattr(vl, attr, True)
    r = scene.render
    r.engine, scene.cycles.device = "CYCLES", "CPU"
    r.resolution_x, r.resolution_y, r.resolution_percentage = cams[0].width, cams[0].height, 100
    scene.cycles.samples, scene.cycles.use_denoising = GT_SAMPLES, False
    scene.cycles.use_adaptive_sampling, scene.cycles.max_bounces = False, 8
    scene.cycles.seed = seed
    im = r.image_settings
    im.media_type, im.file_format, im.color_depth = "MULTI_LAYER_IMAGE", "OPEN_EXR_MULTILAYER", "32"
    scene.compositing_node_group = render._denoise_tree(scene, vl)
    data = bpy.data.cameras.new("gt")
    data.sensor_fit, data.angle, data.clip_start = "HORIZONTAL", cams[0].fov_x, 0.01
    obj = bpy.data.objects.new("gt", data)
    scene.collection.objects.link(obj)
    scene.camera = obj
    out = Path(WORK) / "gt.exr"
    r.filepath = str(out)
    frames = []
    for cam in cams:
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = cam.rotation, cam.position
        obj.matrix_world = Matrix(m.tolist())
        bpy.ops.render.render(write_still=True)
        ch = {}
        for part in OpenEXR.File(str(out), separate_channels=True).parts:
            ch.update({k: v.pixels for k, v in part.channels.items()})
        get = lambda name: np.stack([ch[f"{vl.name}.{name}.{c}"] for c in "RGB"], -1)
        depth = ch[f"{vl.name}.Depth.Z"].astype(np.float64)
        depth[depth >= 1e9] = np.inf
        frames.append({"gi": np.stack([ch[f"Composite.Combined.{c}"] for c in "RGB"], -1),
                       "direct": get("Diffuse Direct"), "albedo": get("Diffuse Color"),
                       "positions": cam.positions_from_depth(depth)})
    return frames


def bake_nodes(scene, tree: Octree, keys, root: Path):
    from addon.blender import lights, runner
    shutil.rmtree(root, ignore_errors=True)
    with Store.create(root, "demo", tree, BAKE.resolution) as store:
        light = store.put_light_state(lights.dynamic_light_state(scene))
        t0 = time.perf_counter()
        summary = runner.bake(scene, store, sorted(keys, key=lambda k: (oct.key_level(k), k)), BAKE,
                            light)
        seconds = time.perf_counter() - t0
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


def scores(gi, frame):
    gt_gi = frame["gi"]
    comp = frame["albedo"] * (frame["direct"] + gi)
    gt_comp = frame["albedo"] * (frame["direct"] + gt_gi)
    out = {}
    for name, a, b in (("gi", gi, gt_gi), ("composite", comp, gt_comp)):
        ta, tb = tonemap(a).astype(np.float64) / 255, tonemap(b).astype(np.float64) / 255
        out[f"ssim_{name}"] = structural_similarity(ta, tb, channel_axis=-1, data_range=1.0,
                                                    win_size=7)
        mse = np.mean((ta - tb) ** 2)
        out[f"psnr_{name}"] = 100.0 if mse == 0 else peak_signal_noise_ratio(tb, ta, data_range=1.0)
    return out


def main() -> dict:
    import bpy
    blend, _ = demo_store()
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    scene = bpy.context.scene
    from addon.blender import scene_query
    lo, hi = scene_query.scene_bounds(scene)
    times, at = walk()
    cams = []
    for t in times:
        p, fwd = at(t)
        cams.append(warp.Camera(p, warp.look_at_rotation(fwd), FOV, WIDTH, HEIGHT))
    t0 = time.perf_counter()
    frames = render_ground_truth(scene, cams)
    gt_seconds = time.perf_counter() - t0
    # The ground truth's own noise: the same frames with another seed, scored like a method.
    again = render_ground_truth(scene, cams, seed=1)
    noise = [scores(b["gi"].astype(np.float64), a) for a, b in zip(frames, again)]
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)  # a clean scene to bake
    scene = bpy.context.scene
    result = {"frames": FRAMES, "latencies_ms": LATENCIES_MS, "depths": {}, "bake": {},
              "ground_truth_seconds": gt_seconds,
              "ground_truth_noise": {k: float(np.mean([r[k] for r in noise])) for k in noise[0]}}
    for depth in DEPTHS:
        tree = Octree(lo, hi, depth)
        lookahead = 0.5  # seconds: the neighbour the viewer prefetches
        needed = set()
        for t in times:
            for lat in (0, *LATENCIES_MS):
                for when in (t - lat / 1000, t - lat / 1000 + lookahead):
                    needed.update(tree.leaf_path(at(max(when, 0))[0]))
        cubes, summary, seconds = bake_nodes(scene, tree, needed, WORK / f"quality_d{depth}")
        result["bake"][depth] = {"nodes": len(needed), "baked": summary.baked,
                                 "skipped": summary.skipped, "seconds": seconds}
        per = {}
        for lat in (*LATENCIES_MS, 0):
            rows = {m: [] for m in METHODS}
            for t, cam, frame in zip(times, cams, frames):
                then = max(t - lat / 1000, 0)
                refs = viewer_references(tree, cubes, cam, at(then)[0], at(then + lookahead)[0])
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
                }
                for m, gi in results.items():
                    rows[m].append(scores(np.asarray(gi, np.float64), frame))
            per["leaf ready" if lat == 0 else str(lat)] = {
                m: {k: float(np.mean([r[k] for r in v])) for k in v[0]} for m, v in rows.items() if v}
        result["depths"][depth] = per
        result["bake"][depth]["bytes"] = summary.baked * 6 * BAKE.resolution ** 2 * MAP_TEXEL_BYTES
        print(f"depth {depth}: {len(needed)} nodes baked in {seconds:.0f}s", flush=True)
    result["probe_grid"] = probe_grid_scores(cams, frames)
    return report(result)


def probe_grid_scores(cams, frames) -> dict:
    """three.js's LightProbeGrid on the same scene.glb and lights, baked in headless Chromium,
    scored at the walk's cameras like the other methods (its GI does not depend on latency: it
    is baked once for the light state)."""
    from probe_grid import probe_grid_pages
    _, store = demo_store()
    out = {}
    with probe_grid_pages(store, WIDTH, HEIGHT) as open_grid:
        for spacing in GRID_SPACINGS:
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


def warp_order(cam, candidates, diagonal):
    from addon.core.similarity import rank_references
    return rank_references(cam.position, cam.forward, [c.centre for c in candidates], diagonal)


def report(result) -> dict:
    lines = ["# Warping quality against latency (paper section 5.5)", "",
             f"Demo apartment, a {FRAMES}-frame walk at {SPEED} m/s, {WIDTH} x {HEIGHT} views. "
             f"Ground truth: Cycles at {GT_SAMPLES} samples (GI denoised). Node maps "
             f"{BAKE.resolution} px, {BAKE.samples} samples, denoised. SSIM of the GI term "
             "(and of the composite albedo x (direct + GI)); updates per second = 1000 / latency.", "",
             "The ground truth's own noise: the same frames rendered with another seed score "
             f"SSIM {result['ground_truth_noise']['ssim_gi']:.4f} on the GI term "
             f"({result['ground_truth_noise']['ssim_composite']:.4f} composite) against it: "
             "differences between methods smaller than 1 - that are noise.", ""]
    for depth, per in result["depths"].items():
        header = ["latency", "updates/s", *METHODS]
        rows = []
        for lat, methods in per.items():
            ups = "leaf ready" if lat == "leaf ready" else f"{1000 / int(lat):.0f}"
            rows.append([f"{lat} ms" if lat != "leaf ready" else "0", ups] +
                        [f"{methods[m]['ssim_gi']:.3f} ({methods[m]['ssim_composite']:.3f})"
                         for m in METHODS])
        b = result["bake"][depth]
        lines += [f"## Depth {depth} ({b['baked']} nodes baked, {b['skipped']} skipped, "
                  f"{b['seconds']:.0f} s; maps {b['bytes'] / 1e6:.1f} MB as rgbe8 texels)", "",
                  *table(header, rows), ""]
    grid_rows = [[f"{sp} m", g["probes"], f"{g['bytes'] / 1e6:.2f} MB", f"{g['seconds']:.1f} s",
                  f"{g['ssim_gi']:.3f} ({g['ssim_composite']:.3f})"]
                 for sp, g in result["probe_grid"].items()]
    lines += ["## three.js LightProbeGrid, the peer", "",
              "`LightProbeGridWebGL` (three 0.187: L2 SH irradiance probes, trilinear), baked in "
              "headless Chromium (SwiftShader) on the same scene.glb with the same lights "
              "(viewer/probe_grid.html), one bounce, 8 px capture cubes; its GI is the frame with "
              "the grid less the frame without, over Cycles' Diffuse Color of the view. Baked "
              "once for the light state, so the same at every latency.", "",
              *table(["probe spacing", "probes", "texture memory", "bake", "SSIM GI (composite)"],
                     grid_rows), ""]

    def draw(ax):
        per = result["depths"][3]
        lats = [l for l in per if l != "leaf ready"]
        for m in METHODS:
            ax.plot([1000 / int(l) for l in lats], [per[l][m]["ssim_gi"] for l in lats],
                    marker="o", label=m)
        ax.set_xlabel("GI updates per second (1000 / latency)")
        ax.set_ylabel("SSIM of the GI term")
        ax.set_title("Warping quality against latency, depth 3")
        ax.legend(fontsize=8)

    png = plot("warp_quality", draw)
    lines += [f"![SSIM against updates per second]({png})"]
    write("warp_quality", result, lines)
    return result


if __name__ == "__main__":
    main()
