"""The paper's section 5.3: heat table + tree descent against tree descent alone against a direct key.

64 million random positions (GIMAP_LOOKUP_POSITIONS to change), half of them in a hot region
(1/64 of the volume), a heat table of 1/5 of the leaves warmed on the hottest leaves, depths 3
to 7, every node baked. Two views of the same three methods:

- batch: vectorised numpy over chunks of 2^20 positions (the farm's throughput for many
  viewers); positions per second.
- per request: the farm's own MapTree.locate and HeatTable, one request at a time on 200 000
  positions (depths 3 to 6; depth 7's 2.4M-node store is left out); microseconds per lookup;
  plus a heat-table offer at capacity and a light change with every node baked.
"""

from __future__ import annotations

import os
import time

import numpy as np

from addon.core.octree import Octree

from common import WORK, plot, table, write

POSITIONS = int(os.environ.get("GIMAP_LOOKUP_POSITIONS", 64_000_000))
CHUNK = 1 << 20
SCALAR_POSITIONS = 200_000
DEPTHS = (3, 4, 5, 6, 7)
HOT_BOX = (np.array([0.2, 0.2, 0.2]), np.array([0.45, 0.45, 0.45]))  # 1/64 of the volume


#: Distinct random chunks; the 64M lookups cycle through them (generating 64M random points
#: would cost more than the lookups themselves, and a repeated position costs the same).
POOL_CHUNKS = 8


def positions(rng, n):
    """n positions, every other one in the hot box."""
    p = np.empty((n, 3))
    p[0::2] = rng.uniform(*HOT_BOX, size=((n + 1) // 2, 3))
    p[1::2] = rng.uniform(0.0, 1.0, size=(n // 2, 3))
    return p


def heat_keys(tree, rng):
    """The 1/5 hottest leaves after a warm-up visit count."""
    warm = tree.locate_keys(positions(rng, 1_000_000))
    keys, counts = np.unique(warm, return_counts=True)
    capacity = 8 ** tree.depth // 5
    return np.sort(keys[np.argsort(-counts, kind="stable")[:capacity]])


def bitmap(keys, depth):
    """Dense membership table indexed by node key (keys < 2^(3 depth + 1)): one load per test."""
    table = np.zeros(1 << (3 * depth + 1), dtype=bool)
    table[keys] = True
    return table


def descend(leaf, depth, ready):
    """Deepest ready node on each leaf's path, checking every level from the root down
    (ancestors by shifts: the cells of all levels nest exactly)."""
    served = np.zeros(len(leaf), dtype=np.int64)
    for level in range(depth + 1):
        ancestor = leaf >> (3 * (depth - level))
        served = np.where(ready[ancestor], ancestor, served)
    return served


def batch(tree, hot, ready, pool):
    """Positions per second of each method. All three start from the same leaf key, computed
    once per chunk and charged to each method."""
    times = {"direct key": 0.0, "tree descent": 0.0, "heat table + descent": 0.0}
    hot_table = bitmap(hot, tree.depth)
    hits = 0
    for i, start in enumerate(range(0, POSITIONS, CHUNK)):
        p = pool[i % len(pool)][:POSITIONS - start]
        t0 = time.perf_counter()
        leaf = tree.locate_keys(p)
        t1 = time.perf_counter()
        descend(leaf, tree.depth, ready)
        t2 = time.perf_counter()
        hit = hot_table[leaf]
        served = leaf.copy()
        served[~hit] = descend(leaf[~hit], tree.depth, ready)
        t3 = time.perf_counter()
        hits += int(hit.sum())
        times["direct key"] += t1 - t0
        times["tree descent"] += (t1 - t0) + (t2 - t1)
        times["heat table + descent"] += (t1 - t0) + (t3 - t2)
    return {k: POSITIONS / v for k, v in times.items()}, hits / POSITIONS


def farm_store(tree, root):
    """A store with every node of ``tree`` baked (index rows only: locate reads no map)."""
    from addon.core.settings import BakeSettings
    from addon.core.store import Store
    keys = [int(k) for level in range(tree.depth + 1) for k in tree.level_keys(level)]
    store = Store.create(root, "lookup", tree, 4)
    light = store.put_light_state({"lamp": {"energy": 1.0}})
    store.set_meta("light_key", light)
    settings = store.put_settings(BakeSettings(resolution=4))
    store.add_nodes(keys)
    with store.transaction():
        store.db.executemany("INSERT INTO maps (key, light_key, status, settings_hash, updated)"
                             " VALUES (?, ?, 'baked', ?, 1.0)", [(k, light, settings) for k in keys])
    return store


def per_request(tree, hot, rng, root):
    """One request at a time through the farm's own MapTree.locate and HeatTable: the heat
    table warmed on the hottest leaves, against the same MapTree without a heat table (tree
    descent alone); then the cost of a heat-table offer at capacity and of a light change
    with every node baked (the refill queues a bounded batch)."""
    import shutil
    from farm.maptree import MapTree
    shutil.rmtree(root, ignore_errors=True)
    store = farm_store(tree, root)
    p = positions(rng, SCALAR_POSITIONS)
    out = {}
    for name, capacity in (("tree descent", 0), ("heat table + descent", None)):
        mt = MapTree(store, heat_capacity=capacity)
        for leaf in hot.tolist():  # warm: the hottest leaves, fresh, enter the table
            mt.locate(tree.node_centre(leaf))
        t0 = time.perf_counter()
        for q in p:
            mt.locate(q)
        out[name] = (time.perf_counter() - t0) / len(p) * 1e6
        mt.fold_visits()
    table = mt.heat_table
    offers = [(int(k), 10 ** 6 + i) for i, k in enumerate(tree.level_keys(tree.depth)[:20000])]
    t0 = time.perf_counter()
    for k, heat in offers:
        table.offer(k, heat, mt.light_key, None)
    out["heat table offer at capacity"] = (time.perf_counter() - t0) / len(offers) * 1e6
    t0 = time.perf_counter()
    mt.set_lights(mt.changed_lights("lamp", {"energy": 2.0})[1])
    out["light change, every node baked (ms)"] = (time.perf_counter() - t0) * 1e3
    out["tasks queued by the light change"] = len(mt.queue)
    store.close()
    return out


def main() -> dict:
    rng = np.random.default_rng(53)
    rows, result = [], {"positions": POSITIONS, "depths": {}}
    pool = [positions(rng, CHUNK) for _ in range(min(POOL_CHUNKS, -(-POSITIONS // CHUNK)))]
    for depth in DEPTHS:
        tree = Octree((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), depth)
        ready = bitmap(np.concatenate([tree.level_keys(lv) for lv in range(depth + 1)]), depth)
        hot = heat_keys(tree, rng)
        rates, hit_rate = batch(tree, hot, ready, pool)
        scalar = per_request(tree, hot, rng, WORK / "lookup_store") if depth <= 6 else {}
        result["depths"][depth] = {"positions_per_second": rates, "heat_hit_rate": hit_rate,
                                   "microseconds_per_request": scalar,
                                   "heat_table_size": int(len(hot))}
        rows.append([depth, len(hot), f"{hit_rate:.3f}",
                     f"{rates['direct key'] / 1e6:.1f}", f"{rates['tree descent'] / 1e6:.2f}",
                     f"{rates['heat table + descent'] / 1e6:.2f}",
                     f"{rates['heat table + descent'] / rates['tree descent']:.2f}",
                     *([f"{scalar['tree descent']:.2f}", f"{scalar['heat table + descent']:.2f}",
                        f"{scalar['heat table offer at capacity']:.2f}",
                        f"{scalar['light change, every node baked (ms)']:.0f} "
                        f"({scalar['tasks queued by the light change']})"]
                       if scalar else ["-", "-", "-", "-"])])
        print(f"depth {depth} done", flush=True)

    def draw(ax):
        for method in ("direct key", "tree descent", "heat table + descent"):
            ax.plot(DEPTHS, [result["depths"][d]["positions_per_second"][method] for d in DEPTHS],
                    marker="o", label=method)
        ax.set_yscale("log")
        ax.set_xlabel("tree depth")
        ax.set_ylabel("positions per second (batch)")
        ax.set_title(f"Lookup throughput, {POSITIONS / 1e6:.0f}M positions, half in a hot region")
        ax.legend()

    png = plot("lookup", draw)
    lines = ["# Lookup: heat table against tree descent (paper section 5.3)", "",
             f"{POSITIONS:,} positions per depth, half in a hot box of 1/64 of the volume; heat "
             "table of 1/5 of the leaves warmed on the hottest; every node baked. Batch columns "
             "are millions of positions per second (vectorised, chunks of 2^20, membership by dense "
             "bitmaps, every method charged the same leaf-key computation); per-request "
             "columns are microseconds for one `MapTree.locate` of the farm (with and without "
             "its heat table), one `HeatTable.offer` into a full table, and the milliseconds "
             "of a light change with every node baked (tasks it queued in brackets: the "
             "refill's bounded batch).", "",
             *table(["depth", "heat table", "hit rate", "direct key M/s", "descent M/s",
                     "heat+descent M/s", "heat/descent", "descent µs/req", "heat+descent µs/req",
                     "offer µs", "light change ms (queued)"],
                    rows), "", f"![lookup]({png})"]
    write("lookup", result, lines)
    return result


if __name__ == "__main__":
    main()
