"""addon.core stays pure: numpy and the standard library only (OpenEXR in exr.py, zstandard in
blendfile.py), never bpy."""

import ast
import subprocess
import sys
from pathlib import Path

from helpers import ROOT

CORE = ROOT / "addon" / "core"
ALLOWED = {"numpy"}
# OpenEXR comes with the extension as wheels; zstandard ships with Blender's Python.
ALLOWED_PER_MODULE = {"exr.py": {"OpenEXR"}, "blendfile.py": {"zstandard"}}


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
    code = ("import sys, importlib, pkgutil, addon.core as c, farm as f\n"
            "for m in pkgutil.iter_modules(c.__path__): importlib.import_module('addon.core.' + m.name)\n"
            "for m in pkgutil.iter_modules(f.__path__):\n"
            "    if m.name != 'render_worker': importlib.import_module('farm.' + m.name)\n"
            "import farm.__main__\n"
            "assert 'bpy' not in sys.modules, 'bpy was imported'\n")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True,
                   env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


#: Runtime dependencies the product uses without importing them by name.
USED_WITHOUT_IMPORT = {"pydantic": "fastapi's models", "websockets": "uvicorn's WebSocket",
                       "httptools": "uvicorn's HTTP parser (GuardedHttpTools)",
                       "uvloop": "uvicorn's event loop"}
#: Distribution name -> the module it is imported as.
MODULE_OF = {"opencv-contrib-python-headless": "cv2", "fastapi-offline": "fastapi_offline",
             "OpenEXR": "OpenEXR"}


def test_runtime_dependencies_are_what_the_add_on_and_the_farm_import():
    """Test-only packages (trimesh, scikit-image, matplotlib, ...) are in the test extra: a
    runtime dependency is imported by addon/ or farm/, or named above with its use."""
    import tomllib
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    imported = set()
    for path in [*(ROOT / "addon").rglob("*.py"), *(ROOT / "farm").rglob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                imported.add(node.module.split(".")[0])
    for requirement in project["dependencies"]:
        dist = requirement.split("==")[0]
        module = MODULE_OF.get(dist, dist.replace("-", "_"))
        assert module in imported or dist in USED_WITHOUT_IMPORT, \
            f"{dist} is a runtime dependency but neither addon/ nor farm/ imports {module}"
