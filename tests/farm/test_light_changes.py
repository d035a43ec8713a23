"""Every visitor sees the same light, in order (issue 27): light changes from many clients at
once are made one at a time, announced in that order with a sequence number, and a change the
store cannot record is not made at all. A real server (no workers: no render is needed)."""

import json
import resource
import shutil
import threading
import time

import httpx
import pytest
from websockets.sync.client import connect

from addon.core.lightkey import light_key
from addon.core.store import Store

from helpers import FarmServer, run_farm

API = "/api/v1"
LIGHT = "ceiling_light"


@pytest.fixture
def store(cornell_store, tmp_path):
    out = tmp_path / "store"
    shutil.copytree(cornell_store[0], out)
    return out


def events_url(server):
    return server.base.replace("http", "ws") + f"{API}/events"


def light_events(ws, n, timeout=30):
    got = []
    while len(got) < n:
        event = json.loads(ws.recv(timeout=timeout))
        if event["type"] == "light_changed":
            got.append(event)
    return got


def test_concurrent_changes_are_announced_in_the_order_they_were_made(store):
    with FarmServer(store, "--write-rate", "0", workers=0) as server, \
            connect(events_url(server)) as ws:
        hello = json.loads(ws.recv(timeout=10))
        assert hello["type"] == "hello" and hello["seq"] == 0
        assert hello["lights"] == httpx.get(server.base + f"{API}/lights").json()["lights"]
        answers = []

        def put(energy):
            r = httpx.put(server.base + f"{API}/lights/{LIGHT}", json={"energy": energy},
                          timeout=30)
            assert r.status_code == 200, r.text
            answers.append(r.json())
        threads = [threading.Thread(target=put, args=(10.0 + i,)) for i in range(12)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        events = light_events(ws, 12)
        assert [e["seq"] for e in events] == list(range(1, 13))  # in order, none lost
        for e in events:  # each one state: its key is its lights' key
            assert e["light_key"] == light_key(e["lights"])
        # Each answer is the state its change made, announced under the same number.
        by_seq = {e["seq"]: e for e in events}
        for a in answers:
            assert by_seq[a["seq"]]["light_key"] == a["light_key"]
            assert by_seq[a["seq"]]["lights"] == a["lights"]
        now = httpx.get(server.base + f"{API}/lights").json()
        assert now["light_key"] == events[-1]["light_key"]
        with connect(events_url(server)) as late:  # a viewer (re)connecting is told the state
            hello = json.loads(late.recv(timeout=10))
        assert (hello["seq"], hello["light_key"], hello["lights"]) == \
            (12, now["light_key"], now["lights"])


def test_a_change_the_store_cannot_record_is_not_made(store):
    """A full disk (the server may write files of 48 KiB at most: its WAL fills after a few
    changes): the answer is a 503 naming what failed, and memory, events and a restart keep the
    last change that was made."""
    for extra in store.glob("store.sqlite-*"):
        extra.unlink()

    def small_disk():
        resource.setrlimit(resource.RLIMIT_FSIZE, (48 * 1024, 48 * 1024))
    made, refused = [], None
    with FarmServer(store, "--write-rate", "0", "--heat-flush-seconds", "3600", workers=0,
                    preexec_fn=small_disk) as server, connect(events_url(server)) as ws:
        json.loads(ws.recv(timeout=10))  # hello
        for i in range(40):
            before = httpx.get(server.base + f"{API}/lights").json()
            r = httpx.put(server.base + f"{API}/lights/{LIGHT}", json={"energy": 20.0 + i},
                          timeout=60)
            if r.status_code == 200:
                made.append(r.json())
                continue
            refused = r
            break
        assert refused is not None, "the store never filled"
        assert refused.status_code == 503, refused.text
        detail = refused.json()["detail"][0]
        assert detail["type"] == "service_unavailable" and "nothing changed" in detail["msg"]
        assert httpx.get(server.base + f"{API}/lights").json() == before
        events = light_events(ws, len(made))
        assert [e["light_key"] for e in events] == [m["light_key"] for m in made]
        with pytest.raises(TimeoutError):  # and no event for the change that was not made
            light_events(ws, 1, timeout=1)
        assert httpx.get(server.base + f"{API}/scene").status_code == 200  # still serving
    with FarmServer(store, workers=0) as server:  # restarted with room: the last change made
        assert httpx.get(server.base + f"{API}/lights").json()["light_key"] == \
            (made[-1]["light_key"] if made else before["light_key"])


CHANGE_S = 1.5


def test_new_places_are_rendered_while_the_lights_keep_changing(cornell_blend, tmp_path):
    """A light change re-renders every node that has maps, the root first: with changes
    coming faster than that takes, the places visitors stand in must still get theirs
    (farm/tasks.py: visitors' work between refreshes). One worker; a change every CHANGE_S
    seconds: faster than the re-render of every node with maps (about 15 renders), slower than
    one render. (A task is for the light state it was queued under: when the lights change
    faster than one render takes, a visitor's task is outdated before a worker takes it and is
    asked for again by the next request, so nothing completes; on this machine a render takes
    0.6 to 0.8 s, and a change every 0.5 s starved the visitors at the commit before this one
    too. The dynamic lights' bases of issue 29 make such intensity changes render nothing.)"""
    store = tmp_path / "store"
    run_farm("bake", cornell_blend, "--out", store, "--depth", "2", "--levels", "1", "--res",
             "16", "--samples", "8", "--no-denoise", check=True)
    with Store(store) as st:  # new places: leaves in open air (the top layer) with no maps
        tree, light = st.tree, st.meta["light_key"]
        cells = [k for k in tree.level_keys(2) if not st.is_baked(int(k), light)
                 and tree.node_centre(int(k))[2] > tree.bounds_min[2] + 0.7 * tree.size[2]]
        leaves = [tuple(tree.node_centre(int(k))) for k in cells[::max(1, len(cells) // 4)][:4]]
    with FarmServer(store, "--write-rate", "0", "--locate-rate", "0", "--no-progressive",
                    workers=1, timeout=120) as server, connect(events_url(server)) as ws:
        ws.recv(timeout=10)
        stop = threading.Event()

        def change_lights():  # each change a light state never seen: everything re-renders
            energy = 20.0
            while not stop.wait(CHANGE_S):
                energy += 1.0
                httpx.put(server.base + f"{API}/lights/{LIGHT}", json={"energy": energy},
                          timeout=30)

        changer = threading.Thread(target=change_lights)
        changer.start()
        try:
            light_events(ws, 2)  # the lights are changing before anyone arrives
            wanted = {httpx.get(server.base + f"{API}/locate",
                                params=dict(zip("xyz", p))).json()["leaf"] for p in leaves}
            rendered, refreshed = set(), []
            deadline = time.monotonic() + 60
            while rendered != wanted and time.monotonic() < deadline:
                for p in leaves:  # the visitors stay where they are
                    httpx.get(server.base + f"{API}/locate", params=dict(zip("xyz", p)))
                try:
                    event = json.loads(ws.recv(timeout=0.2))
                except TimeoutError:
                    continue
                if event["type"] == "node_ready" and event["key"] in wanted:
                    rendered.add(event["key"])
                elif event["type"] == "node_ready":
                    refreshed.append(event["key"])
        finally:
            stop.set()
            changer.join(30)
    # Measured: 4 new places among 1 other render; before the policy 66 other renders (the
    # root and its children, light state after light state) came first.
    assert rendered == wanted and len(refreshed) <= 3 * len(wanted), (rendered, wanted,
                                                                      refreshed)
