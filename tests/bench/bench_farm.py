"""Farm under load against a static file server, on-demand renders, and a light change.

Load: wrk (Debian's, 50 connections, 2 threads, 10 s each) against a real farm on loopback
(`python -m farm serve`, workers off) and, in the same run, against nginx (Debian's
nginx-light) serving the same published file from the store's folder: a hot leaf's maps
(the published immutable URL and the API route), `locate` of a hot leaf (the heat table's
lock-free path), of a leaf whose render is pending (its answer kept while nothing it depends
on changes) and through the tree descent (heat table off). Then real bpy
workers: on-demand node renders and the time from a light change to the first fresh node.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import time
from pathlib import Path

import httpx
from websockets.sync.client import connect

from common import WORK, demo_store, table, write
from helpers import FarmServer, free_port, run_farm
from support.nginx import IMMUTABLE, Nginx

API = "/api/v1"
CONNECTIONS, THREADS, SECONDS = 50, 2, 10
_UNITS = {"us": 1e-3, "ms": 1.0, "s": 1e3}


def wrk(url: str) -> dict:
    """Requests per second, p50 and p99 latency (ms) of wrk against ``url``."""
    out = subprocess.run(["wrk", f"-t{THREADS}", f"-c{CONNECTIONS}", f"-d{SECONDS}s",
                          "--latency", url], capture_output=True, text=True, check=True).stdout
    rate = float(re.search(r"Requests/sec:\s+([\d.]+)", out).group(1))
    lat = {int(q): float(v) * _UNITS[u] for q, v, u in
           re.findall(r"^\s+(50|99)%\s+([\d.]+)(us|ms|s)\s*$", out, re.M)}
    errors = re.search(r"Non-2xx or 3xx responses: (\d+)", out)
    return {"requests_per_s": rate, "p50_ms": lat[50], "p99_ms": lat[99],
            "non_2xx": int(errors.group(1)) if errors else 0}


def store_nginx(store):
    """nginx serving the store's published/ folder at /maps/, as an operator would."""
    return Nginx(WORK / "nginx", {"/maps/": (Path(store) / "published", IMMUTABLE)})


def baked_leaf_centre(store) -> dict:
    """The centre of a baked leaf (the prebake's path to the scene camera has one)."""
    from addon.core.store import BAKED, Store
    with Store(store) as s:
        light, tree = s.meta["light_key"], s.tree
        leaf = next(n.key for n in s.nodes()
                    if n.level == tree.depth and s.status(n.key, light) == BAKED)
        return dict(zip("xyz", (float(v) for v in tree.node_centre(leaf))))


def pending_leaf_centre(store) -> dict:
    """A leaf with no maps (workers off: its render stays queued), as locate parameters."""
    from addon.core.store import Store
    with Store(store) as s:
        light, tree = s.meta["light_key"], s.tree
        leaf = next(k for k in map(int, tree.level_keys(tree.depth))
                    if not s.is_baked(k, light) and not getattr(s.node(k), "skip", None))
        return dict(zip("xyz", (float(v) for v in tree.node_centre(leaf))))


def load(store) -> dict:
    out = {}
    pos = baked_leaf_centre(store)
    unlimited = ("--locate-rate", "0", "--write-rate", "0")  # one client: wrk
    with FarmServer(store, *unlimited, workers=0) as farm:
        answer = httpx.get(f"{farm.base}{API}/locate", params=pos).json()
        served = answer["served"]
        assert served["key"] == answer["leaf"] and served["fresh"], answer
        published = served["url"]
        api = (f"{API}/nodes/{served['key']}/maps?light={served['light_key']}"
               f"&encoding=rgbe8&v={served['content_hash']}")
        assert httpx.get(farm.base + api).status_code == 200  # published now (a CLI store)
        assert httpx.get(farm.base + published).status_code == 200
        hot = f"{API}/locate?x={pos['x']}&y={pos['y']}&z={pos['z']}"
        assert httpx.get(farm.base + hot).json()["served"] == served
        size = len(httpx.get(farm.base + published).content)
        out["farm: published map"] = wrk(farm.base + published)
        out["farm: API map route"] = wrk(farm.base + api)
        out["farm: locate, hot leaf"] = wrk(farm.base + hot)
        far = pending_leaf_centre(store)
        pending = f"{API}/locate?x={far['x']}&y={far['y']}&z={far['z']}"
        assert httpx.get(farm.base + pending).json()["pending"], "not a pending leaf"
        out["farm: locate, pending leaf"] = wrk(farm.base + pending)
    with FarmServer(store, "--heat-capacity", "0", *unlimited, workers=0) as farm:
        out["farm: locate, tree descent"] = wrk(farm.base + hot)
    with store_nginx(store) as nginx:
        url = f"http://127.0.0.1:{nginx.port}{published}"
        assert httpx.get(url).status_code == 200
        out["nginx: the same file"] = wrk(url)
    with BareUvicorn(size) as bare:
        out["uvicorn: constant bytes (the ceiling)"] = wrk(bare.url)
    out["map_bytes"] = size
    return out


class BareUvicorn:
    """The same server stack as the farm (uvicorn, httptools, uvloop) answering constant
    bytes of the map's size from a two-line ASGI app: what any Python ASGI server reaches on
    this machine, the bound of the farm's own numbers."""

    APP = """
import sys, uvicorn
body = b"x" * int(sys.argv[2])
async def app(scope, receive, send):
    if scope["type"] != "http":
        return
    await send({"type": "http.response.start", "status": 200,
                "headers": [(b"content-type", b"image/png"),
                            (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})
uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[1]), log_level="warning",
            access_log=False)
"""

    def __init__(self, size: int):
        self.port, self.size = free_port(), size
        self.url = f"http://127.0.0.1:{self.port}/"

    def __enter__(self):
        import sys
        self.proc = subprocess.Popen([sys.executable, "-c", self.APP, str(self.port),
                                      str(self.size)])
        deadline = time.time() + 20
        while time.time() < deadline:
            try:
                httpx.get(self.url, timeout=1)
                return self
            except httpx.HTTPError:
                time.sleep(0.1)
        raise RuntimeError("uvicorn did not start")

    def __exit__(self, *exc):
        self.proc.terminate()
        self.proc.wait(10)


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
    if not shutil.which("wrk") or not shutil.which("nginx"):
        raise SystemExit("bench farm needs wrk and nginx (make bench installs them)")
    blend, store = demo_store()
    result = {"load": load(store), "render": render_latency(blend)}
    ld, r = result["load"], result["render"]
    nginx = ld["nginx: the same file"]
    rows = [[name, f"{m['requests_per_s']:.0f}", f"{m['requests_per_s'] / nginx['requests_per_s']:.2f}",
             f"{m['p50_ms']:.2f}", f"{m['p99_ms']:.2f}", m["non_2xx"]]
            for name, m in ld.items() if isinstance(m, dict)]
    lines = ["# Farm under load", "",
             f"wrk, {CONNECTIONS} connections, {THREADS} threads, {SECONDS} s per row, one run, "
             f"on this 2-core machine (wrk shares the cores with the server it measures). Demo "
             f"store, workers off; the map is a hot leaf's rgbe8 PNG ({ld['map_bytes']} bytes); "
             "nginx serves the same file from the store's `published/` folder; the last row is "
             "uvicorn answering constant bytes of the same size from a bare ASGI app, the "
             "ceiling of the farm's server stack here.", "",
             *table(["target", "requests/s", "vs nginx", "p50 ms", "p99 ms", "non-2xx"], rows),
             "", "Renders (real bpy worker, demo scene, cold store at 32 px, 16 samples):", "",
             *table(["measure", "value"], [
                 ["on-demand node render, each level",
                  ", ".join(f"{t:.2f} s" for t in r["node_render_s"])],
                 ["light change to first fresh node", f"{r['light_change_to_first_fresh_node_s']:.2f} s"],
             ])]
    write("farm", result, lines)
    return result


if __name__ == "__main__":
    main()
