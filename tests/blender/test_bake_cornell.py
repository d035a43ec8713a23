"""Baking the Cornell box with real Cycles (16 px faces): orientation, depth, layout, resume."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import OpenEXR

from addon.core import cube
from addon.core.store import BAKED, Store, map_relpath
from support.geometry import cube_depth, load_scene
from support.preview import write_preview

from helpers import ROOT, TINY_BAKE, run_farm

#: Tested on every Blender the extension claims (tests/blender/test_blender_versions.py).
pytestmark = pytest.mark.every_blender


TALL_BLOCK_NODE = 11  # level 1, (i, j, k) = (1, 1, 0): its centre is inside the tall block
TALL_BLOCK = ((0.2, 0.2, 0.0), (0.9, 0.9, 1.2))


def test_summary_counts_the_moved_node(cornell_store):
    _, summary = cornell_store
    assert (summary["planned"], summary["baked"], summary["skipped"], summary["failed"]) == \
        (9, 9, 0, 0)
    assert summary["moved"] == 1
    assert summary["seconds_per_node"] > 0


def test_a_centre_inside_a_solid_block_is_moved_out_of_it(cornell_store):
    root, summary = cornell_store
    with Store(root) as store:
        node = store.node(TALL_BLOCK_NODE)
        lo, hi = store.tree.node_box(TALL_BLOCK_NODE)
        assert store.is_moved(node)
        assert store.status(TALL_BLOCK_NODE, summary["light_key"]) == BAKED
    centre = np.array(node.centre)
    assert np.all(centre > lo) and np.all(centre < hi)  # still inside its node ...
    inside_block = np.all(centre > TALL_BLOCK[0]) and np.all(centre < TALL_BLOCK[1])
    assert not inside_block  # ... and out of the block
    assert np.linalg.norm(centre - (lo + hi) / 2) < np.linalg.norm(hi - lo) / 2


def test_depth_equals_the_analytic_planar_distance(cornell_store, artifacts):
    root, summary = cornell_store
    mesh = load_scene(root / "scene.glb")
    with Store(root) as store:
        light = summary["light_key"]
        for node in store.nodes():
            if store.status(node.key, light) != BAKED:
                continue
            maps = store.read_map(node.key, light)
            expected = cube_depth(mesh, node.centre, maps.resolution)
            close = np.isclose(maps.depth, expected, rtol=1e-3, atol=1e-4)
            assert close.mean() >= 0.99, f"node {node.key}: {close.mean():.3f} of pixels match"
            if node.key == 1:
                write_preview(artifacts / "cornell_root.png", maps.gi.astype(np.float32),
                              maps.depth, scale=8)


def test_red_and_green_walls_bleed_where_the_table_says(cornell_store):
    root, summary = cornell_store
    with Store(root) as store:
        gi = store.read_map(1, summary["light_key"]).gi.astype(np.float64)
    n = gi.shape[1]

    def redness(face, cols):
        g = gi[cube.FACE_NAMES.index(face)][:, cols]
        return g[..., 0].mean() / g[..., 1].mean()

    # Faces whose right axis is +-X see the red wall (x = -1) on one side and the green wall
    # (x = +1) on the other; the table says which. (+Y is left out: it looks at the back wall
    # from the middle of the room, where both walls bleed alike within the noise of 16 samples.)
    for face in ("+Z", "-Z", "-Y"):
        right_is_plus_x = cube.RIGHT[cube.FACE_NAMES.index(face)][0] > 0
        left, right = redness(face, slice(0, n // 4)), redness(face, slice(3 * n // 4, n))
        red_side, green_side = (left, right) if right_is_plus_x else (right, left)
        assert red_side > 1.2 * green_side, f"{face}: red side {red_side:.2f}, green {green_side:.2f}"


def test_exr_parts_and_channels_of_a_real_bake(cornell_store):
    root, summary = cornell_store
    f = OpenEXR.File(str(root / map_relpath(summary["light_key"], 1)), separate_channels=True)
    assert [p.name() for p in f.parts] == list(cube.FACE_NAMES)
    for p in f.parts:
        assert {c: p.channels[c].pixels.dtype.name for c in "RGBZ"} == \
            {"R": "float16", "G": "float16", "B": "float16", "Z": "float32"}
        assert p.channels["Z"].pixels.shape == (16, 16)


def test_second_bake_renders_nothing(cornell_store, cornell_blend):
    root, _ = cornell_store
    proc = run_farm("bake", cornell_blend, "--out", root, *TINY_BAKE, "--json", check=True)
    again = json.loads(proc.stdout)
    assert (again["baked"], again["already_baked"], again["skipped"]) == (0, 9, 0)


def test_interrupted_bake_leaves_only_complete_maps_and_resumes(cornell_blend, tmp_path):
    out = tmp_path / "store"
    args = ["bake", cornell_blend, "--out", out, "--depth", "1", "--levels", "1", "--res", "32",
            "--samples", "64", "--no-denoise"]
    proc = subprocess.Popen([sys.executable, "-m", "farm", *map(str, args)], cwd=ROOT,
                            env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    baked_lines = 0
    deadline = time.time() + 300
    for line in proc.stderr:  # kill hard right after the second node is reported baked
        baked_lines += " baked " in line
        if baked_lines == 2 or time.time() > deadline:
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert baked_lines == 2
    finals = sorted(out.glob("maps/*/*/*.exr"))
    with Store(out) as store:
        light = store.meta["light_key"]
        baked = {n.key for n in store.nodes() if store.status(n.key, light) == BAKED}
    assert {int(p.stem) for p in finals} == baked and len(baked) >= 2
    for p in finals:  # each map under a final name is complete
        assert len(OpenEXR.File(str(p)).parts) == 6
    resumed = json.loads(run_farm(*args, "--json", check=True).stdout)
    assert resumed["already_baked"] == len(baked)
    assert resumed["baked"] + resumed["already_baked"] == 9


def test_scene_glb_is_exported_into_the_store(cornell_store):
    root, _ = cornell_store
    mesh = load_scene(root / "scene.glb")
    lo, hi = mesh.bounds
    np.testing.assert_allclose(lo, (-1.1, -1.1, -0.1), atol=1e-5)  # Blender space, Z up
    np.testing.assert_allclose(hi, (1.1, 1.1, 2.1), atol=1e-5)
