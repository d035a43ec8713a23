"""A farm over a store baked with GI bases (issue 29): an intensity change (energy, colour,
on/off) of a dynamic light renders nothing (every node's maps for the new state are composed
from the bases of its previous maps), and a placement change still renders. A real server with
one real worker (Cycles), on a Cornell box baked at tiny sizes."""

import json
import time

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from addon.core import bases
from addon.core.store import Store

from helpers import FarmServer, metric, run_farm

API = "/api/v1"
LIGHT = "ceiling_light"


@pytest.fixture(scope="module")
def based_store(cornell_blend, tmp_path_factory):
    out = tmp_path_factory.mktemp("based") / "store"
    run_farm("bake", cornell_blend, "--out", out, "--depth", "1", "--levels", "0", "--res", "8",
             "--samples", "8", "--no-denoise", "--bases", check=True)
    with Store(out) as store:
        baked = [n.key for n in store.nodes() if store.is_baked(n.key, store.meta["light_key"])]
    return out, baked



def ready_for(ws, light_key, keys, timeout=120):
    """Wait for node_ready of every key in ``keys`` under ``light_key``."""
    got, deadline = set(), time.monotonic() + timeout
    while got != set(keys) and time.monotonic() < deadline:
        try:
            event = json.loads(ws.recv(timeout=1))
        except TimeoutError:
            continue
        if event["type"] == "node_ready" and event["light_key"] == light_key:
            got.add(event["key"])
    return got


def test_an_intensity_change_renders_nothing_and_a_move_renders_one_basis(based_store,
                                                                         tmp_path):
    import shutil
    store = tmp_path / "store"
    shutil.copytree(based_store[0], store)
    baked = based_store[1]
    assert len(baked) >= 2
    with Store(store) as st:
        first = st.meta["light_key"]
        assert st.keys_by_placement
    with FarmServer(store, "--write-rate", "0", "--no-progressive", workers=1,
                    timeout=120) as server, \
            connect(server.base.replace("http", "ws") + f"{API}/events") as ws:
        ws.recv(timeout=10)  # hello
        for change in ({"energy": 20.0, "color": [1.0, 0.4, 0.1]}, {"on": False}):
            answer = httpx.put(f"{server.base}{API}/lights/{LIGHT}", json=change,
                               timeout=30).json()
            assert answer["light_key"] == first  # the same maps: the viewers scale them
            event = next(e for e in (json.loads(ws.recv(timeout=10)) for _ in range(50))
                         if e["type"] == "light_changed")
            assert all(event["lights"][LIGHT][k] == v for k, v in change.items())
        time.sleep(1.0)
        assert metric(server, "queue_depth") == 0
        assert metric(server, "renders_total") == 0
        # A placement change renders the moved light's basis only; the rest's is carried.
        moved = httpx.put(f"{server.base}{API}/lights/{LIGHT}",
                          json={"on": True, "location": [0.3, 0.0, 1.9]}, timeout=30).json()
        assert moved["light_key"] != first
        assert ready_for(ws, moved["light_key"], baked) == set(baked)
        rendered = metric(server, "renders_total")
        assert rendered >= 1
        assert metric(server, "bases_carried_total") == rendered  # one of two bases each
    with Store(store) as st:
        state = st.light_state(moved["light_key"])
        assert state[LIGHT]["on"] is True and state[LIGHT]["energy"] == 20.0
        for key in baked:
            if not st.is_baked(key, moved["light_key"]):
                continue
            before, after = st.read_map(key, first), st.read_map(key, moved["light_key"])
            np.testing.assert_array_equal(after.bases["rest"], before.bases["rest"])
            assert not np.array_equal(after.bases[LIGHT], before.bases[LIGHT])
            np.testing.assert_allclose(after.gi.astype(np.float32),
                                       bases.compose(after.bases, state), rtol=2e-3, atol=1e-4)
