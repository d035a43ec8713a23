"""The extension package: build with Blender's tooling, install into a fresh user repository,
enable, disable, enable again; nothing left behind."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import ROOT

#: Tested on every Blender the extension claims (tests/blender/test_blender_versions.py).
pytestmark = pytest.mark.every_blender


INSTALL = r'''
import sys, bpy, addon_utils
zip_path = sys.argv[1]
r = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                             enable_on_install=True)
assert r == {"FINISHED"}, r
mod = "bl_ext.user_default.gimap_tree"
names = ["GIMAP_PT_main", "GIMAP_PT_tree", "GIMAP_PT_bake", "GIMAP_PT_lights",
         "GIMAP_PT_output", "GIMAP_PT_farm", "GIMAP_OT_bake"]
def registered():
    return [n for n in names if hasattr(bpy.types, n)]
assert addon_utils.check(mod) == (True, True)
assert registered() == names and hasattr(bpy.types.Scene, "gimap")
assert bpy.context.scene.gimap.max_depth == 3
prefs = bpy.context.preferences.addons[mod].preferences
assert prefs.farm_url.startswith("http://127.0.0.1")
for _ in range(2):
    addon_utils.disable(mod)
    assert registered() == [] and not hasattr(bpy.types.Scene, "gimap")
    assert not hasattr(bpy.types.WindowManager, "gimap_progress")
    addon_utils.enable(mod)
    assert registered() == names
import pathlib
site = pathlib.Path(bpy.utils.user_resource("EXTENSIONS")) / ".local"
assert any(site.rglob("OpenEXR*.so")), "the OpenEXR wheel was not installed"
print("EXTENSION_OK", sys.modules[mod].__file__)
'''


@pytest.fixture(scope="module")
def extension_zip():
    given = os.environ.get("GIMAP_EXTENSION_ZIP")  # built once for runs on several Blenders
    if given:
        return Path(given)
    proc = subprocess.run(["make", "extension"], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    version = next(l.split('"')[1] for l in (ROOT / "blender_manifest.toml").read_text()
                   .splitlines() if l.startswith("version"))
    path = ROOT / "dist" / f"gimap_tree-{version}.zip"
    assert path.is_file()
    return path


def test_zip_holds_only_the_extension(extension_zip):
    import zipfile
    names = zipfile.ZipFile(extension_zip).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert "addon/core/octree.py" in names and "addon/blender/operators.py" in names
    assert not [n for n in names if n.startswith(("farm/", "tests/", "viewer/", ".venv"))]
    assert not [n for n in names if "__pycache__" in n]


def test_installs_enables_disables_and_enables_again(extension_zip, tmp_path):
    env = {"BLENDER_USER_RESOURCES": str(tmp_path / "user"), "PATH": "/usr/bin:/bin",
           "PYTHONNOUSERSITE": "1"}
    proc = subprocess.run([sys.executable, "-c", INSTALL, str(extension_zip)], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=300)
    assert "EXTENSION_OK" in proc.stdout, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert str(tmp_path / "user") in proc.stdout  # installed in the fresh repository
