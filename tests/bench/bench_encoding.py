"""Transport encodings: bytes per node against error against encode and decode time.

On the maps of the demo scene (depth 2, levels 0..1), every baked node, at 32 px faces and at
128 px (what artists will bake). GI error is the RMSE relative to the RMS of the stored
half-float GI, and the PSNR of the linear GI with the node's 99.9th percentile as its peak
(scikit-image); depth error the largest relative error over finite depths. The default
encoding is the smallest whose GI error is below 1% and depth error below 1e-3 (a tenth of the
warp's relative depth tolerance), at 32 px. Target at 128 px: at most 100 KB a node at GI PSNR
40 dB or more.

KTX2 (UASTC HDR, for three's KTX2Loader) is not measured: the one maintained encoder found on
the package registries here, ktx2-encoder 0.6.0 on npm (basis_universal compiled to wasm), runs
in Node or the browser, not in the farm's Python, and no PyPI package wraps basis_universal.
"""

from __future__ import annotations

import numpy as np

from addon.core.store import BAKED, Store
from farm import encoding as enc

from support import transport
from common import best_of, demo_store, table, write

GI_LIMIT, DEPTH_LIMIT = 0.01, 1e-3


#: (label, demo_store name, bake arguments): the 32 px store the other benchmarks share, and
#: the same tree at 128 px.
STORES = (("32 px", "demo_d2", ()),
          ("128 px", "demo_d2_128", ("--depth", "2", "--levels", "1", "--res", "128",
                                     "--samples", "32")))
TARGET_BYTES, TARGET_PSNR = 100_000, 40.0


def measure(nodes) -> tuple[dict, float]:
    from skimage.metrics import peak_signal_noise_ratio
    raw_bytes = sum(m.gi.nbytes + m.depth.nbytes for m in nodes) / len(nodes)
    out = {}
    for name in sorted(enc.ENCODINGS):
        blobs = [enc.encode(m, name) for m in nodes]
        encode_s = best_of(lambda: [enc.encode(m, name) for m in nodes], 3) / len(nodes)
        decode_s = best_of(lambda: [transport.decode(b, name) for b in blobs], 3) / len(nodes)
        gi_err, depth_err, psnr = [], [], []
        for m, b in zip(nodes, blobs):
            back = transport.decode(b, name)
            g, h = m.gi.astype(np.float64), back.gi.astype(np.float64)
            gi_err.append(np.sqrt(np.mean((g - h) ** 2)) / np.sqrt(np.mean(g ** 2)))
            if np.array_equal(g, h):
                psnr.append(np.inf)
            else:
                psnr.append(peak_signal_noise_ratio(g, h, data_range=float(np.percentile(g, 99.9))))
            f = np.isfinite(m.depth)
            assert np.array_equal(f, np.isfinite(back.depth)), "background must survive"
            depth_err.append(np.max(np.abs(back.depth[f] - m.depth[f]) / m.depth[f]))
        out[name] = {"bytes_per_node": float(np.mean([len(b) for b in blobs])),
                     "gi_relative_rmse": float(np.mean(gi_err)),
                     "gi_psnr_db": float(np.min(psnr)),
                     "depth_max_relative_error": float(np.max(depth_err)),
                     "encode_ms": encode_s * 1e3, "decode_ms": decode_s * 1e3}
    return out, raw_bytes


def main() -> dict:
    result, rows = {"stores": {}}, []
    for label, name, args in STORES:
        _, root = demo_store(name, *args)
        with Store(root) as store:
            light = store.meta["light_key"]
            nodes = [store.read_map(n.key, light) for n in store.nodes()
                     if store.status(n.key, light) == BAKED]
        encodings, raw_bytes = measure(nodes)
        result["stores"][label] = {"nodes": len(nodes), "raw_bytes_per_node": raw_bytes,
                                   "encodings": encodings}
        for enc_name, row in encodings.items():
            psnr = "lossless" if np.isinf(row["gi_psnr_db"]) else f"{row['gi_psnr_db']:.1f}"
            rows.append([label, enc_name, f"{row['bytes_per_node']:.0f}",
                         f"{row['bytes_per_node'] / raw_bytes:.3f}",
                         f"{row['gi_relative_rmse']:.2e}", psnr,
                         f"{row['depth_max_relative_error']:.1e}", f"{row['encode_ms']:.2f}",
                         f"{row['decode_ms']:.2f}"])
    small = result["stores"]["32 px"]
    result["encodings"], result["nodes"] = small["encodings"], small["nodes"]  # as before
    result["raw_bytes_per_node"] = small["raw_bytes_per_node"]
    ok = {k: v for k, v in small["encodings"].items()
          if v["gi_relative_rmse"] < GI_LIMIT and v["depth_max_relative_error"] < DEPTH_LIMIT}
    chosen = min(ok, key=lambda k: ok[k]["bytes_per_node"])
    result["chosen"] = chosen
    big = result["stores"]["128 px"]["encodings"]
    meets = [k for k, v in big.items()
             if v["bytes_per_node"] <= TARGET_BYTES and v["gi_psnr_db"] >= TARGET_PSNR]
    result["meets_128px_target"] = meets
    lines = ["# Transport encodings", "", __doc__.strip(), "",
             *table(["faces", "encoding", "bytes/node", "of raw", "GI rel. RMSE",
                     "GI PSNR dB (worst node)", "depth max rel. err", "encode ms",
                     "decode ms"], rows), "",
             f"Raw float maps: {small['raw_bytes_per_node']:.0f} bytes a node at 32 px, "
             f"{result['stores']['128 px']['raw_bytes_per_node']:.0f} at 128 px. Decode times "
             "are numpy/OpenCV here (the browser decodes PNG natively and EXR with three.js' "
             "EXRLoader).", "",
             f"Chosen default: **{chosen}** (smallest with GI error < {GI_LIMIT:.0%} and depth "
             f"error < {DEPTH_LIMIT:g}); `farm.encoding.DEFAULT_ENCODING` is "
             f"`{enc.DEFAULT_ENCODING}`. At 128 px, within {TARGET_BYTES // 1000} KB a node at "
             f"GI PSNR >= {TARGET_PSNR:.0f} dB: {', '.join(meets) or 'none'}."]
    write("encoding", result, lines)
    if chosen != enc.DEFAULT_ENCODING:
        print(f"WARNING: the measurements choose {chosen}, the default is {enc.DEFAULT_ENCODING}")
    return result


if __name__ == "__main__":
    main()
