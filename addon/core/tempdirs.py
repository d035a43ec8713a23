"""Private temporary folders, named after the process that owns them.

Every folder the bake and the farm's workers make (face renders, a worker's scene copy, a
process's own TMPDIR) is ``gimap-<kind>-<pid>-<random>``. Its owner removes it on every exit path
it lives through (return, exception, SIGTERM turned into a stop); a process killed outright
(SIGKILL, a crash) cannot, so :func:`clean_stale` removes the folders of dead owners at the next
start of a bake or a farm.

Blender writes a folder of its own (``blender_*``) into TMPDIR when bpy is imported and leaves it
behind when killed: a process that is about to import bpy first points TMPDIR into a private
folder (:func:`private_tmpdir`), so Blender's leftovers go with it.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

PREFIX = "gimap-"
_NAME = re.compile(rf"^{PREFIX}[a-z]+-(\d+)-")
_ENV = ("TMPDIR", "TEMP", "TMP")


def new(kind: str, parent: Path | None = None) -> Path:
    """A fresh folder ``gimap-<kind>-<pid>-*`` in ``parent`` (default: the temporary folder)."""
    return Path(tempfile.mkdtemp(prefix=f"{PREFIX}{kind}-{os.getpid()}-", dir=parent))


def owner(path: Path) -> int | None:
    """The pid in a folder name made by :func:`new`, or None for any other name."""
    m = _NAME.match(Path(path).name)
    return int(m.group(1)) if m else None


def pid_alive(pid: int) -> bool:
    """Whether a process with this pid exists (on Windows too; no third-party module: the
    add-on runs inside Blender's own Python)."""
    if sys.platform == "win32":
        import ctypes
        handle = ctypes.windll.kernel32.OpenProcess(0x1000, False, pid)  # QUERY_LIMITED_INFO
        if not handle:
            return False
        ctypes.windll.kernel32.CloseHandle(handle)
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def clean_stale(parent: Path | None = None) -> list[Path]:
    """Remove the ``gimap-*`` folders in ``parent`` whose owner process is gone; returns them.

    A pid reused by an unrelated process keeps its folder until that one ends too: never a
    live owner's folder removed.
    """
    root = Path(parent or _system_tmp())
    removed = []
    with contextlib.suppress(OSError):
        for entry in root.iterdir():
            pid = owner(entry)
            if pid is None or pid == os.getpid() or not entry.is_dir() or pid_alive(pid):
                continue
            shutil.rmtree(entry, ignore_errors=True)
            if not entry.exists():
                removed.append(entry)
    return removed


def _system_tmp() -> str:
    """The temporary folder outside any private_tmpdir of this process."""
    return os.environ.get("GIMAP_SYSTEM_TMPDIR") or tempfile.gettempdir()


@contextlib.contextmanager
def private_tmpdir(kind: str):
    """Point TMPDIR (and Python's tempfile) into a fresh private folder until exit; yield it.

    Stale folders of killed processes are cleaned first. On exit the folder goes, with whatever
    Blender or Cycles left in it.
    """
    system = _system_tmp()
    clean_stale(Path(system))
    folder = new(kind, Path(system))
    saved = {k: os.environ.get(k) for k in (*_ENV, "GIMAP_SYSTEM_TMPDIR")}
    saved_tempdir = tempfile.tempdir
    os.environ.update({k: str(folder) for k in _ENV})
    os.environ["GIMAP_SYSTEM_TMPDIR"] = system
    tempfile.tempdir = str(folder)
    try:
        yield folder
    finally:
        tempfile.tempdir = saved_tempdir
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        shutil.rmtree(folder, ignore_errors=True)
