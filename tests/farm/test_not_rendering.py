"""A farm that cannot render says so, loudly and why, and still serves what is baked (issue 16)."""

import shutil
import time

import httpx
import pytest

from addon.core.store import Store

from helpers import FarmServer

API = "/api/v1"


def copy(cornell_store, tmp_path):
    out = tmp_path / "store"
    shutil.copytree(cornell_store[0], out)
    return out


def test_a_store_whose_scene_file_is_gone_says_why_it_renders_nothing(cornell_store, tmp_path):
    store = copy(cornell_store, tmp_path)
    with Store(store) as s:
        s.set_meta("blend_path", str(tmp_path / "deleted.blend"))
    with FarmServer(store) as server:
        workers = httpx.get(server.base + f"{API}/workers").json()
        scene = httpx.get(server.base + f"{API}/scene").json()
        served = httpx.get(server.base + f"{API}/locate", params={"x": 0, "y": 0, "z": 1}).json()
    log = (store / f"serve_{server.port}.log").read_text()
    assert "NOT RENDERING: the scene file the store was baked from" in log, log
    assert str(tmp_path / "deleted.blend") in log and "give --blend" in log
    assert workers["workers"] == [] and "deleted.blend" in workers["not_rendering"]
    assert scene["rendering"] is False and served["served"] is not None


def test_workers_asked_for_a_missing_device_say_so(cornell_store, tmp_path):
    from addon.core.settings import DEVICE_CHOICES
    store = copy(cornell_store, tmp_path)
    # No GPU backend of Cycles' is usable on a machine without a GPU; on one with a GPU, the
    # test picks Apple's Metal (or AMD's HIP), which no Linux CI machine with an NVIDIA card has.
    missing = "metal" if "metal" in DEVICE_CHOICES else "hip"
    with FarmServer(store, "--device", missing, timeout=120) as server:
        deadline, why = time.time() + 120, None
        while time.time() < deadline and not why:
            why = httpx.get(server.base + f"{API}/workers").json()["not_rendering"]
            time.sleep(0.3)
    assert why and f"no {missing.upper()} device here" in why, why
    log = (store / f"serve_{server.port}.log").read_text()
    assert "NOT RENDERING: a local worker cannot start" in log and "Traceback" not in log


def test_a_scene_saved_by_a_newer_blender_stops_the_farm_with_one_line(cornell_store, tmp_path):
    """The farm's workers would open the file with data lost (Blender 4.5 opening a 5.0 file) or
    not at all (4.2): it says which Blender the file needs and exits 2 before any worker starts."""
    import subprocess
    import sys
    from helpers import ROOT
    store = copy(cornell_store, tmp_path)
    future = tmp_path / "future.blend"
    future.write_bytes(b"BLENDER17-01v0900" + bytes(64))  # the 5.0 header, Blender 9.0
    proc = subprocess.run([sys.executable, "-m", "farm", "serve", "--store", str(store),
                           "--blend", str(future), "--port", "1"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("python -m farm serve: error: NOT RENDERING: "), proc.stderr
    assert "saved by Blender 9.0" in lines[0] and "bpy==9.0.*" in lines[0]


def serve_once(store, *extra):
    """``farm serve`` that must refuse to start: (exit code, stderr lines)."""
    import subprocess
    import sys
    from helpers import ROOT
    proc = subprocess.run([sys.executable, "-m", "farm", "serve", "--store", str(store),
                           "--port", "1", *map(str, extra)], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    return proc.returncode, proc.stderr.strip().splitlines()


def damage(store, case):
    import sqlite3
    index = store / "store.sqlite"
    if case == "empty index":
        index.write_bytes(b"")
    elif case == "not sqlite":
        index.write_bytes(b"these are not the tables you are looking for" * 100)
    else:
        value = {"meta not json": "not json", "bad bake settings": '{"bogus": 1}'}[case]
        with sqlite3.connect(index) as db:
            db.execute("UPDATE meta SET value = ? WHERE name = 'bake_settings'", (value,))
        db.close()
    return index


@pytest.mark.parametrize("case, says", [
    ("empty index", "is empty: not a store index"), ("not sqlite", "is not a store index"),
    ("meta not json", "'bake_settings' is not JSON"), ("bad bake settings", "damaged metadata"),
])
def test_a_damaged_store_is_one_line_and_exit_2_and_stays_as_it_was(cornell_store, tmp_path,
                                                                    case, says):
    store = copy(cornell_store, tmp_path)
    for extra in store.glob("store.sqlite-*"):
        extra.unlink()  # the WAL files: the index alone is what is damaged
    index = damage(store, case)
    before = index.read_bytes()
    code, lines = serve_once(store)
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith("python -m farm serve: error: ") and says in lines[0], lines
    assert index.read_bytes() == before  # never rewritten


def test_a_scene_file_that_is_not_a_blend_is_one_line_and_exit_2(cornell_store, tmp_path):
    store = copy(cornell_store, tmp_path)
    garbage = tmp_path / "garbage.blend"
    garbage.write_bytes(b"not a blend file" * 64)
    code, lines = serve_once(store, "--blend", garbage)
    assert code == 2 and len(lines) == 1, lines
    assert "NOT RENDERING: " in lines[0] and "is not a .blend file" in lines[0], lines
