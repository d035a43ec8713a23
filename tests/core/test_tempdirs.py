"""Private temporary folders: removed by their owner, and those of killed owners at the next start."""

import os
import subprocess
import sys
import tempfile

from addon.core import tempdirs


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_folders_of_dead_owners_go_and_live_ones_stay(tmp_path):
    dead = tmp_path / f"gimap-worker-{dead_pid()}-abc"
    live = tmp_path / f"gimap-bake-{os.getppid()}-def"
    mine = tempdirs.new("faces", tmp_path)
    other = tmp_path / "blender_12345"  # not ours: never touched
    for d in (dead, live, other):
        (d / "inner").mkdir(parents=True)
    assert tempdirs.owner(mine) == os.getpid() and tempdirs.owner(other) is None
    assert tempdirs.clean_stale(tmp_path) == [dead]
    assert not dead.exists() and live.exists() and mine.exists() and other.exists()


def test_a_private_tmpdir_holds_what_is_made_inside_and_leaves_with_it(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.delenv("GIMAP_SYSTEM_TMPDIR", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", None)
    with tempdirs.private_tmpdir("bake") as folder:
        assert folder.parent == tmp_path and os.environ["TMPDIR"] == str(folder)
        inner = tempdirs.new("faces")
        assert inner.parent == folder
        (folder / "blender_x").mkdir()  # what Blender would make
    assert not folder.exists() and os.environ["TMPDIR"] == str(tmp_path)
    assert list(tmp_path.iterdir()) == []
