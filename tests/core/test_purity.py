"""addon.core stays pure: numpy and the standard library only (OpenEXR in exr.py), never bpy."""

import ast
import subprocess
import sys
from pathlib import Path

from helpers import ROOT

CORE = ROOT / "addon" / "core"
ALLOWED = {"numpy"}
ALLOWED_PER_MODULE = {"exr.py": {"OpenEXR"}}


def top_level_imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_core_modules_import_only_stdlib_and_numpy():
    for path in sorted(CORE.glob("*.py")):
        extra = top_level_imports(path) - set(sys.stdlib_module_names) - ALLOWED
        extra -= ALLOWED_PER_MODULE.get(path.name, set())
        assert not extra, f"{path.name} imports {sorted(extra)}"


def test_importing_the_core_and_the_farm_side_does_not_load_bpy():
    code = ("import sys, importlib, pkgutil, addon.core as c, farm.geometry, farm.preview\n"
            "for m in pkgutil.iter_modules(c.__path__): importlib.import_module('addon.core.' + m.name)\n"
            "import farm.__main__\n"
            "assert 'bpy' not in sys.modules, 'bpy was imported'\n")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True,
                   env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
