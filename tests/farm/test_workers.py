"""The supervisor and the writer with a fake backend (no bpy): failures, refusals, blocklist.

The real backends render for real in test_server.py, test_concurrency.py and test_ray.py; here
a fake worker returns chosen results, so each failure path is exercised exactly.
"""

import time

import numpy as np
import pytest

from addon.core import octree as oct
from addon.core import render_task as rt
from addon.core.exr import CubeMaps
from addon.core.octree import Octree
from addon.core.settings import BakeSettings
from addon.core.store import BAKED, Store
from helpers import store_maps
from farm import published
from farm.backends import WorkerLost
from farm.maptree import BLOCK_AFTER_FAILURES, MapTree
from farm.workers import Supervisor
from farm.writer import Writer

TREE = Octree((0, 0, 0), (4, 4, 4), 1)
SETTINGS = BakeSettings(resolution=4, samples=8)
P = np.array([0.5, 0.5, 0.5])


def maps(value=1.0):
    return CubeMaps(np.full((6, 4, 4, 3), value, np.float32), np.ones((6, 4, 4), np.float32))


def good(task, value=1.0):
    return rt.RenderResult(task.key, task.light_key, rt.BAKED, centre=tuple(
        TREE.node_centre(task.key)), settings_json=SETTINGS.to_json(),
        maps=rt.encode_maps(maps(value))[0])


class FakeWorker:
    def __init__(self, backend, slot):
        self.backend, self.ident, self.recycle, self.pid = backend, f"fake {slot}", None, None
        self.closed = False

    def render(self, task, timeout):
        self.backend.seen.append(task)
        outcome = self.backend.script(task)
        if outcome == "die":
            raise WorkerLost("worker died (exit code -9)")
        yield outcome

    def close(self):
        self.closed = True


class FakeBackend:
    name = "fake"

    def __init__(self, script):
        self.script, self.seen, self.started = script, [], 0

    def start_worker(self, slot):
        self.started += 1
        return FakeWorker(self, slot)

    def close(self):
        pass


@pytest.fixture
def farm(tmp_path):
    with Store.create(tmp_path, "fake", TREE, 4) as store:
        light = store.put_light_state({"lamp": {"energy": 1.0}})
        store.set_meta("light_key", light)
        store_maps(store, 1, light, maps(2.0), SETTINGS)
        mt = MapTree(store)
    writer = Writer(tmp_path, mt)
    yield mt, writer
    writer.close()


def run(mt, writer, script, until, timeout=20):
    backend = FakeBackend(script)
    sup = Supervisor(mt, writer, backend, "hash", settings_json=SETTINGS.to_json(),
                     task_timeout=5)
    sup.start()
    deadline = time.time() + timeout
    try:
        while not until(sup, backend) and time.time() < deadline:
            time.sleep(0.02)
    finally:
        sup.stop()
    assert until(sup, backend), "the awaited state never came"
    return sup, backend


def test_a_bad_result_is_refused_and_the_maps_it_had_stay_served(farm):
    mt, writer = farm
    light = mt.light_key
    before = mt.content_hash(1, light)
    bad = good(rt.RenderTask(1, light, {}, "{}", rt.tree_params(TREE)))
    bad.maps = rt.encode_maps(CubeMaps(np.ones((6, 8, 8, 3), np.float32),
                                       np.ones((6, 8, 8), np.float32)))[0]  # 8 px, not 4
    stored = writer.store_result(bad).result()
    assert stored.outcome == rt.FAILED and "refused" in stored.reason
    assert mt.content_hash(1, light) == before and mt.locate(P).served.key == 1
    assert writer.call(lambda s: s.status(1, light)).result() == BAKED
    assert writer.call(lambda s: s.failure(1, light)["attempts"]).result() == 1
    assert writer.refused == 1


def test_a_node_that_keeps_failing_is_blocklisted_and_never_queued_again(farm):
    mt, writer = farm
    leaf = mt.locate(P).leaf
    fail = lambda task: rt.RenderResult(task.key, task.light_key, rt.FAILED, reason="boom")
    sup, backend = run(mt, writer, fail, lambda s, b: mt.blocked(leaf, mt.light_key))
    assert len([t for t in backend.seen if t.key == leaf]) == BLOCK_AFTER_FAILURES
    assert mt.locate(P).pending == [] and mt.blocklist() == [(leaf, mt.light_key, BLOCK_AFTER_FAILURES)]
    assert mt.locate(P).served.key == 1  # its parent still serves it
    assert sup.stats.failures == 1


def test_a_worker_that_fails_three_different_tasks_in_a_row_is_replaced(farm):
    mt, writer = farm
    for x in (0.5, 3.5):
        for y in (0.5, 3.5):
            mt.locate((x, y, 0.5))
    fail = lambda task: rt.RenderResult(task.key, task.light_key, rt.FAILED, reason="boom")
    sup, backend = run(mt, writer, fail, lambda s, b: s.stats.replaced_for_failures >= 1)
    assert backend.started >= 2


def test_a_dead_worker_is_replaced_and_its_task_retried_and_stored(farm):
    mt, writer = farm
    leaf = mt.locate(P).leaf
    attempts = []

    def die_once(task):
        attempts.append(task.key)
        return "die" if len(attempts) == 1 else good(task, 3.0)

    sup, backend = run(mt, writer, die_once, lambda s, b: mt.has_maps(leaf, mt.light_key))
    assert sup.stats.restarts == 1 and backend.started == 2
    content_hash = mt.content_hash(leaf, mt.light_key)
    assert (writer.root / "published" / published.relpath(mt.light_key, leaf, content_hash,
                                                          "rgbe8")).is_file()
    assert oct.key_level(leaf) == 1 and mt.locate(P).served.key == leaf


def test_a_light_change_with_many_baked_nodes_queues_in_bounded_batches(tmp_path):
    from farm.maptree import REFILL_HIGH
    tree = Octree((0, 0, 0), (64, 64, 64), 5)  # 37449 nodes
    with Store.create(tmp_path, "big", tree, 4) as store:
        light = store.put_light_state({"lamp": {"energy": 1.0}})
        store.set_meta("light_key", light)
        keys = [int(k) for level in range(tree.depth + 1) for k in tree.level_keys(level)]
        store.add_nodes(keys)
        store.put_settings(SETTINGS)
        with store.transaction():
            store.db.executemany(
                "INSERT INTO maps (key, light_key, status, settings_hash, updated) VALUES "
                "(?, ?, 'baked', ?, 1.0)", [(k, light, SETTINGS.hash) for k in keys])
        mt = MapTree(store)
    t0 = time.perf_counter()
    mt.set_lights(mt.changed_lights("lamp", {"energy": 2.0})[1])
    seconds = time.perf_counter() - t0
    assert len(mt.queue) == REFILL_HIGH  # bounded; refilled as it drains
    assert mt.queue.take(timeout=0).key == 1  # coarse first among equally cold nodes
    assert seconds < 30  # (measured in tests/bench/bench_lookup.py; here only a hang guard)
