"""Faces that see nothing: per-pixel ray casts (before) against a one-sample depth render (now).

A face whose camera rays all miss the scene is stored as background without path tracing. The
runner used to prove it with N^2 Python ``scene.ray_cast`` calls; it now tries a coarse grid of
at most 16 ray casts (a face that sees anything usually stops there), and when none hits, a
depth render at the face's resolution with one sample and no bounce decides. Measured on the
courtyard (open sky above a large empty square): every face of the level-0..1 capture points,
old and new decision side by side in one process (same faces, same BVH), with the time of a
full face render (64 samples) for what skipping saves.
"""

from __future__ import annotations

import time

import numpy as np

from addon.core import cube
from addon.core.octree import Octree
from addon.core.settings import BakeSettings

from common import WORK, table, write

RESOLUTIONS = (32, 64, 128)


def by_ray_casts(scene, centre, face: int, n: int) -> bool:
    """The decision as it was made before: a coarse grid, then every pixel centre."""
    import bpy
    from mathutils import Vector
    depsgraph = bpy.context.evaluated_depsgraph_get()
    origin = Vector(tuple(float(v) for v in centre))
    dirs = cube.pixel_directions(face, n)
    step = max(1, n // 4)
    coarse = dirs[step // 2::step, step // 2::step].reshape(-1, 3)
    for d in (coarse, dirs.reshape(-1, 3)):
        for v in d:
            if scene.ray_cast(depsgraph, origin, Vector(tuple(v)))[0]:
                return False
    return True


def main() -> dict:
    import os
    import subprocess
    import sys
    from pathlib import Path
    import bpy
    from addon.blender import render, scene_query
    root = Path(__file__).resolve().parents[2]
    blend = WORK / "courtyard.blend"
    if not blend.is_file():
        WORK.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, "-m", "farm", "scene", "courtyard", str(blend)],
                       check=True, cwd=root, env={**os.environ, "PYTHONPATH": str(root)},
                       capture_output=True)
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    scene = bpy.context.scene
    tree = Octree(*scene_query.scene_bounds(scene), 1)
    points = [tree.node_centre(k) for k in [1, *range(8, 16)]]
    rows, result = [], {"points": len(points), "resolutions": {}}
    for n in RESOLUTIONS:
        settings = BakeSettings(resolution=n, samples=64, denoise=False)
        old_t, new_t, empty_old, empty_new, seen_t = [], [], [], [], []
        agree = 0
        with render.render_setup(scene, settings) as (cam, outdir, layer):
            render.render_face(scene, cam, outdir, layer, points[0], 0, settings)  # BVH, kernels
            t0 = time.perf_counter()
            render.render_face(scene, cam, outdir, layer, points[0], 0, settings)
            full_face = time.perf_counter() - t0
            for p in points:
                for face in range(6):
                    t0 = time.perf_counter()
                    old = by_ray_casts(scene, p, face, n)
                    t1 = time.perf_counter()
                    new = render.face_sees_nothing(scene, cam, outdir, layer, p, face, settings)
                    t2 = time.perf_counter()
                    agree += old == new
                    (empty_old if old else seen_t).append(t1 - t0)
                    if old:
                        empty_new.append(t2 - t1)
                    old_t.append(t1 - t0)
                    new_t.append(t2 - t1)
        faces = len(points) * 6
        r = {"faces": faces, "agree": agree, "empty_faces": len(empty_old),
             "empty_face_ms_before": 1e3 * float(np.mean(empty_old)) if empty_old else None,
             "empty_face_ms_now": 1e3 * float(np.mean(empty_new)) if empty_new else None,
             "all_faces_s_before": float(sum(old_t)), "all_faces_s_now": float(sum(new_t)),
             "full_face_render_ms": 1e3 * full_face}
        r["speedup_empty_face"] = (r["empty_face_ms_before"] / r["empty_face_ms_now"]
                                   if empty_new else None)
        result["resolutions"][n] = r
        rows.append([f"{n} px", f"{agree}/{faces}", len(empty_old),
                     f"{r['empty_face_ms_before']:.1f}" if empty_old else "-",
                     f"{r['empty_face_ms_now']:.1f}" if empty_new else "-",
                     f"{r['speedup_empty_face']:.1f}x" if empty_new else "-",
                     f"{r['all_faces_s_before']:.2f} / {r['all_faces_s_now']:.2f}",
                     f"{r['full_face_render_ms']:.0f}"])
    lines = ["# Faces that see nothing: ray casts (before) against a depth render (now)", "",
             __doc__.strip(), "",
             *table(["face", "same decision", "faces seeing nothing",
                     "ms per such face, before", "now", "speed-up",
                     f"all {len(points) * 6} faces, s before / now", "full face render, ms"],
                    rows),
             "", "Faces that see something cost the same both ways (the coarse grid stops at "
                 "the first hit)."]
    write("sky_faces", result, lines)
    return result


if __name__ == "__main__":
    import sys
    from pathlib import Path
    sys.path[:0] = [str(Path(__file__).resolve().parents[2]), str(Path(__file__).parent.parent)]
    main()
