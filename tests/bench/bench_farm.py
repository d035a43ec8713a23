"""Farm latency: cached node responses under 50 concurrent clients, on-demand renders, and
the time from a light change to the first fresh node.

A real server on loopback (`python -m farm serve`), real bpy workers, the demo scene. Request
loops are bounded in count and time.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import time

import httpx
import numpy as np
from websockets.sync.client import connect

from common import WORK, demo_store, table, write
from helpers import FarmServer, run_farm

CLIENTS = 50
REQUESTS_PER_CLIENT = 40
API = "/api/v1"


async def _client(base, position, n, latencies):
    async with httpx.AsyncClient(base_url=base, timeout=30) as client:
        for _ in range(n):
            t0 = time.perf_counter()
            r = await client.get(f"{API}/locate", params=dict(zip("xyz", position)))
            served = r.json()["served"]
            m = await client.get(served["url"])
            assert m.status_code == 200
            latencies.append((time.perf_counter() - t0) * 1e3)


async def _load(base, positions):
    latencies: list[float] = []
    await asyncio.gather(*[_client(base, p, REQUESTS_PER_CLIENT, latencies) for p in positions])
    return latencies


def cached_latency(store) -> dict:
    rng = np.random.default_rng(7)
    positions = rng.uniform((0.5, 0.5, 1.0), (7.5, 4.5, 2.0), size=(CLIENTS, 3)).tolist()
    with FarmServer(store, workers=0) as server:
        asyncio.run(_load(server.base, positions[:5]))  # warm the caches
        t0 = time.perf_counter()
        lat = asyncio.run(_load(server.base, positions))
        wall = time.perf_counter() - t0
    lat = np.array(lat)
    return {"clients": CLIENTS, "requests": int(lat.size), "p50_ms": float(np.percentile(lat, 50)),
            "p99_ms": float(np.percentile(lat, 99)), "throughput_per_s": lat.size / wall}


def wait_event(events, predicate, timeout=300):
    deadline = time.time() + timeout
    while time.time() < deadline:
        event = json.loads(events.recv(timeout=max(0.1, deadline - time.time())))
        if predicate(event):
            return event
    raise TimeoutError


def render_latency(blend) -> dict:
    """Cold store at preview settings: first root render (worker warm), a leaf, a light change."""
    store = WORK / "farm_cold"
    shutil.rmtree(store, ignore_errors=True)
    run_farm("bake", blend, "--out", store, "--depth", "3", "--res", "32", "--samples", "16",
             "--no-denoise", "--no-prebake", check=True)
    pos = {"x": 1.5, "y": 1.2, "z": 1.5}
    out = {}
    with FarmServer(store, workers=1) as server, \
            connect(f"ws://127.0.0.1:{server.port}{API}/events") as events:
        events.recv(timeout=10)
        httpx.get(f"{server.base}{API}/locate", params=pos)  # root queued, worker starting
        wait_event(events, lambda e: e["type"] == "node_ready")
        times = []
        for _ in range(3):  # walk down: each locate queues the next node on the path
            answer = httpx.get(f"{server.base}{API}/locate", params=pos).json()
            if not answer["pending"]:
                break
            t0 = time.perf_counter()
            wait_event(events, lambda e: e["type"] == "node_ready" and e["key"] == answer["pending"][-1])
            times.append(time.perf_counter() - t0)
        out["node_render_s"] = times
        t0 = time.perf_counter()
        r = httpx.put(f"{server.base}{API}/lights/room_light", json={"energy": 80.0})
        new = r.json()["light_key"]
        first = wait_event(events, lambda e: e["type"] == "node_ready" and e["light_key"] == new)
        out["light_change_to_first_fresh_node_s"] = time.perf_counter() - t0
        out["first_fresh_node"] = first["key"]
    return out


def main() -> dict:
    blend, store = demo_store()
    result = {"cached": cached_latency(store), "render": render_latency(blend)}
    c, r = result["cached"], result["render"]
    lines = ["# Farm latency", "",
             f"Real server on loopback, demo scene. Cached: {c['clients']} concurrent clients, "
             f"{c['requests']} locate + map requests (rgbe8), workers off.", "",
             *table(["measure", "value"], [
                 ["cached request p50", f"{c['p50_ms']:.1f} ms"],
                 ["cached request p99", f"{c['p99_ms']:.1f} ms"],
                 ["throughput", f"{c['throughput_per_s']:.0f} requests/s"],
                 ["on-demand node render (32 px, 16 samples), each level",
                  ", ".join(f"{t:.2f} s" for t in r["node_render_s"])],
                 ["light change to first fresh node", f"{r['light_change_to_first_fresh_node_s']:.2f} s"],
             ])]
    write("farm", result, lines)
    return result


if __name__ == "__main__":
    main()
