"""Light leaks through a thin wall (issue 15, item 4).

Two closed rooms (4.6 and 3.4 m long, 4 x 3 m) share a 10 cm wall (`python -m farm scene two_rooms`): one lit by
an area lamp, the other with no light, so Cycles' GI there is 0 and whatever a method shows
there leaked through the wall. The wall is off the octree's cell boundaries, so a cell of depth 3
straddles it with its probe on the lit side (what the paper's regular tree does to any thin
wall). Views from inside each room (four directions, 128 x 72; in the dark room from its middle
and from 25 cm off the wall);
Cycles' denoised Diffuse Indirect at those views (bench_warp_quality's GT_SAMPLES) is the ground truth (the dark room's own value
is its noise floor). Each method gets the maps the viewer would use at that camera (the
deepest baked node on its path, its parent, ranked by equation 3) for tree depths 2 and 3.
Leak = mean GI luminance over the dark room's views / the same over the lit room's views in
Cycles. Target for our warp: at most 1%.

three.js's LightProbeGrid (`LightProbeGridWebGL`, three 0.187: L2 SH irradiance probes baked
in the browser, trilinear between them) is the peer: baked in headless Chromium (SwiftShader) on
the farm's scene.glb with the manifest's lights (viewer/probe_grid.html), at probe spacings of
0.5 and 1 m, one bounce, 8 px capture cubes; its GI is the frame with the grid less the frame
without, over the albedo (0.8), at the same cameras.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from addon.core import octree as oct
from addon.core import warp
from addon.core.octree import Octree

from common import RESULTS, WORK, table, write
from bench_warp_quality import (bake_nodes, batch_cells, blended, copy_lookup, forward_splat,
                                render_ground_truth, viewer_references)
import bench_warp_quality as quality

DEPTHS = (2, 3)
WIDTH, HEIGHT, FOV = 128, 72, math.radians(90)
METHODS = ("copy", "3D image warping", "texture warp, 3 refs + fill", "blended warp")
#: Ours, held to the target: the viewer's blended warp and the single-node warp it falls back on.
OURS = ("texture warp, 3 refs + fill", "blended warp")
GRID_SPACINGS = (0.5, 1.0)  # metres between LightProbeGrid probes
ALBEDO = 0.8  # the two rooms' one material
TARGET = 0.01


def views():
    """Four directions from three places: the lit room's middle, the dark room's middle, and
    the dark room 25 cm from the wall (in the depth-3 cell whose probe is in the lit room)."""
    out = []
    for room, x in (("lit", -2.6), ("dark", 2.6), ("dark", 0.9)):
        for fwd in ((-1, 0, 0), (1, 0, 0), (0, 1, 0), (0, -1, 0.3)):
            cam = warp.Camera(np.array([x, 2.0, 1.5]), warp.look_at_rotation(np.array(fwd, float)),
                              FOV, WIDTH, HEIGHT)
            out.append((room, cam))
    return out


def luminance(gi, q=None) -> float:
    """Mean luminance of a GI image, or its ``q``-th percentile."""
    lum = np.nan_to_num(np.asarray(gi, np.float64)) @ [0.2126, 0.7152, 0.0722]
    return float(lum.mean() if q is None else np.percentile(lum, q))


def main(argv=None) -> dict:
    import argparse
    import bpy
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--reuse-bakes", action="store_true", help=quality.REUSE_BAKES_HELP)
    quality.REUSE_BAKES = p.parse_args([] if argv is None else argv).reuse_bakes
    from addon.blender import scene_query, scenes
    WORK.mkdir(parents=True, exist_ok=True)
    blend = scenes.build_and_save("two_rooms", WORK / "two_rooms.blend")
    scene = bpy.context.scene
    lo, hi = scene_query.scene_bounds(scene)
    rooms_and_cams = views()
    cams = [c for _, c in rooms_and_cams]
    frames = render_ground_truth(scene, cams)
    lit_cycles = np.mean([luminance(f["gi"]) for (room, _), f in zip(rooms_and_cams, frames)
                          if room == "lit"])
    dark_cycles = np.mean([luminance(f["gi"]) for (room, _), f in zip(rooms_and_cams, frames)
                           if room == "dark"])
    result = {"lit_cycles": lit_cycles, "dark_cycles": dark_cycles, "depths": {}}
    pictures = []
    for depth in DEPTHS:
        bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
        scene = bpy.context.scene
        tree = Octree(lo, hi, depth)
        needed = set()
        for cam in cams:
            needed.update(tree.leaf_path(cam.position))
            for cell in batch_cells(tree, cam.position):  # the blended warp's batch
                needed.update(oct.path_keys(cell))
        cubes, summary, seconds = bake_nodes(scene, tree, needed, WORK / f"leak_d{depth}")
        dark = {m: [] for m in METHODS}
        peak = {m: [] for m in METHODS}
        lit = {m: [] for m in METHODS}
        row = []
        for (room, cam), frame in zip(rooms_and_cams, frames):
            served, ranked, parent = viewer_references(tree, cubes, cam, cam.position, cam.position)
            positions = frame["positions"]
            gi = {"copy": copy_lookup(served, cam, positions),
                  "3D image warping": forward_splat(served, cam, positions),
                  "texture warp, 3 refs + fill": warp.warp(positions, ranked, fill=True,
                                                           fallback=parent)[0],
                  "blended warp": blended(tree, cubes, cam.position, frame, ranked, parent)}
            for m, g in gi.items():
                (dark if room == "dark" else lit)[m].append(luminance(g))
                if room == "dark":
                    peak[m].append(luminance(g, 99))
            if room == "dark" and cam.position[0] < 1.0 and not row:
                row = [frame["gi"], *(gi[m] for m in METHODS)]
        result["depths"][depth] = {
            "nodes": len(needed), "bake_seconds": seconds,
            "leak": {m: float(np.mean(dark[m]) / lit_cycles) for m in METHODS},
            "peak": {m: float(np.max(peak[m]) / lit_cycles) for m in METHODS},
            "lit_ratio": {m: float(np.mean(lit[m]) / lit_cycles) for m in METHODS}}
        # The dark room looking at the shared wall, exposed for the lit room's level: a leak
        # shows as light on the wall.
        scale = 1.0 / max(lit_cycles, 1e-9)
        pictures.append(np.concatenate([
            (np.clip(np.nan_to_num(np.asarray(g, np.float64)) * scale * 0.4, 0, 1) ** (1 / 2.2) * 255)
            .astype(np.uint8) for g in row], axis=1))
    result["probe_grid"] = probe_grid(blend, rooms_and_cams, lit_cycles)
    grid_rows = []
    for spacing, g in result["probe_grid"].items():
        grid_rows.append([f"{spacing} m", g["probes"], f"{g['bytes'] / 1024:.0f} KiB",
                          f"{g['seconds']:.1f} s", f"{100 * g['leak']:.2f}%",
                          f"{100 * g['peak']:.2f}%", f"{g['lit_ratio']:.2f}"])
        pictures.append(np.concatenate([
            (np.clip(np.nan_to_num(g["picture"]) / max(lit_cycles, 1e-9) * 0.4, 0, 1) ** (1 / 2.2)
             * 255).astype(np.uint8), np.zeros_like(pictures[0][:, WIDTH:])], axis=1))
        del g["picture"]
    RESULTS.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(RESULTS / "leak.png"), cv2.resize(np.concatenate(pictures, 0)[..., ::-1],
                                                     None, fx=2, fy=2,
                                                     interpolation=cv2.INTER_NEAREST))
    rows = []
    for depth, d in result["depths"].items():
        for m in METHODS:
            rows.append([depth, m, f"{100 * d['leak'][m]:.2f}%", f"{100 * d['peak'][m]:.2f}%",
                         f"{d['lit_ratio'][m]:.2f}",
                         ("yes" if d["leak"][m] <= TARGET else "no") if m in OURS else ""])
    lines = ["# Light leaks through a 10 cm wall", "", __doc__.strip(), "",
             f"Cycles ({quality.GT_SAMPLES} spp, denoised): lit room mean GI {lit_cycles:.4f}, dark room "
             f"{dark_cycles:.2e} ({100 * dark_cycles / lit_cycles:.3f}% of the lit room: its "
             "noise floor).", "",
             *table(["depth", "method", "leak (dark / lit, Cycles' lit)",
                     "brightest 1% in a dark view / lit", "lit room / Cycles",
                     "ours <= 1%"], rows), "",
             "three.js LightProbeGrid, same cameras (leak and lit ratio as above):", "",
             *table(["probe spacing", "probes", "texture memory", "bake (SwiftShader)",
                     "leak (dark / lit, Cycles' lit)", "brightest 1% in a dark view / lit",
                     "lit room / Cycles"], grid_rows), "",
             "![The dark room 25 cm from the shared wall, looking at it: Cycles, copy, 3D image "
             "warping, the single-node texture warp, the blended warp (rows: depth 2, depth 3); then LightProbeGrid at each spacing; "
             "exposed for the lit room](leak.png)"]
    write("leak", result, lines)
    return result


def probe_grid(blend, rooms_and_cams, lit_cycles) -> dict:
    """three.js's LightProbeGrid on the farm's scene.glb, in headless Chromium: per spacing, its
    GI at the cameras against Cycles'."""
    from helpers import run_farm
    from probe_grid import probe_grid_pages
    store = WORK / "leak_farm"
    if not (store / "scene.glb").is_file():
        run_farm("bake", blend, "--out", store, "--depth", "1", "--levels", "0", "--res", "8",
                 "--samples", "4", "--no-denoise", check=True)
    out = {}
    with probe_grid_pages(store, WIDTH, HEIGHT) as open_grid:
        for spacing in GRID_SPACINGS:
            grid = open_grid(spacing, bounces=1)
            dark, lit, peak, picture = [], [], [], None
            for room, cam in rooms_and_cams:
                gi = grid.gi(cam, ALBEDO)
                (dark if room == "dark" else lit).append(luminance(gi))
                if room == "dark":
                    peak.append(luminance(gi, 99))
                    if picture is None and cam.position[0] < 1.0:
                        picture = gi
            out[spacing] = {**grid.info, "leak": float(np.mean(dark) / lit_cycles),
                            "peak": float(np.max(peak) / lit_cycles),
                            "lit_ratio": float(np.mean(lit) / lit_cycles), "picture": picture}
    return out
