"""Atomic file writes: a temporary name in the same folder, fsync, rename, fsync the folder."""

from __future__ import annotations

import contextlib
import os
import time
import uuid
from pathlib import Path


def temporary_sibling(path: Path) -> Path:
    """A unique temporary name beside ``path`` that no reader mistakes for the final file."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def _fsync(path: Path, directory: bool = False) -> None:
    if directory and not hasattr(os, "O_DIRECTORY"):
        return  # Windows: folders cannot be opened to fsync; its renames are durable (NTFS)
    # A file is opened for writing: Windows flushes (FlushFileBuffers) only a writable handle.
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY if directory else os.O_RDWR)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _replace(tmp: Path, path: Path, tries: int = 20) -> None:
    """os.replace; on Windows a reader holding ``path`` open refuses it for a moment
    (PermissionError), so it is tried again for up to a second there."""
    for attempt in range(tries):
        try:
            os.replace(tmp, path)
            return
        except PermissionError:
            if os.name != "nt" or attempt == tries - 1:
                raise
            time.sleep(0.05)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path to write; on success it replaces ``path`` durably, on error it goes.

    A crash at any point leaves either the old file or the new one under ``path``, never a
    half-written one (at worst a stray ``.*.tmp`` that readers ignore).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_sibling(path)
    try:
        yield tmp
        _fsync(tmp)
        _replace(tmp, path)
        _fsync(path.parent, directory=True)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
