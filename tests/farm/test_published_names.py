"""Published maps are named by what they hold (issue 27): a store cleared and baked again with
the same settings and light key but another scene (a wall repainted) gets new names, so no
cache serves the old bytes under an immutable header. A real bake and a real server."""

import shutil
import subprocess
import sys

import httpx

from helpers import ROOT, FarmServer, run_farm

API = "/api/v1"
BAKE = ("--depth", "0", "--levels", "0", "--res", "8", "--samples", "8", "--no-denoise")
REPAINT = r'''
import sys, bpy
bpy.ops.wm.open_mainfile(filepath=sys.argv[1], use_scripts=False)
bsdf = bpy.data.materials["red"].node_tree.nodes["Principled BSDF"]
bsdf.inputs["Base Color"].default_value = (0.05, 0.05, 0.65, 1.0)
bpy.ops.wm.save_as_mainfile(filepath=sys.argv[1])
'''


def served(store):
    """(URL, bytes) of the root's published maps, through a farm on the store."""
    with FarmServer(store, workers=0) as server:
        answer = httpx.get(f"{server.base}{API}/locate", params={"x": 0, "y": 0, "z": 1}).json()
        url = answer["served"]["url"]
        r = httpx.get(server.base + url)
        assert r.status_code == 200 and "immutable" in r.headers["cache-control"]
        return url, r.content, answer["light_key"]


def test_a_rebake_with_equal_settings_gets_new_names(cornell_blend, tmp_path):
    scene = tmp_path / "cornell.blend"
    shutil.copy(cornell_blend, scene)
    store = tmp_path / "store"
    run_farm("bake", scene, "--out", store, *BAKE, check=True)
    before = served(store)
    shutil.rmtree(store)  # Clear
    proc = subprocess.run([sys.executable, "-c", REPAINT, str(scene)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    run_farm("bake", scene, "--out", store, *BAKE, check=True)
    after = served(store)
    assert after[2] == before[2]  # the same light key and settings: only the content differs
    assert after[1] != before[1] and after[0] != before[0], (before[0], after[0])
