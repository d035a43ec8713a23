"""The store: schema, status derivation, EXR layout, atomic writes and sanitising."""

import sqlite3

import numpy as np
import OpenEXR
import pytest
from numpy.testing import assert_array_equal

from addon.core import exr
from addon.core.octree import Octree
from addon.core.settings import MAX_SAMPLES, BakeSettings, SettingsError
from addon.core.store import (BAKED, FAILED, MISSING, QUEUED, SKIPPED_INVALID,
                              SKIPPED_NOT_NEEDED, Store, StoreError,
                              map_relpath)
from helpers import store_maps

TREE = Octree((0, 0, 0), (4, 2, 2), 2)


def maps(n=4, value=1.0):
    gi = np.full((6, n, n, 3), value, np.float32)
    gi[2, 0, 0] = (5.0, 6.0, 7.0)
    depth = np.linspace(0.5, 3.0, 6 * n * n, dtype=np.float32).reshape(6, n, n)
    depth[5, 1, 1] = np.inf
    return exr.CubeMaps(gi, depth)


@pytest.fixture
def store(tmp_path):
    with Store.create(tmp_path / "s", "test", TREE, 4) as s:
        yield s


def test_exr_has_six_named_parts_with_typed_channels(store):
    light = store.put_light_state({})
    store_maps(store, 9, light, maps(), BakeSettings(resolution=4), 1.5)
    path = store.root / map_relpath(light, 9)
    assert path.parts[-4:] == ("maps", light, "1", "9.exr")
    f = OpenEXR.File(str(path), separate_channels=True)
    assert [p.name() for p in f.parts] == ["+X", "-X", "+Y", "-Y", "+Z", "-Z"]
    for part in f.parts:
        ch = part.channels
        assert sorted(ch) == ["B", "G", "R", "Z"]
        assert all(ch[c].pixels.dtype == np.float16 for c in "RGB")
        assert ch["Z"].pixels.dtype == np.float32


def test_round_trip_and_status(store):
    light = store.put_light_state({"lamp": {"energy": 3}})
    assert store.status(9, light) == MISSING
    store.add_nodes([9])
    store.mark_queued([(9, light)])
    assert store.status(9, light) == QUEUED
    settings = BakeSettings(resolution=4, samples=8)
    store_maps(store, 9, light, maps(), settings, 2.0)
    assert store.status(9, light) == BAKED
    assert store.is_baked(9, light, settings.hash)
    assert not store.is_baked(9, light, BakeSettings(resolution=4, samples=9).hash)
    back = store.read_map(9, light)
    assert_array_equal(back.gi, maps().gi.astype(np.float16))
    assert_array_equal(back.depth, maps().depth)
    assert store.counts(light) == {BAKED: 1}
    store.record_failure(9, light, "boom")  # a later render failed: the maps stay
    assert store.status(9, light) == BAKED and store.is_baked(9, light, settings.hash)
    assert store.failure(9, light) == {"attempts": 1, "error": "boom",
                                       "updated": store.failure(9, light)["updated"]}
    assert_array_equal(store.read_map(9, light).depth, maps().depth)
    store.add_nodes([10])
    store.record_failure(10, light, "again")
    assert store.status(10, light) == FAILED and store.counts(light) == {BAKED: 1, FAILED: 1}


def test_skipped_nodes_report_their_kind_for_every_light(store):
    store.add_nodes([8, 9])
    store.mark_skipped(8, "invalid", "inside a wall")
    for light in (store.put_light_state({}), store.put_light_state({"a": {"on": True}})):
        assert store.status(8, light) == SKIPPED_INVALID
    assert store.node(8).skip_reason == "inside a wall"


def test_status_and_counts_agree_on_a_queued_node_with_a_failure(store):
    """The panel (counts) and the overlay (status) say the same of every node (issue 27)."""
    light = store.put_light_state({})
    store.add_nodes([1, 8, 9, 10])
    store.mark_queued([(8, light), (9, light)])
    store.record_failure(9, light, "render failed")   # queued again after a failure
    store.record_failure(10, light, "render failed")  # failed, not queued
    store.add_nodes([64])
    store.mark_skipped(64, "not-needed", "its parent predicts it")
    statuses = [store.status(k, light) for k in (1, 8, 9, 10, 64)]
    assert statuses == [MISSING, QUEUED, FAILED, FAILED, SKIPPED_NOT_NEEDED]
    assert store.counts(light) == {s: statuses.count(s) for s in set(statuses)}
    # ... and so does the overlay's one query, down to the level it draws.
    assert store.statuses(light) == dict(zip((1, 8, 9, 10, 64), statuses))
    assert store.statuses(light, max_level=1) == dict(zip((1, 8, 9, 10), statuses))
    assert store.statuses(light, max_level=0) == {1: MISSING}


def test_store_for_another_tree_is_refused(tmp_path):
    Store.create(tmp_path, "a", TREE, 4).close()
    with pytest.raises(StoreError, match="another tree"):
        Store.create(tmp_path, "a", Octree((0, 0, 0), (4, 2, 2), 3), 4)
    with pytest.raises(StoreError, match="another tree"):
        Store.create(tmp_path, "a", TREE, 8)
    with Store(tmp_path) as s:  # reopens as it was
        assert s.tree == TREE and s.resolution == 4


def test_opening_a_folder_without_a_store_is_a_clear_error(tmp_path):
    with pytest.raises(StoreError, match="no store"):
        Store(tmp_path)


def test_reopen_sees_the_same_rows_and_heat(tmp_path):
    with Store.create(tmp_path, "a", TREE, 4) as s:
        s.add_nodes([1, 8])
        s.set_heat({8: 5})
    with Store(tmp_path) as s:
        assert s.node(8).heat == 5 and s.node(1).heat == 0


def test_a_store_older_than_content_hashes_gains_them_once_on_open(tmp_path):
    from addon.core.store import content_hash, map_relpath
    with Store.create(tmp_path, "a", TREE, 4) as s:
        light = s.put_light_state({})
        store_maps(s, 8, light, maps(), BakeSettings(resolution=4), 0.1)
        s.db.execute("ALTER TABLE maps DROP COLUMN content_hash")  # as a store of before
    with Store(tmp_path) as s:
        want = content_hash((tmp_path / map_relpath(light, 8)).read_bytes())
        assert s.map_info(8, light)["content_hash"] == want


def test_failed_write_leaves_no_file_under_the_final_name(store, monkeypatch):
    from pathlib import Path
    from addon.core import render_task as rt
    light = store.put_light_state({})
    data, _ = rt.encode_maps(maps())

    def crash(self, data):
        with open(self, "wb") as fh:
            fh.write(data[:len(data) // 2])
        raise OSError("disk full")

    monkeypatch.setattr(Path, "write_bytes", crash)
    with pytest.raises(OSError):
        store.apply_result(rt.RenderResult(9, light, rt.BAKED, maps=data,
                                           settings_json=BakeSettings(resolution=4).to_json()))
    folder = store.root / map_relpath(light, 9).parent
    assert not (store.root / map_relpath(light, 9)).exists()
    assert list(folder.iterdir()) == []  # the temporary file went too
    assert store.status(9, light) == MISSING


def test_sanitising_counts_and_replaces_bad_values(store):
    bad = maps()
    bad.gi[0, 0, 0] = (np.nan, np.inf, -1.0)
    bad.gi[0, 0, 1] = (1e6, 0.5, 0.5)
    bad.depth[0, 0, 0] = np.nan
    light = store.put_light_state({})
    report = store_maps(store, 9, light, bad, BakeSettings(resolution=4), 1.0)
    assert (report.nan, report.infinite, report.negative, report.above_half) == (1, 1, 1, 1)
    back = store.read_map(9, light)
    assert np.all(np.isfinite(back.gi)) and back.gi.min() >= 0
    assert back.gi[0, 0, 0, 1] == np.float16(exr.HALF_MAX)
    assert back.depth[0, 0, 0] == np.inf


def test_malformed_light_keys_never_reach_the_file_system():
    for bad in ("../x", "", "zzzzzzzzzzzzzzzz"):
        with pytest.raises(ValueError):
            map_relpath(bad, 9)


def test_a_corrupt_map_is_a_clear_error(tmp_path):
    path = tmp_path / "bad.exr"
    path.write_bytes(b"not an exr")
    with pytest.raises(ValueError, match="cannot read the map"):
        exr.read_cube_exr(path)


def test_schema_constraints_hold(store):
    with pytest.raises(sqlite3.IntegrityError):
        store.db.execute("INSERT INTO maps (key, light_key, status, updated) "
                         "VALUES (1, 'x', 'bogus', 0)")


@pytest.mark.parametrize("kwargs", [dict(resolution=0), dict(samples=0),
                                    dict(noise_threshold=-0.1), dict(max_bounces=-1),
                                    dict(coarse_sample_factor=0)])
def test_bad_settings_name_the_setting(kwargs):
    with pytest.raises(SettingsError, match=next(iter(kwargs))):
        BakeSettings(**kwargs)


def test_nodes_above_the_leaves_render_with_more_samples():
    settings = BakeSettings(samples=64, noise_threshold=0.05, coarse_sample_factor=4)
    assert settings.for_level(3, 3) == settings  # the leaves: as set
    coarse = settings.for_level(2, 3)
    assert (coarse.samples, coarse.resolution) == (256, 64)
    assert coarse.noise_threshold == pytest.approx(0.025)
    assert settings.for_level(0, 3) == coarse  # every level above the leaves alike
    assert BakeSettings(coarse_sample_factor=1).for_level(0, 3) == BakeSettings(coarse_sample_factor=1)
    capped = BakeSettings(samples=MAX_SAMPLES // 2, coarse_sample_factor=8).for_level(0, 1)
    assert capped.samples == MAX_SAMPLES
    # A factor other than the default is a setting of its own; the default keeps the hash
    # stores recorded before it existed (test above).
    other = BakeSettings(coarse_sample_factor=2)
    assert other.hash != BakeSettings().hash
    assert BakeSettings.from_json(other.to_json()) == other
    assert "coarse_sample_factor" not in BakeSettings().to_json()


def test_atomic_writes_work_where_folders_cannot_be_opened(tmp_path, monkeypatch):
    """Windows has no os.O_DIRECTORY: the map is still written, atomically (issue 16)."""
    import os
    from addon.core.atomic import atomic_path
    monkeypatch.delattr(os, "O_DIRECTORY")
    with atomic_path(tmp_path / "m.exr") as tmp:
        tmp.write_bytes(b"maps")
    assert (tmp_path / "m.exr").read_bytes() == b"maps" and len(list(tmp_path.iterdir())) == 1


def test_the_recorded_three_matrix_is_the_shared_vector():
    """The store's Blender-to-three.js matrix (served as three_matrix) is tests/vectors/space.json,
    which the viewer's Space is tested against: one matrix on both sides."""
    from addon.core.store import BLENDER_TO_THREE
    from helpers import load_vectors
    v = load_vectors("space")
    assert [list(r) for r in BLENDER_TO_THREE] == v["three_matrix"]
    m = np.array(BLENDER_TO_THREE)
    for case in v["points"]:
        assert_array_equal(m @ np.array([*case["blender"], 1.0]), [*case["three"], 1.0])
