"""Which Blender saved a .blend, from its header alone: both header forms, compressed or not,
and what is not a .blend file."""

import gzip

import pytest

from addon.core import blendfile


def write(path, data: bytes, compress=None):
    if compress == "zstd":
        import zstandard
        data = zstandard.ZstdCompressor().compress(data)
    elif compress == "gzip":
        data = gzip.compress(data)
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("header, version", [
    (b"BLENDER-v402", (4, 2)),        # 64-bit pointers, little endian, up to 4.x
    (b"BLENDER_V279", (2, 79)),       # 32-bit pointers, big endian
    (b"BLENDER17-01v0500", (5, 0)),   # the 5.0 header
    (b"BLENDER17-01v0512", (5, 12)),
])
@pytest.mark.parametrize("compress", [None, "zstd", "gzip"])
def test_the_saved_version_comes_from_either_header(tmp_path, header, version, compress):
    path = write(tmp_path / "a.blend", header + b"REND" + bytes(200), compress)
    assert blendfile.saved_version(path) == version


@pytest.mark.parametrize("data, compress", [
    (b"", None), (b"BLENDER", None), (b"PK\x03\x04 a zip file", None),
    (b"BLENDER-x402", None), (b"not blender at all" * 4, "zstd"),
    (b"\x28\xb5\x2f\xfd\x00\x01 damaged", None), (b"\x1f\x8b\x08 damaged", None),
])
def test_what_is_not_a_blend_file_says_so(tmp_path, data, compress):
    path = write(tmp_path / "bad.blend", data, compress)
    with pytest.raises(blendfile.BlendFileError, match="is not a .blend file"):
        blendfile.saved_version(path)


def test_a_missing_file_is_an_os_error(tmp_path):
    with pytest.raises(OSError):
        blendfile.saved_version(tmp_path / "missing.blend")


@pytest.mark.parametrize("saved_by, blender, refused", [
    ((4, 2), (4, 2, 23), False), ((4, 2), (5, 0, 1), False), ((4, 5), (4, 5, 18), False),
    ((5, 0), (4, 5, 18), True), ((4, 5), (4, 2, 23), True), ((5, 1), (5, 0, 1), True),
])
def test_a_blender_renders_files_of_its_version_and_older(saved_by, blender, refused):
    why = blendfile.refusal(saved_by, blender)
    assert (why is not None) == refused
    if refused:
        assert f"saved by Blender {saved_by[0]}.{saved_by[1]}" in why
