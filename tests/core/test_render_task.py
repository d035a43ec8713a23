"""The render contract: tasks built from a store, results checked and stored by its one writer."""

import io
import pickle
import tempfile
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
from numpy.testing import assert_array_equal

from addon.core import exr, render_task as rt
from addon.core.octree import Octree
from addon.core.settings import BakeSettings
from addon.core.store import BAKED, FAILED, MISSING, Store, map_relpath

TREE = Octree((0, 0, 0), (4, 2, 2), 2)
SETTINGS = BakeSettings(resolution=4, samples=8)


def maps(n=4, value=1.0):
    gi = np.full((6, n, n, 3), value, np.float32)
    depth = np.linspace(0.5, 3.0, 6 * n * n, dtype=np.float32).reshape(6, n, n)
    depth[5, 1, 1] = np.inf
    return exr.CubeMaps(gi, depth)


@pytest.fixture
def store(tmp_path):
    with Store.create(tmp_path / "s", "test", TREE, 4) as s:
        yield s


def baked(key, light, data, **kw):
    return rt.RenderResult(key, light, rt.BAKED, centre=tuple(TREE.node_centre(key)),
                           settings_json=SETTINGS.to_json(), maps=data, seconds=1.0, **kw)


def test_a_task_carries_no_path_and_travels_as_plain_data(store):
    light = store.put_light_state({"lamp": {"energy": 3.0}})
    data, _ = rt.encode_maps(maps())
    store.apply_result(baked(1, light, data))
    task = rt.task_for(rt.StoreSource(store), 9, light, SETTINGS, split_tolerance=0.2, scene_hash="ab" * 32)
    assert task.centre is None  # never baked, never moved: the worker chooses
    assert task.ancestor.key == 1 and task.ancestor.exr == data
    assert task.gi_level == pytest.approx(1.0) and task.lights == {"lamp": {"energy": 3.0}}
    again = pickle.loads(pickle.dumps(task))
    assert again == task and str(store.root) not in repr(task)
    assert again.octree() == TREE


def test_writer_stores_good_maps_and_refuses_bad_ones_keeping_what_was_served(store):
    light = store.put_light_state({})
    good, _ = rt.encode_maps(maps())
    store.apply_result(baked(9, light, good))
    assert store.status(9, light) == BAKED
    # The file writer sanitises what it writes: forge a file with NaN as a buggy worker might.
    parts = [OpenEXR.Part({"compression": OpenEXR.ZIP_COMPRESSION}, {
        "R": np.full((4, 4), np.nan, np.float16), "G": np.zeros((4, 4), np.float16),
        "B": np.zeros((4, 4), np.float16), "Z": np.ones((4, 4), np.float32)}, name)
        for name in ("+X", "-X", "+Y", "-Y", "+Z", "-Z")]
    path = store.root / "nan.exr"
    OpenEXR.File(parts).write(str(path))
    nan_bytes = path.read_bytes()
    cases = {"NaN in the GI": nan_bytes,
             "wrong size": rt.encode_maps(maps(n=8))[0],
             "a missing part": _without_part(good),
             "not an EXR": b"hello"}
    for what, data in cases.items():
        with pytest.raises(rt.InvalidResult):
            store.apply_result(baked(9, light, data))
        assert_array_equal(store.read_map(9, light).depth, maps().depth), what
    assert not list(store.root.rglob("*.tmp"))


def _without_part(data: bytes) -> bytes:
    f = OpenEXR.File(io.BytesIO(data), separate_channels=True)
    parts = [OpenEXR.Part(p.header, {k: c.pixels for k, c in p.channels.items()}, p.name())
             for p in f.parts[:5]]
    with tempfile.NamedTemporaryFile(suffix=".exr") as tmp:
        OpenEXR.File(parts).write(tmp.name)
        return Path(tmp.name).read_bytes()


def test_a_failed_result_never_changes_a_node_with_maps(store):
    light = store.put_light_state({})
    store.apply_result(baked(9, light, rt.encode_maps(maps())[0]))
    for _ in range(3):
        store.apply_result(rt.RenderResult(9, light, rt.FAILED, reason="worker died"))
    assert store.status(9, light) == BAKED and store.failure(9, light)["attempts"] == 3
    assert (store.root / map_relpath(light, 9)).is_file()
    store.apply_result(rt.RenderResult(10, light, rt.FAILED, reason="boom"))
    assert store.status(10, light) == FAILED and store.status(11, light) == MISSING


def test_skips_moves_and_carry_over(store):
    light, other = store.put_light_state({}), store.put_light_state({"a": {"on": False}})
    moved = (0.4, 0.4, 0.4)
    store.apply_result(rt.RenderResult(9, light, rt.BAKED, centre=moved, moved=True,
                                       settings_json=SETTINGS.to_json(),
                                       maps=rt.encode_maps(maps())[0]))
    assert tuple(store.node(9).centre) == moved
    store.apply_result(rt.RenderResult(9, other, rt.CARRIED_OVER, previous_light=light,
                                       measured=0.01))
    assert store.status(9, other) == BAKED and store.map_info(9, other)["error_estimate"] == 0.01
    store.apply_result(rt.RenderResult(10, light, rt.SKIPPED_INVALID, reason="inside a wall"))
    store.apply_result(rt.RenderResult(11, light, rt.NOT_NEEDED, reason="parent predicts it"))
    assert store.node(10).skip == "invalid" and store.node(11).skip_reason == "parent predicts it"
