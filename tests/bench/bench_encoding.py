"""Transport encodings: bytes per node against error against encode and decode time.

On the maps of the demo scene (depth 2, 32 px faces), every baked node. GI error is the RMSE
relative to the RMS of the stored half-float GI; depth error the largest relative error over
finite depths. The default encoding is the smallest whose GI error is below 1% and depth error
below 1e-3 (a tenth of the warp's relative depth tolerance).
"""

from __future__ import annotations

import numpy as np

from addon.core.store import BAKED, Store
from farm import encoding as enc

from common import best_of, demo_store, table, write

GI_LIMIT, DEPTH_LIMIT = 0.01, 1e-3


def main() -> dict:
    _, root = demo_store()
    with Store(root) as store:
        light = store.meta["light_key"]
        nodes = [store.read_map(n.key, light) for n in store.nodes()
                 if store.status(n.key, light) == BAKED]
    raw_bytes = sum(m.gi.nbytes + m.depth.nbytes for m in nodes) / len(nodes)
    result, rows = {"nodes": len(nodes), "raw_bytes_per_node": raw_bytes, "encodings": {}}, []
    for name in sorted(enc.ENCODINGS):
        blobs = [enc.encode(m, name) for m in nodes]
        encode_s = best_of(lambda: [enc.encode(m, name) for m in nodes], 3) / len(nodes)
        decode_s = best_of(lambda: [enc.decode(b, name) for b in blobs], 3) / len(nodes)
        gi_err, depth_err = [], []
        for m, b in zip(nodes, blobs):
            back = enc.decode(b, name)
            g, h = m.gi.astype(np.float64), back.gi.astype(np.float64)
            gi_err.append(np.sqrt(np.mean((g - h) ** 2)) / np.sqrt(np.mean(g ** 2)))
            f = np.isfinite(m.depth)
            assert np.array_equal(f, np.isfinite(back.depth)), "background must survive"
            depth_err.append(np.max(np.abs(back.depth[f] - m.depth[f]) / m.depth[f]))
        row = {"bytes_per_node": float(np.mean([len(b) for b in blobs])),
               "gi_relative_rmse": float(np.mean(gi_err)),
               "depth_max_relative_error": float(np.max(depth_err)),
               "encode_ms": encode_s * 1e3, "decode_ms": decode_s * 1e3}
        result["encodings"][name] = row
        rows.append([name, f"{row['bytes_per_node']:.0f}",
                     f"{row['bytes_per_node'] / raw_bytes:.3f}", f"{row['gi_relative_rmse']:.2e}",
                     f"{row['depth_max_relative_error']:.1e}", f"{row['encode_ms']:.2f}",
                     f"{row['decode_ms']:.2f}"])
    ok = {k: v for k, v in result["encodings"].items()
          if v["gi_relative_rmse"] < GI_LIMIT and v["depth_max_relative_error"] < DEPTH_LIMIT}
    chosen = min(ok, key=lambda k: ok[k]["bytes_per_node"])
    result["chosen"] = chosen
    lines = ["# Transport encodings", "",
             f"{len(nodes)} nodes of the demo scene, 32 px faces; raw float maps are "
             f"{raw_bytes:.0f} bytes a node. Decode times are numpy/OpenCV here (the browser "
             "decodes PNG natively and EXR with three.js' EXRLoader).", "",
             *table(["encoding", "bytes/node", "of raw", "GI rel. RMSE", "depth max rel. err",
                     "encode ms", "decode ms"], rows), "",
             f"Chosen default: **{chosen}** (smallest with GI error < {GI_LIMIT:.0%} and depth "
             f"error < {DEPTH_LIMIT:g}); `farm.encoding.DEFAULT_ENCODING` is "
             f"`{enc.DEFAULT_ENCODING}`."]
    write("encoding", result, lines)
    if chosen != enc.DEFAULT_ENCODING:
        print(f"WARNING: the measurements choose {chosen}, the default is {enc.DEFAULT_ENCODING}")
    return result


if __name__ == "__main__":
    main()
