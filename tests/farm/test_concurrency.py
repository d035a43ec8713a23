"""The farm under concurrent load, for real: a server on loopback, real bpy workers, real clients.

Each test is bounded in time and asserts that every request was answered: the deadlock the
old nested locks allowed (a locate and a light change at once froze the server) cannot come
back unnoticed.
"""

import shutil
import signal
import threading
import time

import httpx
import pytest

from addon.core.store import BAKED, Store

from helpers import FarmServer

API = "/api/v1"
CORNER_POSITIONS = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (0.5, 1.5)]


@pytest.fixture
def baked_copy(cornell_store, tmp_path):
    out = tmp_path / "store"
    shutil.copytree(cornell_store[0], out)
    return out


def put(server, client, **body):
    return client.put(f"{server.base}{API}/lights/ceiling_light", json=body, timeout=30)


def test_locates_light_changes_and_renders_at_once_all_get_answers(baked_copy):
    answered, errors, slowest = [], [], [0.0]
    stop = threading.Event()

    def run(fn):
        with httpx.Client() as client:
            i = 0
            while not stop.is_set():
                t0 = time.perf_counter()
                try:
                    r = fn(client, i)
                    if r.status_code >= 500:
                        errors.append(f"{r.status_code} {r.text[:200]}")
                    answered.append(r.status_code)
                except httpx.HTTPError as err:
                    errors.append(repr(err))
                slowest[0] = max(slowest[0], time.perf_counter() - t0)
                i += 1

    with FarmServer(baked_copy, "--task-timeout", "120", "--locate-rate", "0",
                    "--write-rate", "0") as farm:
        def locate(client, i):
            x, y, z = CORNER_POSITIONS[i % len(CORNER_POSITIONS)]
            return client.get(f"{farm.base}{API}/locate", params={"x": x, "y": y, "z": z},
                              timeout=30)

        def change(client, i):
            time.sleep(0.2)
            return put(farm, client, energy=10.0 + i % 7)

        def recolour(client, i):
            time.sleep(0.3)
            return put(farm, client, color=[1.0, 0.5 + 0.05 * (i % 5), 0.5])

        threads = [threading.Thread(target=run, args=(fn,)) for fn in
                   (locate, locate, locate, change, recolour)]
        for t in threads:
            t.start()
        time.sleep(15)
        stop.set()
        for t in threads:
            t.join(60)
        assert not any(t.is_alive() for t in threads), "a client hung: the server froze"
        stats = httpx.get(f"{farm.base}{API}/stats", timeout=10).text
        renders = float(next(line.split()[1] for line in stats.splitlines()
                             if line.startswith("gimap_renders_total ")))
        t0 = time.perf_counter()
        farm.stop(signal.SIGTERM)
        assert time.perf_counter() - t0 < 20, "SIGTERM did not stop the server"
    assert not errors, errors[:5]
    assert len(answered) > 100 and slowest[0] < 30
    assert renders >= 1  # real renders ran meanwhile


def test_quick_light_changes_compose_every_baked_node_is_re_rendered(baked_copy):
    with Store(baked_copy) as store:
        baked = {n.key for n in store.nodes()
                 if store.status(n.key, store.meta["light_key"]) == BAKED}
    assert len(baked) == 9
    with FarmServer(baked_copy, "--light-change-tolerance", "0") as farm, httpx.Client() as c:
        put(farm, c, energy=30.0)
        time.sleep(0.3)  # a slider being dragged: the first change's work has started
        final = put(farm, c, energy=5.0).json()["light_key"]
        deadline = time.time() + 240
        while time.time() < deadline:
            with Store(baked_copy) as store:
                fresh = {k for k in baked if store.status(k, final) == BAKED}
            if fresh == baked:
                break
            time.sleep(1.0)
    assert fresh == baked, f"{len(fresh)} of {len(baked)} nodes have maps for the final light"


def test_concurrent_changes_of_different_fields_all_land(baked_copy):
    energies = [float(e) for e in range(1, 21)]
    colours = [[1.0, 0.04 * i, 0.5] for i in range(1, 21)]
    with FarmServer(baked_copy, "--write-rate", "0", workers=0) as farm:
        def send(field, values):
            with httpx.Client() as c:
                for v in values:
                    assert put(farm, c, **{field: v}).status_code == 200

        threads = [threading.Thread(target=send, args=a) for a in
                   (("energy", energies), ("color", colours))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        light = httpx.get(f"{farm.base}{API}/lights").json()["lights"]["ceiling_light"]
    assert light["energy"] == energies[-1]
    assert light["color"] == pytest.approx(colours[-1])
