"""Bake time against error: samples, adaptive noise threshold, denoising and bounces.

One node of the demo apartment (the living room's, level 1), six 32 px faces, against a
reference of the same faces: the mean of two renders at 4096 samples with different seeds,
8 bounces, no adaptive sampling, no denoising. The reference still has noise (sunlight through
the window makes fireflies); since its noise is independent of a tested render's, the error
is corrected for it: rel. RMSE = sqrt(max(MSE - var_ref, 0)) / RMS(ref), with var_ref estimated
as MSE(ref1, ref2) / 4. SSIM is of the tone-mapped faces. The chosen default is the fastest
setting with corrected relative RMSE <= 2%, or, when none reaches it, the knee of the Pareto
front: the fastest setting within 1.5 times the best error with SSIM >= 0.95; it is compared with plain path tracing (no adaptive sampling, no denoising) at
the same error. Face resolution is swept at the chosen setting, its error taken after resampling
to 32 px.
"""

from __future__ import annotations

import itertools
import time

import numpy as np
from skimage.metrics import structural_similarity

from addon.core.octree import Octree
from addon.core.settings import BakeSettings
from support.preview import tonemap

from common import demo_store, plot, table, write

RES = 32
REFERENCE = BakeSettings(resolution=RES, samples=4096, noise_threshold=0.0, max_bounces=8,
                         denoise=False)
SAMPLES = (8, 16, 32, 64, 128, 256, 512, 1024)
THRESHOLDS = (0.0, 0.01, 0.05)
TARGET = 0.02
KNEE, MIN_SSIM = 1.5, 0.95


def render(scene, settings, centre, seed=0):
    from addon.blender import render
    scene.cycles.seed = seed
    with render.render_setup(scene, settings) as (cam, outdir, layer):
        render.render_face(scene, cam, outdir, layer, centre, 0, settings)  # BVH and kernels
        t0 = time.perf_counter()
        maps = render.render_node(scene, cam, outdir, layer, centre, settings)
        return maps.gi.astype(np.float64), time.perf_counter() - t0


REF_VARIANCE = 0.0  # set in main() from the two reference renders


def errors(gi, ref):
    mse = np.mean((gi - ref) ** 2) - REF_VARIANCE
    rel = float(np.sqrt(max(mse, 0.0)) / np.sqrt(np.mean(ref ** 2)))
    ssim = float(np.mean([structural_similarity(tonemap(gi[f]) / 255.0, tonemap(ref[f]) / 255.0,
                                                channel_axis=-1, data_range=1.0, win_size=7)
                          for f in range(6)]))
    return rel, ssim


def main() -> dict:
    import bpy
    from addon.blender import render, scene_query
    blend, _ = demo_store()
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    scene = bpy.context.scene
    lo, hi = scene_query.scene_bounds(scene)
    tree = Octree(lo, hi, 1)
    centre = tree.node_centre(int(tree.level_keys(1)[0]))  # the (0, 0, 0) child: living room
    global REF_VARIANCE
    ref1, ref_seconds = render(scene, REFERENCE, centre, seed=1)
    ref2, _ = render(scene, REFERENCE, centre, seed=2)
    ref = 0.5 * (ref1 + ref2)
    REF_VARIANCE = float(np.mean((ref1 - ref2) ** 2)) / 4
    ref_noise = float(np.sqrt(REF_VARIANCE) / np.sqrt(np.mean(ref ** 2)))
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
    if not good:  # the knee of the Pareto front instead
        best = min(r["rel_rmse"] for r in runs)
        good = [r for r in runs if r["rel_rmse"] <= KNEE * best and r["ssim"] >= MIN_SSIM]
    chosen = min(good, key=lambda r: r["seconds"])
    resolution = []
    import cv2
    for res in (16, 32, 64):
        s = BakeSettings(resolution=res, samples=chosen["samples"],
                         noise_threshold=chosen["noise_threshold"], max_bounces=chosen["bounces"],
                         denoise=chosen["denoise"])
        gi, seconds = render(scene, s, centre)
        at32 = np.stack([cv2.resize(f.astype(np.float32), (RES, RES),
                                    interpolation=cv2.INTER_AREA if res > RES else cv2.INTER_LINEAR)
                         for f in gi]).astype(np.float64)
        rel, ssim = errors(at32, ref)
        resolution.append({"resolution": res, "seconds": seconds, "rel_rmse_at_32": rel,
                           "ssim_at_32": ssim})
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
    result = {"reference": {"settings": REFERENCE.to_json(), "seconds": ref_seconds,
                            "relative_noise": ref_noise}, "resolution": resolution,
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
             f"the mean of two {REFERENCE.samples}-sample / 8-bounce renders ({ref_seconds:.1f} s "
             f"each; its own relative noise {ref_noise:.3f}, corrected for).", "",
             f"**Chosen**: {c['samples']} samples, noise threshold {c['noise_threshold']}, "
             f"denoise {'on' if c['denoise'] else 'off'}, {c['bounces']} bounces: "
             f"{c['seconds']:.2f} s per node at relative RMSE {c['rel_rmse']:.4f} "
             f"(SSIM {c['ssim']:.3f}). Plain path tracing needs {plain_seconds:.2f} s for the "
             f"same error{' (extrapolated as 1/sqrt(time))' if extrapolated else ''}: "
             f"{plain_seconds / c['seconds']:.1f}x slower.", "",
             f"![Pareto]({png})", "",
             "Face resolution at the chosen setting (error after resampling to 32 px):", "",
             *table(["resolution", "s/node", "rel. RMSE", "SSIM"],
                    [[r["resolution"], f"{r['seconds']:.2f}", f"{r['rel_rmse_at_32']:.4f}",
                      f"{r['ssim_at_32']:.3f}"] for r in resolution]), "",
             *table(["samples", "threshold", "denoise", "bounces", "s/node", "rel. RMSE", "SSIM"],
                    rows)]
    d = BakeSettings()
    same = (d.samples, d.noise_threshold, d.denoise, d.max_bounces) == (
        c["samples"], c["noise_threshold"], c["denoise"], c["bounces"])
    lines += ["", f"`BakeSettings()` defaults: {d.samples} samples, threshold {d.noise_threshold}, "
              f"denoise {'on' if d.denoise else 'off'}, {d.max_bounces} bounces"
              + ("" if same else " (**differ from this run's choice**)") + "."]
    write("bake_settings", result, lines)
    return result


if __name__ == "__main__":
    main()
