"""Session fixtures: generated scenes and a baked Cornell box store (real Cycles, tiny sizes)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from helpers import ARTIFACTS, TINY_BAKE, run_farm


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


@pytest.fixture(scope="session")
def cornell_blend(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scenes") / "cornell.blend"
    run_farm("scene", "cornell", path, check=True)
    return path


@pytest.fixture(scope="session")
def cornell_store(cornell_blend, tmp_path_factory):
    """A baked Cornell box store and the JSON summary of its bake."""
    out = tmp_path_factory.mktemp("stores") / "cornell"
    proc = run_farm("bake", cornell_blend, "--out", out, *TINY_BAKE, "--json", check=True)
    return out, json.loads(proc.stdout)


_EXIT_STATUS = {}


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS["status"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """A run that imported the bpy module in-process leaves without the module's exit handlers,
    which crash on Blender 4.2 after a glTF export (addon.blender.compat.exit_process)."""
    import sys
    if "bpy" in sys.modules and "status" in _EXIT_STATUS:
        from addon.blender.compat import exit_process
        exit_process(_EXIT_STATUS["status"])
