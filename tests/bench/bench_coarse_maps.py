"""What the coarse nodes' maps cost the blended warp on the classroom: their noise and their size.

bench_classroom_gi found that the pixels whose corners are all served by a level-1 node (the
room's far walls, windows, blackboard and back rows of desks: half the frame) hold the GI term
back most: given Cycles' GI there, the frame's SSIM gains the most of any kind of pixel. The
bench_classroom bake renders those nine nodes (levels 0..1) like every other, at the bake's
defaults: 64 px faces, 64 samples with adaptive stopping at 0.05. Here they are baked again,
alone, into a fresh store (same tree, same file: the file's sun), at 512 samples without adaptive
stopping and at 128 px faces; each time the blend's GI term at the scene camera's pixels (the
numpy reference, addon/core/blend.py, as bench_classroom_gi computes it) uses those nine cubes
in place of the bake's, every other node as baked. (Both at once, 128 px at 512 samples, would
take the nine nodes half an hour on a 2-core machine, and the viewer's texture array holds one
face size for every node, so a store can not mix them yet: not baked here.)

The score isolates the GI term: Cycles' own frame with its GI term replaced by the blend's (each
times Cycles' Diffuse Color; bench_classroom's "Cycles' frame with the viewer's GI term"),
against Cycles' frame, through the file's view transform, grey SSIM; and the median |log2| of
the blend's GI over Cycles', over every pixel where the GI term shows (Cycles' Diffuse Color not
black) and over the level-1 pixels among them. Run
bench_classroom first (its store, reference and GI term for the file's sun).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

import bench_classroom as room
import bench_classroom_gi as gi_bench
from common import RESULTS, WORK, table, write

#: Variants: label -> bake arguments replacing bench_classroom's for levels 0..1.
VARIANTS = {
    "as bench_classroom bakes them (the defaults: 64 px, 64 samples, adaptive 0.05)": {},
    "512 samples, no adaptive stopping": {"--samples": "512", "--noise-threshold": "0"},
    "128 px faces": {"--res": "128"},
}
COARSE_LEVELS = 1


def bake_args(changes: dict) -> list[str]:
    args = list(room.BAKE)
    for flag, value in changes.items():
        if flag in args:
            args[args.index(flag) + 1] = value
        else:
            args += [flag, value]
    return args


def variant_store(index: int, changes: dict) -> Path:
    """Where the coarse nodes baked with ``changes`` are kept."""
    slug = hashlib.sha256(json.dumps(changes, sort_keys=True).encode()).hexdigest()[:8]
    return WORK / f"classroom_coarse_{index}_{slug}"


def coarse_store(index: int, changes: dict, keys: list[int]):
    """The coarse nodes baked with ``changes`` into their own store (bench_classroom.baked_once:
    baked again only when its arguments change); (store, seconds)."""
    store = variant_store(index, changes)
    bake = [*bake_args(changes), "--nodes", ",".join(map(str, keys))]
    return store, room.baked_once(WORK / f"classroom_box_{index}.blend", store, bake)


def main() -> dict:
    from addon.core import view_lut
    index = 0
    base = WORK / f"classroom_store_{index}"
    needed = [WORK / f"classroom_box_{index}.blend", base,
              WORK / f"classroom_gt_{index}_1024.npz", WORK / f"classroom_cycles_{index}.exr"]
    if not all(p.exists() for p in needed):
        raise SystemExit("bench coarse_maps needs bench_classroom's files: run it first")
    positions, normals, camera = gi_bench.camera_geometry(
        needed[0], WORK / f"classroom_geometry_{index}.npz")
    truth = np.load(needed[2])
    cycles_gi, colour = truth["gi"].astype(np.float64), truth["colour"].astype(np.float64)
    cycles = room.read_exr(needed[3])
    tree, baked, view = gi_bench.store_cubes(base)
    keys = [int(k) for level in range(COARSE_LEVELS + 1) for k in tree.level_keys(level)
            if int(k) in baked]
    shown = lambda x: view_lut.apply(view, x)  # noqa: E731
    target = shown(cycles)
    lum = lambda x: x @ [0.2126, 0.7152, 0.0722]  # noqa: E731
    # The pixels where the GI term shows.
    seen = np.all(np.isfinite(positions), axis=-1) & (lum(colour) > gi_bench.DIFFUSE_BLACK)
    rows = []
    for label, changes in VARIANTS.items():
        store, seconds = coarse_store(index, changes, keys)
        _, coarse, _ = gi_bench.store_cubes(store)
        cubes = {**baked, **coarse}
        gi, _, level = gi_bench.blended_term(tree, cubes, positions, normals, camera)
        deepest = gi_bench.deepest_levels(tree, level, cubes, positions)
        error = np.abs(np.log2((lum(gi) + 1e-4) / (lum(cycles_gi) + 1e-4)))
        coarse_pixels = seen & (deepest <= COARSE_LEVELS)
        rows.append({"variant": label, "args": bake_args(changes), "nodes": len(coarse),
                     "bake_seconds": seconds,
                     "ssim": room.grey_ssim(shown(cycles - colour * (cycles_gi - gi)), target),
                     "median_abs_log2": float(np.median(error[seen])),
                     "coarse_median_abs_log2": float(np.median(error[coarse_pixels])),
                     "coarse_share": float(coarse_pixels.sum() / seen.sum())})
        print(rows[-1], flush=True)
    whole = json.loads((base / "bench_bake.json").read_text())["seconds"]
    result = {"variants": rows, "base_nodes": len(baked), "size": room.SIZE,
              "whole_bake_seconds": whole}
    first = rows[0]
    lines = ["# The coarse nodes' maps: their noise and their size (the classroom)", "",
             __doc__.split("\n\n", 1)[1].strip(), "",
             f"The bake has {len(baked)} nodes; the {len(keys)} of levels 0..{COARSE_LEVELS} "
             f"serve {first['coarse_share']:.0%} of the pixels the camera sees; the whole bake "
             f"took {whole:.0f} s. A perfect GI term scores 1 here.", "",
             *table(["levels 0..1 baked with", "their bake (9 nodes alone)",
                     "SSIM, Cycles' frame with the blend's GI term",
                     "median abs log2, where the GI term shows",
                     "median abs log2, level-1 pixels"],
                    [[r["variant"], f"{r['bake_seconds']:.0f} s", f"**{r['ssim']:.3f}**",
                      f"{r['median_abs_log2']:.3f}", f"{r['coarse_median_abs_log2']:.3f}"]
                     for r in rows]), "",
             "Reading: " + "; ".join(
                 f"{r['variant']}: {r['ssim'] - first['ssim']:+.3f} SSIM for "
                 f"{r['bake_seconds'] / first['bake_seconds']:.1f}x the nine nodes' bake"
                 for r in rows[1:]) + ". The level-1 pixels (the far walls, the windows' frames, "
             "the back rows of chairs) against all the pixels say how much of it is the coarse "
             "maps' noise and texel size. What each adds to the whole "
             f"bake ({whole:.0f} s): " + "; ".join(
                 f"{r['variant']} {(r['bake_seconds'] - first['bake_seconds']) / whole:+.0%}"
                 for r in rows[1:]) + ".", "",
             f"Scene: {room.CREDIT}."]
    write("coarse_maps", result, lines, RESULTS)
    return result


if __name__ == "__main__":
    main()
