"""Reference warp speed: seconds per megapixel of the numpy warp, by number of references.

Side by side in one run (ratios to the 1-reference warp), on an analytic room with a pillar;
the target view is ray-cast with trimesh once and reused.
"""

from __future__ import annotations

import numpy as np

from addon.core import warp
from support.geometry import cube_depth, view_positions

from common import best_of, table, write
from helpers import room_with_pillar


def main() -> dict:
    mesh, n = room_with_pillar(), 64
    rng = np.random.default_rng(0)
    refs = []
    for centre in ((0.0, 0.0, 0.0), (0.0, -1.5, 0.0), (-2.0, 1.0, 0.5)):
        gi = rng.uniform(0.1, 2.0, size=(6, n, n, 3)).astype(np.float32)
        refs.append(warp.RefCube(np.array(centre), gi, cube_depth(mesh, centre, n)))
    cam = warp.Camera(np.array([0.0, -1.2, 0.0]), warp.look_at_rotation((1, 0.25, 0)),
                      np.radians(70), 640, 360)
    positions = view_positions(mesh, cam)
    mpix = positions.shape[0] * positions.shape[1] / 1e6
    rows = {}
    for name, kwargs in (("1 ref, no fill", dict(refs=refs[:1], fill=False)),
                         ("1 ref + fill", dict(refs=refs[:1], fill=True)),
                         ("3 refs + fill", dict(refs=refs, fill=True, fallback=refs[2]))):
        seconds = best_of(lambda: warp.warp(positions, **kwargs))
        _, used = warp.warp(positions, **kwargs)
        rows[name] = {"seconds_per_megapixel": seconds / mpix,
                      "hole_share": float(np.mean(used == warp.HOLE))}
    base = rows["1 ref, no fill"]["seconds_per_megapixel"]
    for row in rows.values():
        row["ratio_to_1_ref"] = row["seconds_per_megapixel"] / base
    result = {"image": list(positions.shape[:2]), "cube_resolution": n, "methods": rows}
    lines = ["# Reference warp speed (numpy)", "",
             f"Target {positions.shape[1]} x {positions.shape[0]}, cubes {n} px, best of 5.", "",
             *table(["method", "s / megapixel", "ratio to 1 ref", "hole share"],
                    [[k, f"{v['seconds_per_megapixel']:.3f}", f"{v['ratio_to_1_ref']:.2f}",
                      f"{v['hole_share']:.4f}"] for k, v in rows.items()])]
    write("warp_speed", result, lines)
    return result


if __name__ == "__main__":
    main()
