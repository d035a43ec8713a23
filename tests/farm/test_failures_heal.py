"""Failures that heal (issue 27): an operator clears the blocklist, the server's own storage
errors (a full disk) never replace a healthy worker, and a damaged map file is rendered again.
Real servers and workers."""

import shutil
import time

import httpx

from addon.core.store import Store

from helpers import FarmServer, metric, run_farm

API = "/api/v1"
SETTINGS = ("--depth", "1", "--res", "16", "--samples", "8", "--no-denoise")



def cold_store(cornell_blend, tmp_path):
    out = tmp_path / "store"
    run_farm("bake", cornell_blend, "--out", out, *SETTINGS, "--no-prebake", check=True)
    return out


def test_the_operator_clears_the_blocklist_and_the_node_renders_again(cornell_blend, tmp_path):
    store = cold_store(cornell_blend, tmp_path)
    with Store(store) as s:  # the root failed three times (a missing texture, say)
        light = s.meta["light_key"]
        for _ in range(3):
            s.record_failure(1, light, "render failed: a texture is missing")
    with FarmServer(store, "--token", "sesame", workers=0) as server:
        blocked = httpx.get(f"{server.base}{API}/failures").json()["blocked"]
        assert [b["key"] for b in blocked] == [1]
        assert httpx.get(f"{server.base}{API}/locate",
                         params={"x": 0, "y": 0, "z": 1}).json()["pending"] == []
        assert httpx.delete(f"{server.base}{API}/failures/1").status_code == 401  # the token
        r = httpx.delete(f"{server.base}{API}/failures/1",
                         headers={"authorization": "Bearer sesame"})
        assert r.status_code == 200 and r.json()["cleared"] == [{"key": 1, "light_key": light}]
        assert httpx.get(f"{server.base}{API}/failures").json()["blocked"] == []
        assert httpx.get(f"{server.base}{API}/locate",
                         params={"x": 0, "y": 0, "z": 1}).json()["pending"] == [1]
        r = httpx.delete(f"{server.base}{API}/failures", headers={"authorization": "Bearer sesame"})
        assert r.status_code == 200 and r.json()["cleared"] == []
    with Store(store) as s:
        assert s.failure(1, light) is None  # and in the store: a restart keeps it cleared


def test_a_storage_error_is_the_servers_and_keeps_the_worker(cornell_blend, tmp_path):
    """The server cannot write the published files of the light key (a file stands where their
    folder goes: a real OSError from the file system, as a full or read-only disk gives). Each
    result it cannot store is a server error; the worker that rendered it stays, and no node is
    blamed (issue 27: a full disk once cost 18 worker restarts in 50 s)."""
    store = cold_store(cornell_blend, tmp_path)
    with Store(store) as s:
        light = s.meta["light_key"]
    (store / "published").mkdir(exist_ok=True)
    (store / "published" / light).write_text("not a folder")
    with FarmServer(store, "--heat-flush-seconds", "3600", "--locate-rate", "0",
                    timeout=120) as server:
        deadline = time.time() + 150
        pids = None
        while time.time() < deadline and metric(server, "server_errors_total") < 2:
            httpx.get(f"{server.base}{API}/locate", params={"x": -0.5, "y": -0.5, "z": 0.5})
            pids = pids or server.worker_pids()
            time.sleep(0.5)
        assert metric(server, "server_errors_total") >= 2
        assert metric(server, "worker_restarts_total") == 0
        assert metric(server, "worker_replaced_for_failures_total") == 0
        assert metric(server, "render_failures_total") == 0
        assert server.worker_pids() == pids  # the same worker all along
        assert httpx.get(f"{server.base}{API}/failures").json()["blocked"] == []
        log = (store / f"serve_{server.port}.log").read_text()  # this server's, while it runs
    assert "cannot publish the maps of node 1" in log and "Traceback" not in log


def test_a_damaged_map_file_is_the_nodes_failure_and_is_rendered_again(cornell_store,
                                                                         tmp_path):
    """A truncated EXR in a CLI-baked store (nothing published yet): a JSON 404, never a 500
    forever; the failure is logged and recorded, and the next visit renders the node again."""
    import json
    from websockets.sync.client import connect
    from helpers import wait_for
    store = tmp_path / "store"
    shutil.copytree(cornell_store[0], store)
    shutil.rmtree(store / "published", ignore_errors=True)
    with Store(store) as s:
        light = s.meta["light_key"]
        key = 9
        centre = s.tree.node_centre(key)
    damaged = next(store.glob(f"maps/{light}/1/{key}.exr"))
    damaged.write_bytes(damaged.read_bytes()[:100])
    with FarmServer(store) as server, \
            connect(server.base.replace("http", "ws") + f"{API}/events") as events:
        json.loads(events.recv(timeout=10))
        for _ in range(2):  # the first discovers it; neither is a 500
            r = httpx.get(f"{server.base}{API}/nodes/{key}/maps",
                          params={"light": light, "encoding": "rgbe8"})
            assert r.status_code == 404 and r.json()["detail"][0]["type"] == "not_found", r.text
        x, y, z = centre
        answer = httpx.get(f"{server.base}{API}/locate", params={"x": x, "y": y, "z": z}).json()
        assert answer["pending"] == [key], answer  # its parent serves while it renders
        wait_for(events, lambda e: e["type"] == "node_ready" and e["key"] == key, 120)
        r = httpx.get(f"{server.base}{API}/nodes/{key}/maps",
                      params={"light": light, "encoding": "rgbe8"})
        assert r.status_code == 200
        log = (store / f"serve_{server.port}.log").read_text()  # this server's, while it runs
    assert f"node {key} (light {light}): its map file is damaged" in log
    assert "Traceback" not in log


def test_a_damaged_published_file_is_never_served_and_is_published_again(cornell_store,
                                                                        tmp_path):
    """A published PNG with a flipped byte and a truncated published EXR, on disk behind a farm
    that has not read them yet: neither is served (under an immutable name a CDN would keep
    for ever); both are removed, logged, and published again from the node's intact maps."""
    store = tmp_path / "store"
    shutil.copytree(cornell_store[0], store)
    with FarmServer(store, workers=0) as server:  # publishes what it serves
        answer = httpx.get(f"{server.base}{API}/locate", params={"x": 0.0, "y": 0.0,
                                                                 "z": 1.0}).json()
        png_url = answer["served"]["url"]
        exr_url = png_url.replace(".png", ".exr")
        good = {u: httpx.get(server.base + u).content for u in (png_url, exr_url)}
    png = store / "published" / png_url[len("/maps/"):]
    exr = store / "published" / exr_url[len("/maps/"):]
    data = bytearray(png.read_bytes())
    data[len(data) // 2] ^= 0x55  # one flipped byte
    damages = {png_url: (png, bytes(data)), exr_url: (exr, exr.read_bytes()[:4000])}  # truncated
    for url, (path, damaged) in damages.items():  # one at a time: republishing writes both
        path.write_bytes(damaged)
        with FarmServer(store, workers=0) as server:
            r = httpx.get(server.base + url)
            assert r.status_code == 200 and r.content == good[url], url
            assert "immutable" in r.headers["cache-control"]
            log = (store / f"serve_{server.port}.log").read_text()
        assert f"{path} is damaged (it does not decode); removed, published again" in log, log
        assert path.read_bytes() == good[url] and "Traceback" not in log
