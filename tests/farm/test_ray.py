"""The Ray backend for real: actors holding a loaded scene render on-demand nodes.

First a farm that starts Ray on loopback by itself; then a two-node cluster on this machine
(ray.cluster_utils.Cluster) where the node running a render is removed mid-render: the task
completes on the other node, nothing is lost and no partial map is left.
"""

import time

import httpx
import pytest
from websockets.sync.client import connect

from addon.core.store import BAKED, Store

from helpers import FarmServer, free_port, metric, run_farm, wait_for

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.blender

API = "/api/v1"
POSITION = {"x": -0.5, "y": -0.5, "z": 0.5}


def bake_cold(blend, out, *extra):
    run_farm("bake", blend, "--out", out, "--depth", "1", "--no-denoise", "--no-prebake",
             *(extra if "--res" in extra else ("--res", "16", *extra)), check=True)
    return out


def next_ready(events, key, quality="final", timeout=240):
    return wait_for(events, lambda e: e["type"] == "node_ready" and e["key"] == key
                    and e["quality"] == quality, timeout)



def test_a_farm_with_the_ray_backend_renders_through_actors(cornell_blend, tmp_path):
    out = bake_cold(cornell_blend, tmp_path / "store", "--samples", "8")
    # Without --ray-address the farm starts a Ray of its own: it never joins a cluster nobody
    # named on its command line (RAY_ADDRESS would make ray.init try this dead one).
    with FarmServer(out, "--backend", "ray", timeout=180,
                    env={"RAY_ADDRESS": f"127.0.0.1:{free_port()}"}) as farm:
        assert httpx.get(f"{farm.base}{API}/scene").json()["backend"] == "ray"
        with connect(f"ws://127.0.0.1:{farm.port}{API}/events") as events:
            events.recv(timeout=10)
            assert httpx.get(f"{farm.base}{API}/locate", params=POSITION).json()["pending"] == [1]
            ready = next_ready(events, 1)
        assert httpx.get(farm.base + ready["url"]).status_code == 200
        workers = httpx.get(f"{farm.base}{API}/workers").json()["workers"]
        assert workers and workers[0]["backend"] == "ray" and "actor" in workers[0]["worker"]
        assert workers[0]["threads"] == 1  # by default a core, the one CPU its actor reserves
        assert metric(farm, "renders_total") >= 1
        log = (out / f"serve_{farm.port}.log").read_text()
    # Its own Ray answers only clients holding the token it generated.
    assert "Ray started" in log and "(authentication: token)" in log


@pytest.fixture
def two_node_cluster():
    from ray.cluster_utils import Cluster
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    nodes = [cluster.add_node(num_cpus=1) for _ in range(2)]
    cluster.wait_for_nodes()
    yield cluster, nodes
    cluster.shutdown()


def test_a_render_node_removed_mid_render_loses_nothing(cornell_blend, tmp_path,
                                                        two_node_cluster):
    cluster, nodes = two_node_cluster
    # 32 px at 512 samples: the final render takes seconds, long enough to pull its node away
    # (the 8-sample preview comes first and says when it has started).
    out = bake_cold(cornell_blend, tmp_path / "store", "--samples", "512", "--noise-threshold",
                    "0", "--res", "32", "--coarse-sample-factor", "1")
    with FarmServer(out, "--backend", "ray", "--ray-address", cluster.address,
                    timeout=180) as farm, \
            connect(f"ws://127.0.0.1:{farm.port}{API}/events") as events:
        events.recv(timeout=10)
        deadline = time.time() + 120
        while not httpx.get(f"{farm.base}{API}/workers").json()["workers"]:
            assert time.time() < deadline, "no actor started"
            time.sleep(0.5)
        httpx.get(f"{farm.base}{API}/locate", params=POSITION)
        next_ready(events, 1, quality="preview")  # the final render is running now
        busy = httpx.get(f"{farm.base}{API}/workers").json()["workers"][0]["node"]
        victim = next(n for n in nodes if n.node_id == busy)
        cluster.remove_node(victim)
        ready = next_ready(events, 1)  # retried on the node that is left
        workers = httpx.get(f"{farm.base}{API}/workers").json()["workers"]
        assert workers[0]["node"] != busy
        assert metric(farm, "worker_restarts_total") >= 1
        assert httpx.get(farm.base + ready["url"]).status_code == 200
    with Store(out) as store:
        light = store.meta["light_key"]
        assert store.status(1, light) == BAKED and store.failure(1, light) is None
        assert store.read_map(1, light).gi.shape == (6, 32, 32, 3)
    assert not list(out.rglob("*.tmp")), "a partial file was left"


def test_an_unreachable_cluster_is_one_clear_error(cornell_store):
    proc = run_farm("serve", "--store", cornell_store[0], "--backend", "ray", "--ray-address",
                    f"127.0.0.1:{free_port()}", timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "no Ray cluster answers at 127.0.0.1:" in proc.stderr.strip().splitlines()[-1]
