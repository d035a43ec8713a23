"""Temporary folders on every exit path, and the cooperative stop (issue 16), with real processes.

Each test gives its processes a TMPDIR of its own and looks at what is left there.
"""

import json
import os
import signal
import subprocess
import sys
import time

import httpx
import pytest

from helpers import ROOT, TINY_BAKE, FarmServer, run_farm

SLOW_BAKE = ("--depth", "2", "--levels", "2", "--res", "32", "--samples", "64", "--no-denoise")


def start_bake(blend, out, tmp, *extra):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TMPDIR": str(tmp)}
    return subprocess.Popen([sys.executable, "-m", "farm", "bake", str(blend), "--out", str(out),
                             *SLOW_BAKE, "--progress", "json", "--json", *extra], cwd=ROOT,
                            env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_progress(proc, n=1):
    """Read stderr until ``n`` progress lines came (the bake is inside its render loop)."""
    seen = 0
    for line in proc.stderr:
        if line.startswith("GIMAP_PROGRESS "):
            seen += 1
            if seen >= n:
                return
    raise AssertionError(f"the bake ended before {n} progress lines (exit {proc.wait()})")


def test_a_killed_bake_leaves_its_folders_only_until_the_next_start(cornell_blend, tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = start_bake(cornell_blend, tmp_path / "store", tmp)
    wait_progress(proc)
    private = list(tmp.glob(f"gimap-bake-{proc.pid}-*"))
    assert len(private) == 1 and list(private[0].glob("blender_*")), list(tmp.rglob("*"))
    assert not [p for p in tmp.iterdir() if p.name.startswith("blender_")]  # all inside
    proc.kill()
    proc.wait()
    assert private[0].exists()  # SIGKILL: nothing could remove it
    run_farm("bake", cornell_blend, "--out", tmp_path / "again", *TINY_BAKE, "--nodes", "1",
             check=True, env={"TMPDIR": str(tmp)})
    assert list(tmp.iterdir()) == []  # the next start removed it, and its own went with it


def test_stop_on_stdin_ends_the_bake_between_faces_and_cleans_up(cornell_blend, tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "store"
    proc = start_bake(cornell_blend, out, tmp, "--stop-on-stdin")
    wait_progress(proc)
    t0 = time.perf_counter()
    proc.stdin.write("stop\n")
    proc.stdin.flush()
    stdout, _ = proc.communicate(timeout=120)
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert proc.returncode == 1 and summary["cancelled"] and summary["baked"] < 73
    assert time.perf_counter() - t0 < 60
    assert list(tmp.iterdir()) == [] and not list(out.rglob("*.tmp"))


def test_the_end_of_stdin_stops_an_orphaned_bake(cornell_blend, tmp_path):
    """The add-on's Blender went away (its end of the pipe closed): the bake stops too."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = start_bake(cornell_blend, tmp_path / "store", tmp, "--stop-on-stdin")
    wait_progress(proc)
    proc.stdin.close()
    assert proc.wait(timeout=120) == 1
    assert list(tmp.iterdir()) == []


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_a_stopped_server_leaves_no_worker_folders(cornell_store, tmp_path, sig):
    """SIGTERM: the farm stops its workers and their private folders go with them. SIGKILL of
    the server: the workers notice their pipe closing and exit; what is left goes at the next
    start."""
    import shutil
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    store = tmp_path / "store"
    shutil.copytree(cornell_store[0], store)
    env = {"TMPDIR": str(tmp)}
    server = FarmServer(store, workers=1, env=env, timeout=120).start()
    try:
        deadline = time.time() + 120
        while time.time() < deadline and \
                not httpx.get(server.base + "/api/v1/workers").json()["workers"]:
            time.sleep(0.2)
        assert list(tmp.glob("gimap-worker-*/blender_*")), list(tmp.rglob("*"))
    finally:
        server.stop(sig)
    deadline = time.time() + 30
    while time.time() < deadline and list(tmp.glob("gimap-worker-*")) and sig == signal.SIGTERM:
        time.sleep(0.2)
    if sig == signal.SIGKILL:
        time.sleep(3)  # the orphaned worker sees its pipe close and exits
        with FarmServer(store, workers=0, env=env):
            pass
    assert list(tmp.iterdir()) == [], list(tmp.rglob("*"))
