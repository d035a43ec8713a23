"""The blended warp's fallback, part by part, and its threshold, on the three walks.

Where the blend's nodes' weights sum to less than FALLBACK_WEIGHT (no node near P sees it whole,
or only askance), the blend takes what they lack from a fallback (addon/core/blend.py, step 4):
the paper's single-node warp, its ranked references (the nearest that accepts P), its hole fill
(the mean of a ring of the best reference's texels around P's, under a looser depth test) and
the parent's cube without a depth test. This benchmark scores the blended warp's GI term with
the fallback cut down part by part, and with the threshold moved, on bench_warp_quality's walks
(its scenes, frames, ground truth and depth-3 bakes, read again where bench_warp_quality left
them), at 4 updates/s and with the leaf ready:

- the viewer's: the ranked references, the hole fill, then the parent untested;
- without the hole fill;
- the ranked references alone (no fill, no parent: where they accept nothing, the nodes
  stand alone);
- the served node alone;
- none: the nodes' weights alone, renormalised.

SSIM on Reinhard-tone-mapped images, of the GI term and of the composite albedo x (direct + GI),
as bench_warp_quality scores them. The share of pixels below the threshold is the fallback's
reach; "holes" are pixels left with no GI at all.
"""

from __future__ import annotations

import numpy as np

import bench_warp_quality as quality
from addon.core import blend, warp
from addon.core.octree import Octree
from addon.core.tolerances import FALLBACK_WEIGHT

from common import in_order, table, write

DEPTH = 3
LATENCIES_MS = (250, 0)
#: name -> the fallback's arguments from (ranked references, parent).
VARIANTS = {
    "the paper's warp: ranked references, hole fill, the parent untested (the viewer's)":
        lambda ranked, parent: dict(refs=ranked, fallback=parent),
    "without the hole fill": lambda ranked, parent: dict(refs=ranked, fallback=parent, fill=False),
    "ranked references alone": lambda ranked, parent: dict(refs=ranked, fill=False),
    "the served node alone": lambda ranked, parent: dict(refs=ranked[:1], fill=False),
    "none (the nodes alone)": lambda ranked, parent: dict(),
}
#: Thresholds tried with the viewer's fallback, at the first latency.
THRESHOLDS = (0.0, 0.02, 0.05, 0.1, 0.2, 0.5)


def run_scene(name: str) -> dict:
    w = quality.open_walk(name)
    import bpy
    frames_gt, _ = quality.cached_ground_truth(w.label, w.blend, bpy.context.scene, w.cams, seed=0)
    tree = Octree(w.lo, w.hi, DEPTH)
    quality.REUSE_BAKES = True  # bench_warp_quality's bake, where it left one
    cubes, summary, seconds = quality.bake_nodes(quality.reopened_scene(w.blend), tree,
                                                 quality.walk_nodes(tree, w.walk, w.times),
                                                 quality.quality_work(w.label, DEPTH), w.bounds)
    result = {"title": w.title, "frames": len(w.cams), "nodes": summary.baked, "latencies": {}}
    for lat in LATENCIES_MS:
        rows = {v: [] for v in VARIANTS}
        sweep = {}
        short = holes = seen = 0
        for t, cam, frame in zip(w.times, w.cams, frames_gt):
            then = max(t - lat / 1000, 0)
            refs = quality.viewer_references(tree, cubes, cam, w.walk.at(then)[0],
                                             w.walk.at(then + quality.LOOKAHEAD)[0])
            if refs is None:
                continue
            _, ranked, parent = refs
            have = quality.batch_cubes(tree, cubes, w.walk.at(then)[0])
            positions, normals = frame["positions"], frame.get("normals")
            visible = np.all(np.isfinite(positions), axis=-1)
            total = np.zeros(visible.shape)
            total[visible] = blend.nearest_weights(positions[visible], None if normals is None
                                                   else normals[visible], have)[1].sum(axis=1)
            short += int((total[visible] < FALLBACK_WEIGHT).sum())
            seen += int(visible.sum())
            for variant, args in VARIANTS.items():
                gi, used = blend.blended_warp(positions, normals, have, **args(ranked, parent))
                rows[variant].append(quality.scores(np.asarray(gi, np.float64), frame))
                if variant == next(iter(VARIANTS)):
                    holes += int((used[visible] == warp.HOLE).sum())
            if lat == LATENCIES_MS[0]:
                for threshold in THRESHOLDS:
                    gi, _ = with_threshold(threshold, blend.blended_warp, positions, normals,
                                           have, refs=ranked, fallback=parent)
                    sweep.setdefault(str(threshold), []).append(
                        quality.scores(np.asarray(gi, np.float64), frame))
        result["latencies"][str(lat)] = {
            "below_threshold": short / max(seen, 1), "holes": holes / max(seen, 1),
            "variants": {v: {k: float(np.mean([r[k] for r in rs])) for k in rs[0]}
                         for v, rs in rows.items()}}
        if sweep:
            result["thresholds"] = {t: {k: float(np.mean([r[k] for r in rs])) for k in rs[0]}
                                    for t, rs in sweep.items()}
        for v, r in result["latencies"][str(lat)]["variants"].items():
            print(f"{w.label} {lat} ms: {v}: GI {r['ssim_gi']:.4f}", flush=True)
    return result


def with_threshold(threshold, fn, *args, **kwargs):
    """``fn`` called with blend.py's FALLBACK_WEIGHT set to ``threshold``."""
    kept = blend.FALLBACK_WEIGHT
    blend.FALLBACK_WEIGHT = threshold
    try:
        return fn(*args, **kwargs)
    finally:
        blend.FALLBACK_WEIGHT = kept


def report(result: dict) -> list[str]:
    lines = ["# The blended warp's fallback, part by part", "",
             *__doc__.split("\n\n", 1)[1].strip().split("\n"), ""]
    for label in in_order(result["scenes"], list(quality.SCENES)):
        r = result["scenes"][label]
        lines += [f"## {r['title']}", "",
                  f"Depth {DEPTH}, {r['nodes']} nodes baked, {r['frames']} frames.", ""]
        lats = r["latencies"]
        header = ["fallback"] + [("leaf ready" if lat == "0" else f"{lat} ms") + ": SSIM GI "
                                 "(composite)" for lat in lats]
        rows = []
        for v in VARIANTS:
            cells = []
            for lat in lats:
                s = lats[lat]["variants"][v]
                cells.append(f"{s['ssim_gi']:.4f} ({s['ssim_composite']:.4f})")
            rows.append([v, *cells])
        lines += table(header, rows)
        lines += ["", "Pixels below the threshold (the fallback's reach): " + ", ".join(
            f"{('leaf ready' if lat == '0' else lat + ' ms')} {lats[lat]['below_threshold']:.1%}"
            for lat in lats) + "; left with no GI by the viewer's fallback: " + ", ".join(
            f"{lats[lat]['holes']:.2%}" for lat in lats) + ".", ""]
        if "thresholds" in r:
            lines += [f"The viewer's fallback with the threshold moved ({LATENCIES_MS[0]} ms):", "",
                      *table(["threshold (FALLBACK_WEIGHT)", "SSIM GI (composite)"],
                             [[t + (" (the viewer's)" if float(t) == FALLBACK_WEIGHT else ""),
                               f"{s['ssim_gi']:.4f} ({s['ssim_composite']:.4f})"]
                              for t, s in sorted(r["thresholds"].items(),
                                                 key=lambda item: float(item[0]))]), ""]
    return lines


def main(argv: list[str] | None = None) -> dict:
    import argparse
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scene", action="append", choices=quality.SCENES,
                   help="one of the scenes (repeatable; default all three)")
    names = p.parse_args(argv or []).scene or list(quality.SCENES)
    result = {"scenes": {}, "depth": DEPTH}
    for name in names:
        result["scenes"][quality.scene_label(name)] = run_scene(name)
    write("fallback", result, report(result))
    return result
