"""Storage against time saved (the paper's section 5.2).

For tree depths 2 to 5 over the demo apartment and prebake levels K = 0..depth: the disk size of
the prebaked maps plus the maps rendered on demand along the walk of bench_warp_quality (30
requests a second, nodes stored once rendered, as the farm does), and the share of requests
answered with the leaf itself from stored maps. A missing node on the path is rendered in
RENDER_SECONDS (measured by bench_farm at preview settings), one level after the other, while
coarser stored maps answer. Bytes per node are measured on maps bench_warp_quality baked.
"""

from __future__ import annotations

import numpy as np

from addon.core import octree as oct
from addon.core.octree import Octree

from bench_warp_quality import WAYPOINTS
from walks import from_waypoints
from common import WORK, demo_store, plot, table, write

DEPTHS = (2, 3, 4, 5)
REQUESTS_PER_SECOND = 30
RENDER_SECONDS = 0.45


def bytes_per_node() -> float:
    sizes = [p.stat().st_size for p in WORK.glob("quality_d*/maps/*/*/*.exr")]
    if not sizes:
        raise RuntimeError("run bench_warp_quality first: it bakes the maps measured here")
    return float(np.mean(sizes))


def main() -> dict:
    import bpy
    from addon.blender import scene_query
    blend, _ = demo_store()
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    lo, hi = scene_query.scene_bounds(bpy.context.scene)
    per_node = bytes_per_node()
    walk = from_waypoints(WAYPOINTS)
    t = np.arange(0.0, walk.duration, 1.0 / REQUESTS_PER_SECOND)
    positions = np.array([walk.at(x)[0] for x in t])
    result, rows = {"bytes_per_node": per_node, "requests": len(t), "depths": {}}, []
    for depth in DEPTHS:
        tree = Octree(lo, hi, depth)
        leaves = tree.locate_keys(positions)
        result["depths"][depth] = {}
        for levels in range(depth + 1):
            stored = {k for lv in range(levels + 1) for k in tree.level_keys(lv).tolist()}
            prebaked, ready_at, leaf_hits = len(stored), {}, 0
            for now, leaf in zip(t, leaves.tolist()):
                for k in oct.path_keys(leaf):  # queue the missing path, coarse to fine
                    if k not in stored and k not in ready_at:
                        start = max([now] + [v for v in ready_at.values()])
                        ready_at[k] = start + RENDER_SECONDS
                done = [k for k, v in ready_at.items() if v <= now]
                stored.update(done)
                leaf_hits += leaf in stored
            nodes = len(stored | set(ready_at))
            share = leaf_hits / len(t)
            result["depths"][depth][levels] = {"prebaked_nodes": prebaked, "stored_nodes": nodes,
                                               "bytes": nodes * per_node, "leaf_share": share}
            rows.append([depth, levels, prebaked, nodes, f"{nodes * per_node / 2 ** 20:.2f}",
                         f"{share:.0%}"])

    def draw(ax):
        for depth in DEPTHS:
            d = result["depths"][depth]
            ax.plot([v["bytes"] / 2 ** 20 for v in d.values()],
                    [v["leaf_share"] for v in d.values()], marker="o", label=f"depth {depth}")
        ax.set_xscale("log")
        ax.set_xlabel("stored maps (MiB)")
        ax.set_ylabel("requests answered with the leaf from storage")
        ax.legend()

    png = plot("storage", draw)
    lines = ["# Storage against time saved (paper section 5.2)", "",
             f"{len(t)} requests along the walk ({REQUESTS_PER_SECOND}/s), "
             f"{per_node / 1024:.1f} KiB per node (48 px faces, measured), "
             f"{RENDER_SECONDS} s per on-demand node render.", "",
             *table(["depth", "prebake levels K", "prebaked nodes", "stored after the walk",
                     "MiB", "requests answered with the leaf"], rows), "", f"![storage]({png})"]
    write("storage", result, lines)
    return result


if __name__ == "__main__":
    main()
