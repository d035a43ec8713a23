"""Stateless workers for real (bpy): a worker renders from a task alone, with no store anywhere.

The one-writer rule (DESIGN.md) cannot quietly come back: here the store and the .blend are
moved away after the worker loaded the scene from bytes, so any path into them would fail.
"""

import shutil

import pytest

from addon.core import render_task as rt
from addon.core.settings import BakeSettings
from addon.core.store import BAKED, Store
from farm.backends import LocalBackend, SceneFile

pytestmark = pytest.mark.blender


def test_a_local_worker_renders_tasks_while_the_store_and_blend_do_not_exist(
        cornell_store, cornell_blend, tmp_path):
    out, blend = tmp_path / "store", tmp_path / "scene.blend"
    shutil.copytree(cornell_store[0], out)
    shutil.copyfile(cornell_blend, blend)
    with Store(out) as store:
        settings = BakeSettings(**store.meta["bake_settings"])
        baked = store.meta["light_key"]
        light = store.put_light_state({"ceiling_light": {"energy": 30.0}})
        scene = SceneFile.of(blend)
        # A render under a new light state, and a split test against the root (its maps
        # travel in the task) that fails the tolerance: rendered.
        tasks = [rt.task_for(rt.StoreSource(store), 9, light, settings, scene_hash=scene.hash),
                 rt.task_for(rt.StoreSource(store), 10, baked, settings, scene_hash=scene.hash,
                             split_tolerance=1e-9)]
    assert tasks[1].ancestor is not None and tasks[1].ancestor.key == 1
    worker = LocalBackend(scene, max_renders=10).start_worker(0)
    try:
        gone = tmp_path / "elsewhere"
        gone.mkdir()
        out.rename(gone / "store")
        blend.rename(gone / "scene.blend")
        results = [r for task in tasks for r in worker.render(task, timeout=300)]
    finally:
        worker.close()
    assert [r.outcome for r in results] == [rt.BAKED, rt.BAKED], [r.reason for r in results]
    (gone / "store").rename(out)
    with Store(out) as store:
        for r in results:
            store.apply_result(r)
            assert store.status(r.key, r.light_key) == BAKED
        assert store.read_map(9, light).gi.shape == (6, 16, 16, 3)
