"""Every Blender the extension claims: the tests marked ``every_blender`` run again on each LTS
release's bpy module, in its own venv (``make blenders`` makes them; Blender 5.0 is the main
venv's and runs them with the rest of the suite)."""

import os
import re
import subprocess

import pytest

from helpers import ROOT


def other_blenders() -> list[str]:
    """The bpy versions of ``OTHER_BLENDERS`` in the Makefile (the one list of them)."""
    line = re.search(r"^OTHER_BLENDERS := (.+)$", (ROOT / "Makefile").read_text(), re.M)
    return line.group(1).split()


def venv_python(version: str):
    short = ".".join(version.split(".")[:2])
    return ROOT / ".venvs" / f"blender-{short}" / "bin" / "python"


def test_the_makefile_names_the_lts_releases():
    assert [v.split(".")[:2] for v in other_blenders()] == [["4", "2"], ["4", "5"]]


@pytest.mark.parametrize("version", other_blenders())
def test_the_every_blender_tests_pass_on(version, tmp_path):
    python = venv_python(version)
    if not python.exists():
        pytest.fail(f"no venv for Blender {version}: run `make blenders`")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("VIRTUAL_ENV", None)
    got = subprocess.run([python, "-c", "import bpy; print(bpy.app.version_string)"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert got.stdout.strip().startswith(version), got.stdout + got.stderr
    proc = subprocess.run(
        [python, "-m", "pytest", "-q", "-m", "every_blender", "-p", "no:cacheprovider",
         "--basetemp", str(tmp_path / "run"), "tests/blender"],
        cwd=ROOT, capture_output=True, text=True, env=env, timeout=1500)
    tail = proc.stdout[-6000:] + proc.stderr[-2000:]
    assert proc.returncode == 0, tail
    passed = re.search(r"(\d+) passed", proc.stdout)
    assert passed and int(passed.group(1)) >= 40 and "failed" not in proc.stdout, tail
