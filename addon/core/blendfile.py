"""Which Blender saved a .blend file, read from its header without Blender, and which Blender
may open it.

A .blend starts with ``BLENDER`` and the version of the Blender that saved it, in one of two
headers: up to 4.x ``BLENDER-v402`` (pointer size ``_``/``-``, endianness ``v``/``V``, three
digits), from 5.0 ``BLENDER17-01v0500`` (header size, file format version, endianness, four
digits). The file may be compressed: zstd (Blender 3.0+) or gzip (before 3.0).

Blender opens files of its own and older versions. A newer file is refused (4.2 cannot read the
5.0 header at all) or opened with "expect loss of data" (4.5 reads 5.0 files, 4.2 reads 4.5
files): renders of it may miss what the newer Blender saved, so the bake and the farm refuse it
(:func:`refusal`).
"""

from __future__ import annotations

import gzip
import re
from pathlib import Path

_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_GZIP_MAGIC = b"\x1f\x8b"
_OLD_HEADER = re.compile(rb"BLENDER[_-][vV](\d{3})")
_NEW_HEADER = re.compile(rb"BLENDER\d{2}-\d{2}[vV](\d{4})")
_HEAD_BYTES = 32


class BlendFileError(ValueError):
    """The file is not a .blend file Blender could have saved."""


def _head(path: Path) -> bytes:
    with open(path, "rb") as fh:
        head = fh.read(_HEAD_BYTES)
        if head.startswith(_ZSTD_MAGIC):
            import zstandard  # Blender's own Python and the bpy module both ship it
            fh.seek(0)
            try:
                with zstandard.ZstdDecompressor().stream_reader(fh) as reader:
                    return reader.read(_HEAD_BYTES)
            except zstandard.ZstdError as err:
                raise BlendFileError(f"{path} is not a .blend file (damaged zstd data: {err})")
    if head.startswith(_GZIP_MAGIC):
        with gzip.open(path, "rb") as gz:
            return gz.read(_HEAD_BYTES)
    return head


def saved_version(path) -> tuple[int, int]:
    """(major, minor) of the Blender that saved the .blend at ``path``.

    Raises OSError when it cannot be read, BlendFileError when it is not a .blend file.
    """
    try:
        head = _head(Path(path))
    except (EOFError, gzip.BadGzipFile) as err:
        raise BlendFileError(f"{path} is not a .blend file ({err})") from None
    match = _NEW_HEADER.match(head) or _OLD_HEADER.match(head)
    if match is None:
        raise BlendFileError(f"{path} is not a .blend file (no Blender header)")
    number = int(match.group(1))
    return number // 100, number % 100


def version_text(version) -> str:
    return ".".join(str(v) for v in version)


def refusal(saved_by: tuple[int, int], blender: tuple[int, ...]) -> str | None:
    """Why a Blender of version ``blender`` must not render a file saved by ``saved_by``, or
    None when it may (same or newer major.minor)."""
    if tuple(blender[:2]) >= tuple(saved_by):
        return None
    return (f"it was saved by Blender {version_text(saved_by)} and this is Blender "
            f"{version_text(blender)}, which cannot open it without losing data: use Blender "
            f"{version_text(saved_by)} or newer (the bpy=={version_text(saved_by)}.* module)")
