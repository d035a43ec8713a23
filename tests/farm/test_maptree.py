"""The request flow of the map tree (Algorithm 1) on a store with synthetic maps (no bpy)."""

import numpy as np
import pytest

from addon.core import octree as oct
from addon.core import render_task as rt
from addon.core.exr import CubeMaps
from addon.core.octree import Octree
from addon.core.settings import BakeSettings
from addon.core.store import Store
from farm.maptree import NEAR_SECONDS, MapTree
from farm.tasks import Task
from support import transport
from helpers import drain, store_maps

TREE = Octree((0, 0, 0), (4, 4, 4), 2)
P = np.array([0.5, 0.5, 0.5])  # its path: 1 -> 8 -> 64
PATH = oct.path_keys(int(TREE.locate_keys(P[None])[0]))


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def synthetic(n=4):
    return CubeMaps(np.ones((6, n, n, 3), np.float32), np.ones((6, n, n), np.float32))


@pytest.fixture
def store(tmp_path):
    with Store.create(tmp_path, "synthetic", TREE, 4) as s:
        s.set_meta("light_key", s.put_light_state({"lamp": {"energy": 1.0}}))
        yield s


def bake(store, keys, light=None):
    light = light or store.meta["light_key"]
    for k in keys:
        store_maps(store, k, light, synthetic(), BakeSettings(resolution=4))


def ready(mt, key, light):
    """What the writer tells the map tree after storing maps."""
    mt.record_result(rt.RenderResult(key, light, rt.BAKED, centre=mt.centre(key)),
                     BakeSettings(resolution=4).hash)


def test_cold_start_queues_the_root(store):
    mt = MapTree(store)
    answer = mt.locate(P)
    assert answer.served is None and answer.pending == [1] and answer.leaf == PATH[-1]


def test_deepest_ready_node_is_served_and_the_next_one_queued(store):
    bake(store, [1, PATH[1]])
    answer = MapTree(store).locate(P)
    assert answer.served.key == PATH[1] and answer.served.fresh and answer.leaf == PATH[2]
    assert answer.pending == [PATH[2]]


def test_ready_leaf_goes_to_the_heat_table_and_hits_next_time(store):
    bake(store, PATH)
    mt = MapTree(store)
    first = mt.locate(P)
    assert first.served.key == first.leaf and mt.heat_table.peek(first.leaf, first.light_key)
    second = mt.locate(P)
    assert second is mt.heat_table.peek(first.leaf, first.light_key)  # from the heat table
    assert second.served.key == PATH[-1]
    assert mt.heat[PATH[-1]] == 1  # the hit took no lock: its visit is folded in batches
    assert mt.fold_visits() == 1 and mt.heat[PATH[-1]] == 2
    assert mt.subtree_heat(1) == 2
    assert (mt.heat_table.hits, mt.heat_table.misses) == (1, 1)


def test_skipped_nodes_are_passed_over(store):
    bake(store, [1])
    store.add_nodes([PATH[1]])
    store.mark_skipped(PATH[1], "invalid", "inside a wall")
    answer = MapTree(store).locate(P)
    assert answer.served.key == 1 and answer.pending == [PATH[2]]


def test_outside_positions_are_refused(store):
    with pytest.raises(ValueError, match="outside"):
        MapTree(store).locate((9.0, 0.0, 0.0))


def test_light_keys_of_no_light_state_are_refused_and_queue_nothing(store):
    from farm.maptree import UnknownLight
    mt = MapTree(store)
    with pytest.raises(UnknownLight):
        mt.locate(P, "0123456789abcdef")
    with pytest.raises(UnknownLight):
        mt.around(P, "0123456789abcdef")
    assert len(mt.queue) == 0 and mt.counters["locates"] == 0
    mt.locate(P, mt.light_key)  # the farm's own key is known
    assert len(mt.queue) == 1


def test_light_change_serves_stale_and_requeues_hottest_first(store):
    bake(store, PATH)
    mt = MapTree(store)
    for _ in range(3):
        mt.locate(P)
    mt.locate((3.5, 3.5, 3.5))  # another leaf, visited once, not baked
    old = mt.light_key
    mt.queue.put(Task(PATH[-1], old, 1.0, mt.centre(PATH[-1])))
    new = mt.set_lights({"lamp": {"energy": 2.0}})
    assert new != old and mt.light_key == new
    answer = mt.locate(P)
    assert answer.served.key == PATH[-1] and not answer.served.fresh
    assert answer.served.light_key == old
    # The old-key task was dropped; every node baked for the old key is queued for the new one.
    taken = drain(mt.queue)
    assert sorted(t.key for t in taken) == sorted(PATH)
    assert all(t.light_key == new for t in taken)
    assert taken[0].key == 1  # the root's subtree holds all the heat


def test_fresh_maps_replace_stale_ones(store):
    bake(store, PATH)
    mt = MapTree(store)
    new = mt.set_lights({"lamp": {"energy": 2.0}})
    store.put_light_state(mt.light_state(new))  # (the farm's writer persists it)
    bake(store, [1], light=new)
    ready(mt, 1, new)
    answer = mt.locate(P)
    assert not answer.served.fresh  # the stale leaf is deeper than the fresh root
    bake(store, PATH[1:], light=new)
    for k in PATH[1:]:
        ready(mt, k, new)
    answer = mt.locate(P)
    assert answer.served.fresh and answer.served.key == PATH[-1]


def test_work_nobody_stands_near_any_more_is_dropped(store):
    clock = Clock()
    mt = MapTree(store, clock=clock)
    (key,) = mt.locate(P).pending
    task = Task(key, mt.light_key, 1.0, mt.centre(key))
    assert mt.wanted(task)
    clock.t += NEAR_SECONDS + 1
    assert not mt.wanted(task)
    assert mt.queue.take(wanted=mt.wanted, timeout=0) is None and mt.queue.dropped == 1


def test_duplicate_requests_merge(store):
    mt = MapTree(store)
    for _ in range(5):
        mt.locate(P)
    assert len(mt.queue) == 1


def test_heat_persists_across_a_restart(store, tmp_path):
    from farm.writer import Writer
    mt = MapTree(store)
    for _ in range(4):
        mt.locate(P)
    writer = Writer(tmp_path, mt)
    assert writer.persist_heat(mt.take_heat_updates()).result() == 1
    writer.close()
    with Store(tmp_path) as again:
        assert MapTree(again).heat[PATH[-1]] == 4


def test_queued_nodes_are_marked_queued_in_the_store_for_the_overlay(store, tmp_path):
    """The add-on's overlay shows queued nodes yellow: the farm's writer marks what it queues,
    and a mark never covers maps (issue 16: the status used to be never written)."""
    from farm.writer import Writer
    from addon.core.store import BAKED, MISSING, QUEUED
    bake(store, [1])
    mt = MapTree(store)
    light = store.meta["light_key"]
    answer = mt.locate(P)
    assert answer.pending == [PATH[1]]
    marks = mt.take_queued_marks()
    assert marks == [(PATH[1], light)] and mt.take_queued_marks() == []
    writer = Writer(tmp_path, mt)
    writer.mark_queued(marks + [(1, light), (PATH[2], "0" * 16)]).result()
    writer.close()
    with Store(tmp_path) as again:
        assert again.status(PATH[1], light) == QUEUED
        assert again.status(1, light) == BAKED  # maps keep their status
        assert again.status(PATH[2], light) == MISSING  # an unknown light key marks nothing
        again.record_failure(PATH[1], light, "render crashed")
        assert again.status(PATH[1], light) == "failed"


def test_default_heat_capacity_is_a_fifth_of_the_leaves(store):
    assert MapTree(store).heat_table.capacity == 64 // 5


def test_maps_are_published_once_and_served_immutable_under_their_content_hash(store):
    from starlette.testclient import TestClient
    from farm.app import asgi_app
    from farm.service import Farm
    bake(store, PATH)
    store.close()
    farm = Farm(store.root, workers=0)
    with TestClient(asgi_app(farm)) as client:
        answer = client.get("/api/v1/locate", params=dict(zip("xyz", P))).json()
        url = answer["served"]["url"]
        # Named by content: the hash of the node's map file, never of its settings alone.
        from addon.core.store import content_hash, map_relpath
        digest = content_hash((store.root / map_relpath(answer["light_key"], PATH[-1]))
                               .read_bytes())
        assert url == f"/maps/{answer['light_key']}/2/{PATH[-1]}-{digest}.png"
        # A store baked by the CLI: its maps are published on first use.
        r = client.get(url)
        api = client.get(f"/api/v1/nodes/{PATH[-1]}/maps",
                         params={"light": answer["light_key"], "v": digest})
        assert api.status_code == 200 and "immutable" in api.headers["cache-control"]
        assert r.status_code == 200 and r.content == api.content
        assert r.headers["cache-control"] == "public, max-age=31536000, immutable"
        assert client.get(url, headers={"If-None-Match": r.headers["etag"]}).status_code == 304
        assert (store.root / "published" / url[len("/maps/"):]).is_file()
        assert transport.decode(r.content, "rgbe8").gi.shape == (6, 4, 4, 3)
        assert client.get(url.replace(".png", ".exr")).content[:4] == b"\x76\x2f\x31\x01"
        for bad in ("/maps/../store.sqlite", "/maps/" + "0" * 16 + "/1/64-abc.png",
                    url.replace(f"-{digest}", "-0ther")):
            assert client.get(bad).status_code == 404, bad
        hot = client.get("/api/v1/locate", params=dict(zip("xyz", P))).json()
        farm.maptree.fold_visits()
        assert hot["served"]["url"] == url and farm.maptree.heat_table.hits >= 1
        # Now encoded: the fast path before the framework answers with the same answer ...
        farm.maptree.fold_visits()
        before = farm.maptree.heat[PATH[-1]]
        fast = client.get("/api/v1/locate", params=dict(zip("xyz", P)))
        assert fast.json() == hot and fast.headers["content-type"] == "application/json"
        farm.maptree.fold_visits()  # (or the farm's own folder did already)
        assert farm.maptree.heat[PATH[-1]] == before + 1  # the visit counts, once
        # ... and anything irregular goes to the route, which validates it.
        for query in ({"x": "nan", "y": 0.5, "z": 0.5}, {"x": "0.5e", "y": 0.5, "z": 0.5},
                      {**dict(zip("xyz", P)), "light": "zz"}, {"x": 9.0, "y": 0.5, "z": 0.5}):
            assert client.get("/api/v1/locate", params=query).status_code == 422, query


def test_a_not_needed_node_ends_the_path_its_parent_serves_the_subtree(store):
    bake(store, PATH[:2])
    store.add_nodes([PATH[2]])
    store.mark_skipped(PATH[2], "not-needed", "its parent predicts it")
    answer = MapTree(store).locate(P)
    assert answer.served.key == PATH[1] and answer.pending == []  # nothing below is queued
    assert answer.leaf != PATH[1]


def test_an_adaptive_store_probes_new_nodes_unless_visitors_call_for_them(store):
    from farm.maptree import HOT_SPLIT_HEAT
    store.set_meta("split_tolerance", 0.15)
    bake(store, PATH[:1])
    mt = MapTree(store)
    mt.locate(P)
    task = mt.queue.take(timeout=0)
    assert task.key == PATH[1] and task.split_tolerance == 0.15
    task.move("done")
    mt.queue.finish(task)
    for _ in range(HOT_SPLIT_HEAT):
        mt.locate(P)
    mt.fold_visits()  # a pending leaf's visits, like a hot one's, are folded in batches
    assert mt.subtree_heat(PATH[1]) == HOT_SPLIT_HEAT + 1
    merged = mt.queue.take(timeout=0)  # asked for while it was still cold
    merged.move("done")
    mt.queue.finish(merged)
    mt.locate(P)
    assert mt.queue.take(timeout=0).split_tolerance is None


def test_a_light_change_queues_tasks_that_know_the_old_light_key(store):
    bake(store, PATH)
    mt = MapTree(store)
    old = mt.light_key
    new = mt.set_lights({"lamp": {"energy": 2.0}})
    tasks = [mt.queue.take(timeout=0) for _ in PATH]
    assert {t.key for t in tasks} == set(PATH)
    assert all(t.previous_light == old and t.light_key == new for t in tasks)
    stale = mt.locate(P)  # served stale; the re-render it asks for knows the old key too
    assert stale.served.light_key == old and not stale.served.fresh


def test_around_serves_each_cell_from_its_deepest_node_and_counts_one_visit(store):
    """The batch for the blended warp: the camera's own answer (one visit), and per cell of the
    rings around it the deepest node with maps on its path; the next missing node below each is
    queued, nearer and hotter first, and no neighbour becomes a visit."""
    from addon.core import neighbourhood
    level1 = [int(k) for k in TREE.level_keys(1)]
    bake(store, [1, *level1, PATH[-1]])
    mt = MapTree(store)
    answer, level, cells = mt.around(P)
    assert answer.served.key == PATH[-1] and level == 2  # the camera's served level
    rings = neighbourhood.around(TREE, P, 2)
    assert set(cells) == {int(k) for ring in rings for k in ring}
    assert len(rings[0]) > 1
    for cell, served in cells.items():
        path = oct.path_keys(cell)
        expected = cell if cell == PATH[-1] else path[min(len(path) - 1, 1)]
        assert served.key == expected and served.fresh, (cell, served)
    # One visit (the camera's leaf); the missing leaves around it are queued, each once.
    assert sum(mt.heat.values()) == 1 and mt.heat[PATH[-1]] == 1
    queued = [t.key for t in drain(mt.queue)]  # best first
    assert set(queued) == {c for c in rings[0].tolist() if c != PATH[-1]}
    near, far = sorted(rings[0].tolist()[1:], key=lambda c: np.linalg.norm(TREE.node_centre(c) - P))[::len(rings[0]) - 2]
    assert queued.index(near) < queued.index(far)
    # A level asked for explicitly; the camera's neighbourhood at the root is the root.
    _, level, cells = mt.around(P, level=0)
    assert level == 0 and list(cells) == [1] and cells[1].key == 1


def test_around_with_nothing_baked_queues_the_root(store):
    mt = MapTree(store)
    answer, level, cells = mt.around(P)
    assert answer.served is None and level == 0 and cells == {1: None}
    assert [t.key for t in drain(mt.queue)] == [1]


def test_a_pending_leaf_is_answered_again_without_serving_its_path_again(store):
    from farm.maptree import PENDING_ANSWER_SECONDS
    clock = Clock()
    bake(store, [1])
    mt = MapTree(store, clock=clock)
    first = mt.locate(P)
    assert first.served.key == 1 and first.pending == [PATH[1]]
    again = [mt.locate(P) for _ in range(50)]
    assert all(a is first for a in again)  # nothing served again, nothing queued again
    assert mt.take_queued_marks() == [(PATH[1], mt.light_key)]  # marked queued once
    assert mt.fold_visits() == 50 and mt.heat[PATH[-1]] == 51  # every visit counts
    # What it depends on changed: the pending node was stored.
    bake(store, [PATH[1]])
    ready(mt, PATH[1], mt.light_key)
    after = mt.locate(P)
    assert after is not first and after.served.key == PATH[1] and after.pending == [PATH[2]]
    # Its time ran out: the path is served again (and its task's priority follows the heat).
    clock.t += PENDING_ANSWER_SECONDS + 0.1
    later = mt.locate(P)
    assert later is not after and later == after
    # Its task went (taken and dropped): asked for again at once.
    task = mt.queue.take(wanted=lambda t: False, timeout=0)
    assert task is None and mt.locate(P).pending == [PATH[2]] and (PATH[2], mt.light_key) in mt.queue


def test_visitors_walking_get_new_places_rendered_while_the_lights_keep_changing(store):
    """The farm's order of work under changing lights, one worker: after every light change the
    whole baked tree is re-rendered (the root, hottest, first), yet the leaves visitors walk
    into get rendered between those refreshes (farm/tasks.py) and are asked for even while
    the node serving them is stale (a new place is never held back by a re-render)."""
    tree = store.tree
    baked = [1, *oct.children_keys(1)]
    bake(store, baked)
    clock = Clock()
    mt = MapTree(store, clock=clock)
    walk = [tree.node_centre(k) for k in oct.children_keys(oct.children_keys(1)[0])] + \
        [tree.node_centre(k) for k in oct.children_keys(oct.children_keys(1)[7])]
    new_places = set()
    for step in range(48):  # a render per step; the lights change every third, each time anew
        clock.t += 1.0
        if step % 3 == 0:
            mt.set_lights({"lamp": {"energy": 2.0 + step}})
        where = walk[(step // 3) % len(walk)]  # the walk: a new leaf every three steps
        mt.locate(where)
        task = mt.queue.take(wanted=mt.wanted, timeout=0)
        if task is None:
            continue
        ready(mt, task.key, task.light_key)  # (the maps themselves do not matter here)
        task.move("done")
        mt.queue.finish(task)
        if task.key not in baked:
            new_places.add(task.key)
    assert len(new_places) >= 3 * len(walk) // 4, new_places  # 8 of 16 before the policy


def test_no_client_fills_the_queue_for_the_others(store):
    bake(store, [1, *oct.children_keys(1)])
    mt = MapTree(store, max_queued_per_client=5)
    leaves = [tuple(TREE.node_centre(int(k))) for k in TREE.level_keys(2)]
    answers = [mt.locate(p, client="10.0.0.1") for p in leaves[:20]]
    assert mt.queue.queued_by("10.0.0.1") == 5 == len(mt.queue)
    assert sum(bool(a.pending) for a in answers) == 5  # the rest are answered, queue nothing
    assert mt.locate(leaves[30], client="10.0.0.2").pending  # another visitor is not shut out
    task = mt.queue.take(timeout=0)  # a worker takes one of the first client's: room again
    assert mt.queue.queued_by("10.0.0.1") == 4 + (task.asked_by != "10.0.0.1")
