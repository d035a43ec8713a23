"""Bake time against error: samples, adaptive noise threshold, denoising and bounces.

One node of the demo apartment (the living room's, level 1), six 32 px faces, against a
reference of the same faces at 4096 samples, 8 bounces, no adaptive sampling, no denoising.
Error is the relative RMSE of the GI faces and the SSIM of their tone-mapped images. The chosen
default is the fastest setting with relative RMSE <= 2%; it is compared with plain path tracing
(no adaptive sampling, no denoising) at the same error.
"""

from __future__ import annotations

import itertools
import time

import numpy as np
from skimage.metrics import structural_similarity

from addon.core.octree import Octree
from addon.core.settings import BakeSettings
from farm.preview import tonemap

from common import demo_store, plot, table, write

RES = 32
REFERENCE = BakeSettings(resolution=RES, samples=4096, noise_threshold=0.0, max_bounces=8,
                         denoise=False)
SAMPLES = (8, 16, 32, 64, 128, 256, 512, 1024)
THRESHOLDS = (0.0, 0.01, 0.05)
TARGET = 0.02


def render(scene, settings, centre):
    from addon.blender import bake
    with bake.render_setup(scene, settings) as (cam, outdir, layer):
        bake.render_face(scene, cam, outdir, layer, centre, 0, settings)  # BVH and kernels
        t0 = time.perf_counter()
        maps = bake.render_node(scene, cam, outdir, layer, centre, settings)
        return maps.gi.astype(np.float64), time.perf_counter() - t0


def errors(gi, ref):
    rel = float(np.sqrt(np.mean((gi - ref) ** 2)) / np.sqrt(np.mean(ref ** 2)))
    ssim = float(np.mean([structural_similarity(tonemap(gi[f]) / 255.0, tonemap(ref[f]) / 255.0,
                                                channel_axis=-1, data_range=1.0, win_size=7)
                          for f in range(6)]))
    return rel, ssim


def main() -> dict:
    import bpy
    from addon.blender import bake
    blend, _ = demo_store()
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    scene = bpy.context.scene
    lo, hi = bake.scene_bounds(scene)
    tree = Octree(lo, hi, 1)
    centre = tree.node_centre(int(tree.level_keys(1)[0]))  # the (0, 0, 0) child: living room
    ref, ref_seconds = render(scene, REFERENCE, centre)
    runs = []
    for samples, threshold, denoise in itertools.product(SAMPLES, THRESHOLDS, (False, True)):
        s = BakeSettings(resolution=RES, samples=samples, noise_threshold=threshold,
                         max_bounces=4, denoise=denoise)
        gi, seconds = render(scene, s, centre)
        rel, ssim = errors(gi, ref)
        runs.append({"samples": samples, "noise_threshold": threshold, "denoise": denoise,
                     "bounces": 4, "seconds": seconds, "rel_rmse": rel, "ssim": ssim})
    for bounces in (1, 2, 8):
        s = BakeSettings(resolution=RES, samples=64, noise_threshold=0.01, max_bounces=bounces,
                         denoise=True)
        gi, seconds = render(scene, s, centre)
        rel, ssim = errors(gi, ref)
        runs.append({"samples": 64, "noise_threshold": 0.01, "denoise": True, "bounces": bounces,
                     "seconds": seconds, "rel_rmse": rel, "ssim": ssim})
    good = [r for r in runs if r["rel_rmse"] <= TARGET]
    chosen = min(good, key=lambda r: r["seconds"]) if good else min(runs, key=lambda r: r["rel_rmse"])
    plain = sorted([r for r in runs if r["noise_threshold"] == 0 and not r["denoise"]
                    and r["bounces"] == 4], key=lambda r: r["samples"])
    # Plain path tracing's time for the chosen setting's error: interpolate in log-log.
    errs = np.array([r["rel_rmse"] for r in plain])
    secs = np.array([r["seconds"] for r in plain])
    if chosen["rel_rmse"] >= errs.min():
        plain_seconds = float(np.exp(np.interp(np.log(chosen["rel_rmse"]), np.log(errs[::-1]),
                                               np.log(secs[::-1]))))
        extrapolated = False
    else:  # beyond our sweep: error falls as 1/sqrt(time) for plain Monte Carlo
        plain_seconds = float(secs[-1] * (errs[-1] / chosen["rel_rmse"]) ** 2)
        extrapolated = True
    result = {"reference": {"settings": REFERENCE.to_json(), "seconds": ref_seconds},
              "runs": runs, "chosen": chosen, "plain_seconds_same_error": plain_seconds,
              "plain_extrapolated": extrapolated,
              "speedup_vs_plain": plain_seconds / chosen["seconds"]}

    def draw(ax):
        for (th, dn), marker in zip(itertools.product(THRESHOLDS, (False, True)), "os^vDx"):
            rs = [r for r in runs if r["noise_threshold"] == th and r["denoise"] == dn
                  and r["bounces"] == 4]
            ax.plot([r["seconds"] for r in rs], [r["rel_rmse"] for r in rs], marker=marker,
                    label=f"threshold {th}, denoise {'on' if dn else 'off'}")
        ax.axhline(TARGET, color="grey", ls="--", lw=0.8)
        ax.scatter([chosen["seconds"]], [chosen["rel_rmse"]], s=120, facecolors="none",
                   edgecolors="k", label="chosen")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("seconds per node (6 faces, 32 px)")
        ax.set_ylabel("relative RMSE of GI")
        ax.legend(fontsize=7)

    png = plot("bake_settings", draw)
    rows = [[r["samples"], r["noise_threshold"], "on" if r["denoise"] else "off", r["bounces"],
             f"{r['seconds']:.2f}", f"{r['rel_rmse']:.4f}", f"{r['ssim']:.3f}"]
            for r in sorted(runs, key=lambda r: r["seconds"])]
    c = chosen
    lines = ["# Bake time against error", "",
             f"One level-1 node of the demo apartment, six {RES} px faces, against "
             f"{REFERENCE.samples} samples / 8 bounces ({ref_seconds:.1f} s).", "",
             f"**Chosen**: {c['samples']} samples, noise threshold {c['noise_threshold']}, "
             f"denoise {'on' if c['denoise'] else 'off'}, {c['bounces']} bounces: "
             f"{c['seconds']:.2f} s per node at relative RMSE {c['rel_rmse']:.4f} "
             f"(SSIM {c['ssim']:.3f}). Plain path tracing needs {plain_seconds:.2f} s for the "
             f"same error{' (extrapolated as 1/sqrt(time))' if extrapolated else ''}: "
             f"{plain_seconds / c['seconds']:.1f}x slower.", "",
             f"![Pareto]({png})", "",
             *table(["samples", "threshold", "denoise", "bounces", "s/node", "rel. RMSE", "SSIM"],
                    rows)]
    write("bake_settings", result, lines)
    return result


if __name__ == "__main__":
    main()
