"""A bounds object (--bounds NAME) is the octree's box whether or not it is hidden, and it is
not scene: it never blocks a capture point's rays, never renders, never goes into scene.glb
(issue 13)."""

import json
import struct

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.core.store import BAKED, Store  # noqa: E402

from helpers import run_farm  # noqa: E402
from support.bpy_scenes import box_object  # noqa: E402

LO, HI = (-0.95, -0.95, 0.05), (0.95, 0.95, 1.95)  # inside the Cornell box's walls
BAKE = ("--depth", "1", "--levels", "1", "--res", "8", "--samples", "8", "--no-denoise",
        "--json", "--bounds", "Box")


def box_scene(cornell_blend, path, how):
    """The Cornell box with a box object around its interior, hidden ``how``."""
    bpy.ops.wm.open_mainfile(filepath=str(cornell_blend), use_scripts=False)
    box_object("Box", LO, HI, hide_viewport=how == "viewport", hide_render=how == "render")
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def glb_names(path) -> list[str]:
    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + length])
    return [n.get("name", "") for n in doc.get("nodes", [])] + \
        [m.get("name", "") for m in doc.get("meshes", [])]


def bake(cornell_blend, tmp_path, how):
    blend = box_scene(cornell_blend, tmp_path / f"box_{how}.blend", how)
    out = tmp_path / f"store_{how}"
    proc = run_farm("bake", blend, "--out", out, *BAKE, check=True)
    return out, json.loads(proc.stdout), proc.stderr


@pytest.fixture(scope="module")
def bakes(cornell_blend, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bounds")
    return {how: bake(cornell_blend, tmp, how) for how in ("viewport", "render", "visible")}


@pytest.mark.parametrize("how", ["viewport", "render", "visible"])
def test_the_box_is_the_bounds_whatever_its_visibility(bakes, how):
    out, summary, stderr = bakes[how]
    with Store(out) as store:
        tree = store.tree
        assert np.allclose(tree.bounds_min, LO, atol=1e-5) and np.allclose(tree.bounds_max, HI, atol=1e-5)
        assert store.meta["excluded_objects"] == ["Box"]
    hidden = {"viewport": "disabled in viewports", "render": "disabled in renders"}.get(how)
    if hidden:
        assert f"the bounds object 'Box' is {hidden}" in stderr, stderr
    else:
        assert "warning" not in stderr
    assert not any("Box" in name for name in glb_names(out / "scene.glb"))
    assert summary["baked"] == 9 and summary["failed"] == 0


def test_the_box_blocks_no_ray_and_renders_nowhere(bakes, cornell_blend, tmp_path):
    """The three bakes are the same bake: the same capture points, the same maps; and the same
    as without any box (the box inside the walls would otherwise be all a face sees)."""
    ref_out, ref, _ = bakes["viewport"]
    for how in ("render", "visible"):
        out, summary, _ = bakes[how]
        assert (summary["moved"], summary["skipped"]) == (ref["moved"], ref["skipped"]), how
    with Store(ref_out) as a, Store(bakes["render"][0]) as b, Store(bakes["visible"][0]) as c:
        light = a.meta["light_key"]
        assert b.meta["light_key"] == c.meta["light_key"] == light
        for node in a.nodes():
            if a.status(node.key, light) != BAKED:
                continue
            ma = a.read_map(node.key, light)
            for other in (b, c):
                mo = other.read_map(node.key, light)
                np.testing.assert_array_equal(mo.depth, ma.depth)
                np.testing.assert_allclose(mo.gi.astype(float), ma.gi.astype(float), atol=1e-3)
            # Depth is the room's walls (up to 1.1 m away), never the box 5 cm inside them.
            assert np.nanmax(np.where(np.isinf(ma.depth), np.nan, ma.depth)) > 0.5
