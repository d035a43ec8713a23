"""`python -m farm publish`: the folder a static host serves (docs/publish.md), written
incrementally, its manifest last; bad input refused with one line and nothing lost."""

from __future__ import annotations

import json
import shutil

import pytest

import numpy as np

from addon.core import octree as oct
from addon.core import publish, rgbe8
from addon.core.store import BAKED, Store
from helpers import run_farm
from support.transport import decode


@pytest.fixture
def store(cornell_store, tmp_path):
    root = tmp_path / "store"
    shutil.copytree(cornell_store[0], root)
    return root


def names(folder):
    return {p.relative_to(folder).as_posix(): p.stat().st_mtime_ns
            for p in folder.rglob("*") if p.is_file()}


def test_the_folder_holds_every_baked_node_in_the_stores_encoding(store, tmp_path):
    out = tmp_path / "site"
    summary = publish.publish(store, out, viewer=None)
    manifest = json.loads((out / "gimap.json").read_text())
    light = manifest["light_key"]
    index = json.loads((out / manifest["nodes"][light]).read_text())
    with Store(store) as s:
        baked = sorted(n.key for n in s.nodes() if s.status(n.key, light) == BAKED)
        assert [row[0] for row in index["nodes"]] == baked == sorted(baked)
        for key, content_hash, *centre in index["nodes"]:
            assert content_hash == s.map_info(key, light)["content_hash"]
            assert centre == pytest.approx(list(s.node_centre(key)))
            data = (out / f"maps/{light}/{oct.key_level(key)}/{key}-{content_hash}.png").read_bytes()
            assert rgbe8.png_intact(data)
            sent, stored = decode(data, "rgbe8"), s.read_map(key, light)
            # rgbe8: 7-bit mantissas under the texel's shared exponent (docs/transport.md).
            peak = stored.gi.astype(np.float64).max(axis=-1, keepdims=True)
            assert np.all(np.abs(sent.gi - stored.gi) <= 2 ** -6 * peak + 1e-6)
    assert summary.nodes == len(baked) and manifest["farm"] is None
    assert manifest["light_states"][light] == manifest["lights"]
    assert not (out / "index.html").exists()  # viewer=None: maps and manifest only


def test_publishing_again_writes_nothing_and_prune_removes_what_is_gone(store, tmp_path):
    out = tmp_path / "site"
    publish.publish(store, out, viewer=None)
    first = names(out)
    again = publish.publish(store, out, viewer=None)
    assert again.written == 0 and again.kept == len(first) - 1  # all but the manifest
    assert {k: v for k, v in names(out).items() if k != "gimap.json"} == \
        {k: v for k, v in first.items() if k != "gimap.json"}
    # Fewer levels: the deeper maps stay for visitors holding the old manifest, until --prune.
    shallow = publish.publish(store, out, max_level=0, viewer=None)
    manifest = json.loads((out / "gimap.json").read_text())
    index = json.loads((out / manifest["nodes"][manifest["light_key"]]).read_text())
    assert [row[0] for row in index["nodes"]] == [1] and shallow.nodes == 1
    assert len(list((out / "maps").rglob("*.png"))) == len([k for k in first if k.startswith("maps/")])
    pruned = publish.publish(store, out, max_level=0, viewer=None, prune=True)
    assert pruned.removed > 0 and len(list((out / "maps").rglob("*.png"))) == 1
    assert len(list((out / "nodes").iterdir())) == 1


def test_a_failed_publish_leaves_the_old_manifest_and_every_file_it_names(store, tmp_path,
                                                                          monkeypatch):
    out = tmp_path / "site"
    publish.publish(store, out, max_level=0, viewer=None)
    old = (out / "gimap.json").read_bytes()
    # The disk fills while the deeper maps are written: the manifest is not touched.
    real = publish.encode_maps
    calls = []

    def failing(maps):
        calls.append(1)
        if len(calls) > 2:
            raise OSError(28, "No space left on device")
        return real(maps)
    monkeypatch.setattr(publish, "encode_maps", failing)
    shutil.rmtree(store / "published", ignore_errors=True)  # forces encoding, not copying
    with pytest.raises(OSError):
        publish.publish(store, out, viewer=None)
    assert (out / "gimap.json").read_bytes() == old
    manifest = json.loads(old)
    for path in [manifest["gltf_url"], *manifest["nodes"].values()]:
        assert (out / path).is_file()
    assert not [p for p in out.rglob("*.tmp")]  # no half-written file under any name


def test_bad_input_gets_one_line_and_exit_2(store, tmp_path):
    (tmp_path / "a_file").write_text("mine")
    cases = [
        ((tmp_path / "nowhere", tmp_path / "o1"), "no store at"),
        ((store, tmp_path / "a_file"), "is a file"),
        ((store, tmp_path / "o2", "--levels", "7"), "levels 0 .. 1"),
        ((store, tmp_path / "o3", "--lights", tmp_path / "missing.json"), "cannot read"),
        ((store, tmp_path / "o4", "--farm", "ftp://x"), "--farm must be"),
    ]
    (tmp_path / "keys.json").write_text('["0123456789abcdef"]')
    cases.append(((store, tmp_path / "o5", "--lights", tmp_path / "keys.json"),
                  "no light state '0123456789abcdef'"))
    for args, message in cases:
        proc = run_farm("publish", *args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert (tmp_path / "a_file").read_text() == "mine"
    assert not any((tmp_path / f"o{i}").exists() for i in range(1, 6))


def test_the_cli_publishes_with_the_viewer_and_says_what_it_wrote(store, tmp_path):
    proc = run_farm("publish", store, tmp_path / "site", "--farm", "https://farm.example/")
    assert proc.returncode == 0, proc.stderr
    assert "published" in proc.stderr and "node map(s)" in proc.stderr
    manifest = json.loads((tmp_path / "site" / "gimap.json").read_text())
    assert manifest["farm"] == "https://farm.example/" and manifest["not_rendering"] is None
    if publish.bundled_viewer() is not None:
        assert (tmp_path / "site" / "index.html").is_file()
