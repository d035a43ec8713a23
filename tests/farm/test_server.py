"""The farm for real: server on loopback, spawned bpy workers rendering the Cornell box.

One module-scoped store set up with --no-prebake (nothing baked: a cold start), 16 px faces.
"""

import json
import os
import signal
import time

import cv2
import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from addon.core.store import BAKED, Store

from support import transport
from helpers import FarmServer, metric, run_farm, wait_for

API = "/api/v1"
POSITION = (-0.5, -0.5, 0.5)  # in front of the short block, away from the tall one
SETTINGS = ("--depth", "1", "--res", "16", "--samples", "8", "--no-denoise")


@pytest.fixture(scope="module")
def cold_store(cornell_blend, tmp_path_factory):
    out = tmp_path_factory.mktemp("farm") / "store"
    run_farm("bake", cornell_blend, "--out", out, *SETTINGS, "--no-prebake", check=True)
    return out


@pytest.fixture(scope="module")
def farm(cold_store):
    with FarmServer(cold_store, "--heat-flush-seconds", "0.5", "--max-renders", "3",
                    "--locate-rate", "0", "--write-rate", "0") as server:  # fuzzed: no limits
        yield server


def locate(server, pos=POSITION, **params):
    x, y, z = pos
    return httpx.get(f"{server.base}{API}/locate", params={"x": x, "y": y, "z": z, **params},
                     timeout=10)


def walk_to_leaf(server, events, light=None):
    """Locate until the leaf is served fresh, waiting for each node-ready event between."""
    served = []
    for _ in range(6):
        answer = locate(server).json()
        if answer["served"]:
            served.append((answer["served"]["key"], answer["served"]["fresh"]))
        if answer["served"] and answer["served"]["key"] == answer["leaf"] \
                and answer["served"]["fresh"]:
            return answer, served
        pending = answer["pending"]
        assert pending, answer
        wait_for(events, lambda e: e["type"] == "node_ready" and e["key"] == pending[-1])
    raise AssertionError(f"never reached the leaf: {served}")


def test_cold_start_renders_the_root_first_then_the_leaf(farm):
    with connect(f"ws://127.0.0.1:{farm.port}{API}/events") as events:
        assert json.loads(events.recv(timeout=10))["type"] == "hello"
        first = locate(farm).json()
        assert first["served"] is None and first["pending"] == [1]
        answer, served = walk_to_leaf(farm, events)
    assert served[0] == (1, True) and answer["served"]["key"] == answer["leaf"]
    assert answer["served"]["level"] == 1
    again = locate(farm).json()
    assert again["served"]["key"] == answer["leaf"]
    assert metric(farm, "heat_hits_total") >= 1  # from the heat table: operators read it there


def test_progressive_refinement_sends_a_preview_then_the_final_maps(farm):
    with connect(f"ws://127.0.0.1:{farm.port}{API}/events") as events:
        events.recv(timeout=10)
        other = (0.5, 0.5, 1.5)  # a leaf nobody asked for yet
        answer = locate(farm, other).json()
        if answer["pending"] == [1]:  # run alone: the store is cold
            wait_for(events, lambda e: e["type"] == "node_ready" and e["key"] == 1
                     and e["quality"] == "final")
            answer = locate(farm, other).json()
        leaf = answer["leaf"]
        assert answer["pending"] == [leaf], answer
        preview = wait_for(events, lambda e: e["type"] == "node_ready" and e["key"] == leaf)
        assert preview["quality"] == "preview"
        final = wait_for(events, lambda e: e["type"] == "node_ready" and e["key"] == leaf)
    assert final["quality"] == "final" and final["url"] != preview["url"]
    a, b = (httpx.get(farm.base + e["url"], timeout=10) for e in (preview, final))
    # Each version is its own immutable file: the preview's URL keeps the preview's bytes.
    for r in (a, b):
        assert r.status_code == 200 and "immutable" in r.headers["cache-control"]
    assert a.content != b.content
    assert locate(farm, other).json()["served"]["url"] == final["url"]
    assert metric(farm, "previews_total") >= 1


def test_maps_are_served_with_cache_headers_and_decode(farm):
    answer = locate(farm).json()
    url = farm.base + answer["served"]["url"]
    r = httpx.get(url, timeout=10)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert "immutable" in r.headers["cache-control"]
    assert httpx.get(url, headers={"If-None-Match": r.headers["etag"]}).status_code == 304
    maps = transport.decode(r.content, "rgbe8")
    assert maps.gi.shape == (6, 16, 16, 3) and np.all(np.isfinite(maps.depth))
    exr = httpx.get(url.replace(".png", ".exr"), timeout=10)
    assert exr.status_code == 200 and exr.content[:4] == b"\x76\x2f\x31\x01"


def test_around_answers_the_cells_around_a_camera_with_their_nodes(farm):
    """The blended warp's batch over HTTP: the camera's locate answer, the level, every cell of
    the rings with the index of the node serving it, and maps each node's URL gives."""
    from addon.core import neighbourhood
    from addon.core.octree import Octree
    manifest = httpx.get(f"{farm.base}{API}/scene", timeout=10).json()
    tree = Octree(manifest["bounds"]["min"], manifest["bounds"]["max"], manifest["depth"])
    x, y, z = POSITION
    answer = httpx.get(f"{farm.base}{API}/around", params={"x": x, "y": y, "z": z},
                       timeout=10).json()
    assert answer["leaf"] == locate(farm).json()["leaf"]
    level = answer["level"]
    assert level == (answer["served"]["level"] if answer["served"] else 0)
    rings = neighbourhood.around(tree, POSITION, level)
    assert [c for c, _ in answer["cells"]] == [int(k) for r in rings for k in r]
    assert all(-1 <= i < len(answer["nodes"]) for _, i in answer["cells"])
    for node in answer["nodes"]:
        r = httpx.get(f"{farm.base}{node['url']}", timeout=10)
        assert r.status_code == 200 and r.content[:4] == b"\x89PNG"


def test_manifest_and_glb(farm):
    m = httpx.get(f"{farm.base}{API}/scene").json()
    assert m["depth"] == 1 and m["resolution"] == 16 and m["rendering"]
    assert m["three_matrix"][1] == [0.0, 0.0, 1.0, 0.0]
    assert "ceiling_light" in m["lights"]
    assert httpx.get(farm.base + m["gltf_url"]).content[:4] == b"glTF"
    # The view transform's table (addon/core/view_lut.py): 8-bit RGB, size x size^2.
    from addon.core import view_lut
    assert m["view"] == {"url": "/view.png", "size": view_lut.SIZE,
                         "stops": [view_lut.LO, view_lut.HI]}
    r = httpx.get(farm.base + m["view"]["url"])
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    table = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert table.shape == (view_lut.SIZE ** 2, view_lut.SIZE, 3) and table.dtype == np.uint8


def test_light_change_serves_stale_then_fresh(farm):
    walk_to_leaf(farm, connect(f"ws://127.0.0.1:{farm.port}{API}/events"))
    with connect(f"ws://127.0.0.1:{farm.port}{API}/events") as events:
        events.recv(timeout=10)
        r = httpx.put(f"{farm.base}{API}/lights/ceiling_light", json={"energy": 20.0,
                                                                        "color": [1, 0.5, 0.5]})
        assert r.status_code == 200
        new = r.json()["light_key"]
        wait_for(events, lambda e: e["type"] == "light_changed" and e["light_key"] == new)
        stale = locate(farm).json()
        assert stale["light_key"] == new
        assert stale["served"] is not None and not stale["served"]["fresh"]
        wait_for(events, lambda e: e["type"] == "node_ready" and e["key"] == stale["leaf"]
                 and e["light_key"] == new)
    fresh = locate(farm).json()
    assert fresh["served"]["fresh"] and fresh["served"]["light_key"] == new
    old_leaf = transport.decode(httpx.get(farm.base + stale["served"]["url"]).content, "rgbe8")
    new_leaf = transport.decode(httpx.get(farm.base + fresh["served"]["url"]).content, "rgbe8")
    # A dimmer, redder light: less GI, and more red than green than before.
    assert new_leaf.gi.astype(float).mean() < old_leaf.gi.astype(float).mean()


def kill_workers(server, tries=20):
    """SIGKILL the live workers; one may be recycling (--max-renders) and gone before the kill."""
    for _ in range(tries):
        killed = []
        for pid in server.worker_pids():
            try:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            except ProcessLookupError:
                pass
        if killed:
            return killed
        time.sleep(0.1)
    raise AssertionError("no live worker to kill")


def test_a_killed_worker_is_replaced_and_its_task_completes(farm):
    # A worker that has started (on a loaded machine the farm answers before its worker does).
    deadline = time.time() + 120
    while not (farm.worker_pids() and httpx.get(f"{farm.base}{API}/workers").json()["workers"]):
        assert time.time() < deadline, "no worker started"
        time.sleep(0.2)
    with connect(f"ws://127.0.0.1:{farm.port}{API}/events") as events:
        events.recv(timeout=10)
        httpx.put(f"{farm.base}{API}/lights/ceiling_light", json={"energy": 45.0})
        time.sleep(0.3)  # the worker has taken the first re-render task (or finished it)
        killed = kill_workers(farm)
        # Work after the kill whatever the worker was doing (tiny renders may all be done, or the
        # kill may hit a worker recycling or starting): a second change.
        r = httpx.put(f"{farm.base}{API}/lights/ceiling_light", json={"energy": 47.0})
        new = r.json()["light_key"]
        # Locate until the leaf is served fresh: on a cold store (this test alone) a locate
        # queues the next node down its path, not the leaf.
        answer, _ = walk_to_leaf(farm, events)
    assert answer["served"]["light_key"] == new
    assert set(farm.worker_pids()).isdisjoint(killed)
    deadline = time.time() + 30
    while time.time() < deadline and metric(farm, "worker_restarts_total") < 1:
        time.sleep(0.2)
    assert metric(farm, "worker_restarts_total") >= 1
    with Store(farm.store) as store:  # every baked map under its final name is complete
        for path in store.root.glob("maps/*/*/*.exr"):
            assert store.read_map(int(path.stem), path.parts[-3]).gi.shape[0] == 6


BAD_REQUESTS = [
    ("get", "/locate", {"x": "nan", "y": 0, "z": 0}, 422, "x"),
    ("get", "/locate", {"x": "inf", "y": 0, "z": 0}, 422, "x"),
    ("get", "/locate", {"x": 50.0, "y": 0, "z": 0}, 422, "x"),
    ("get", "/locate", {"x": 0, "y": 0}, 422, "z"),
    ("get", "/locate", {"x": 0, "y": 0, "z": 1, "light": "../../etc/passwd"}, 422, "light"),
    ("get", "/locate", {"x": 0, "y": 0, "z": 1, "light": "0123456789abcdef"}, 404, "light"),
    ("get", "/around", {"x": 0, "y": 0, "z": 1, "light": "0123456789abcdef"}, 404, "light"),
    ("get", "/around", {"x": "nan", "y": 0, "z": 0}, 422, "x"),
    ("get", "/around", {"x": 0, "y": 0, "z": 1, "level": 99}, 422, "level"),
    ("get", "/around", {"x": 0, "y": 0, "z": 1, "level": -1}, 422, "level"),
    ("get", "/nodes/0/maps", {"light": "0" * 16}, 422, "key"),
    ("get", "/nodes/2/maps", {"light": "0" * 16}, 404, "key"),  # no level tag: no such node
    ("get", "/nodes/abc/maps", {"light": "0" * 16}, 422, "key"),
    ("get", "/nodes/512/maps", {"light": "0" * 16}, 404, "key"),
    ("get", "/nodes/1/maps", {"light": "0" * 16}, 404, "key"),
    ("get", "/nodes/1/maps", {"light": "0" * 16, "encoding": "gif"}, 422, "encoding"),
    ("get", f"/nodes/{1 << 60}/maps", {"light": "0" * 16}, 422, "key"),
]


@pytest.mark.parametrize("method, path, params, status, field", BAD_REQUESTS,
                         ids=[f"{b[1]}-{b[2]}" for b in BAD_REQUESTS])
def test_bad_queries_get_a_4xx_naming_the_field(farm, method, path, params, status, field):
    r = httpx.request(method, f"{farm.base}{API}{path}", params=params, timeout=10)
    assert r.status_code == status, r.text
    locs = [str(part) for d in r.json()["detail"] for part in d["loc"]]
    assert any(field in part for part in locs), r.text


def test_random_light_keys_queue_nothing(farm):
    """A visitor asking for light keys the farm never had cannot fill the render queue (issue
    27: 12,000 such calls once filled it and real visitors got nothing queued)."""
    import secrets
    before = metric(farm, "queue_depth")
    with httpx.Client(base_url=farm.base, timeout=10) as client:
        for i in range(200):
            light = secrets.token_hex(8)
            x, y, z = POSITION
            for path in ("locate", "around"):
                r = client.get(f"{API}/{path}", params={"x": x + i * 1e-4, "y": y, "z": z,
                                                       "light": light})
                assert r.status_code == 404 and r.json()["detail"][0]["type"] == "not_found"
    assert metric(farm, "queue_depth") <= before


@pytest.mark.parametrize("name, body, status, field", [
    ("nope", {"energy": 1.0}, 404, "name"),
    ("ceiling_light", {"energy": -1.0}, 422, "energy"),
    ("ceiling_light", {"energy": 1e12}, 422, "energy"),
    ("ceiling_light", {"color": [1, 2, 3]}, 422, "color"),
    ("ceiling_light", {"location": [0, 0]}, 422, "location"),
    ("ceiling_light", {"location": [1e9, 0, 0]}, 422, "location"),
    ("ceiling_light", {"wattage": 3}, 422, "wattage"),
    ("ceiling_light", {"on": "maybe"}, 422, "on"),
])
def test_bad_light_changes_get_a_4xx_and_change_nothing(farm, name, body, status, field):
    before = httpx.get(f"{farm.base}{API}/lights").json()
    r = httpx.put(f"{farm.base}{API}/lights/{name}", json=body, timeout=10)
    assert r.status_code == status, r.text
    assert any(field in str(part) for d in r.json()["detail"] for part in d["loc"]), r.text
    assert httpx.get(f"{farm.base}{API}/lights").json() == before


@pytest.mark.parametrize("body, field", [
    ('{"energy": NaN}', "energy"), ('{"energy": Infinity}', "energy"),
    ('{"energy": -Infinity}', "energy"), ('{"energy": 1e400}', "energy"),
    ('{"location": [0, NaN, 0]}', "location"), ('{"color": [1, 1, Infinity]}', "color"),
    ('{"energy": "5"}', "energy"), ('{"on": 0}', "on"), ("{not json", "body"),
])
def test_non_finite_and_mistyped_json_gets_a_422_naming_the_field(farm, body, field):
    """JSON's NaN and Infinity literals (and 1e400) parse to non-finite floats: the answer
    names the field and is itself valid JSON (the old handler echoed the float and failed)."""
    before = httpx.get(f"{farm.base}{API}/lights").json()
    r = httpx.put(f"{farm.base}{API}/lights/ceiling_light", content=body,
                  headers={"content-type": "application/json"}, timeout=10)
    assert r.status_code in (400, 422), r.text
    detail = json.loads(r.text, parse_constant=lambda c: pytest.fail(f"{c} in the answer"))[
        "detail"]  # strict JSON: no NaN or Infinity in the answer
    assert all({"loc", "msg", "type"} <= set(d) for d in detail)
    assert any(field in str(part) for d in detail for part in d["loc"]), detail
    assert httpx.get(f"{farm.base}{API}/lights").json() == before


def test_oversized_bodies_are_refused(farm):
    big = {"energy": 1.0, "pad": "x" * 20000}
    r = httpx.put(f"{farm.base}{API}/lights/ceiling_light", json=big, timeout=10)
    assert r.status_code == 413



def test_workers_are_recycled_after_max_renders(farm):
    assert metric(farm, "renders_total") > 3  # earlier tests rendered more than one worker's share
    assert metric(farm, "worker_recycles_total") >= 1


def test_a_task_that_always_times_out_is_given_up_for_now_never_blocklisted(cornell_blend,
                                                                           tmp_path):
    """A timeout is the worker's loss, not the node's failure (issue 27): retried elsewhere,
    given up for now after MAX_LOSSES, never blocklisted; the next visit asks again."""
    from farm.tasks import MAX_LOSSES
    out = tmp_path / "store"
    run_farm("bake", cornell_blend, "--out", out, *SETTINGS, "--no-prebake", check=True)
    with FarmServer(out, "--task-timeout", "0.01") as server:
        assert locate(server).json()["pending"] == [1]
        deadline = time.time() + 150
        while metric(server, "worker_losses_total") < MAX_LOSSES + 1 and time.time() < deadline:
            time.sleep(0.5)
        assert metric(server, "worker_losses_total") == MAX_LOSSES + 1  # each attempt killed
        assert metric(server, "worker_restarts_total") >= MAX_LOSSES + 1
        assert metric(server, "render_failures_total") == 0
        assert httpx.get(f"{server.base}{API}/failures").json()["blocked"] == []
        assert metric(server, "blocked_nodes") == 0
        assert locate(server).json()["pending"] == [1]  # asked for again
    with Store(out) as store:
        assert store.failure(1, store.meta["light_key"]) is None  # nothing against the node


def test_each_worker_renders_with_its_share_of_the_cores(farm):
    """--threads-per-worker's default: the cores shared among the workers (one here), never
    every worker taking every core."""
    deadline = time.time() + 60
    while not (workers := httpx.get(f"{farm.base}{API}/workers").json()["workers"]):
        assert time.time() < deadline, "no live worker"
        time.sleep(0.2)  # one may be recycling (--max-renders)
    assert [w["threads"] for w in workers] == [max(1, os.cpu_count() // len(workers))]


def test_stats_are_prometheus_text(farm):
    text = httpx.get(f"{farm.base}{API}/stats").text
    from prometheus_client.parser import text_string_to_metric_families
    samples = {s.name for f in text_string_to_metric_families(text) for s in f.samples}
    for name in ("locates_total", "heat_hits_total", "heat_hit_rate", "queue_depth",
                 "render_seconds_total", "worker_restarts_total", "blocked_nodes"):
        assert f"gimap_{name}" in samples


def test_schemathesis_finds_no_server_error(farm, tmp_path):
    import subprocess
    import sys
    proc = subprocess.run(
        [os.path.join(os.path.dirname(sys.executable), "schemathesis"), "run",
         f"{farm.base}{API}/openapi.json", "--checks", "all", "-n", "40",
         "--generation-deterministic", "--request-timeout", "20"],
        capture_output=True, text=True, timeout=600, cwd=tmp_path)  # its cache stays out of the tree
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]


def test_every_operation_has_its_own_operation_id(farm):
    spec = httpx.get(f"{farm.base}{API}/openapi.json", timeout=10).json()
    ids = [op["operationId"] for ops in spec["paths"].values() for op in ops.values()
           if isinstance(op, dict) and "operationId" in op]
    assert len(ids) == len(set(ids)), sorted(i for i in ids if ids.count(i) > 1)
    assert "scene_api_v1_scene_head" in ids and "scene_api_v1_scene_get" in ids


def test_killed_server_restarts_with_maps_and_heat_intact(cold_store, farm):
    # The leaf fresh for the current light (schemathesis, before, changed the lights at random:
    # under load their renders may still be running).
    with connect(f"ws://127.0.0.1:{farm.port}{API}/events") as events:
        events.recv(timeout=10)
        answer, _ = walk_to_leaf(farm, events)
    leaf = answer["leaf"]
    time.sleep(1.0)  # a heat flush (every 0.5 s) has happened
    farm.stop(signal.SIGKILL)
    with Store(cold_store) as store:
        light = store.meta["light_key"]
        heat = store.node(leaf).heat
        baked = {n.key for n in store.nodes() if store.status(n.key, light) == BAKED}
    assert heat >= 3 and baked
    with FarmServer(cold_store) as again:
        answer = locate(again).json()
        assert answer["served"]["key"] == leaf and answer["served"]["fresh"]
    with Store(cold_store) as store:
        assert store.node(leaf).heat > heat
