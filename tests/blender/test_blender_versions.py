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


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The every_blender tests on each LTS Blender, all at once (their renders are tiny: most of
    a run is starting Blender, which two cores do side by side), with the extension built once
    here rather than by each run into the same dist/ folder."""
    build = subprocess.run(["make", "extension"], cwd=ROOT, capture_output=True, text=True,
                           timeout=600)
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    version = next(l.split('"')[1] for l in (ROOT / "blender_manifest.toml").read_text()
                   .splitlines() if l.startswith("version"))
    env = {**os.environ, "PYTHONPATH": str(ROOT),
           "GIMAP_EXTENSION_ZIP": str(ROOT / "dist" / f"gimap_tree-{version}.zip")}
    env.pop("VIRTUAL_ENV", None)
    started = {}
    for v in other_blenders():
        python = venv_python(v)
        if not python.exists():
            started[v] = None
            continue
        log = tmp_path_factory.mktemp(f"blender-{v}")
        started[v] = (python, log, subprocess.Popen(
            [python, "-m", "pytest", "-q", "-m", "every_blender", "-p", "no:cacheprovider",
             "--basetemp", str(log / "run"), "tests/blender"], cwd=ROOT, env=env,
            stdout=open(log / "out.txt", "w"), stderr=subprocess.STDOUT))
    done = {}
    for v, run in started.items():
        if run is None:
            done[v] = None
            continue
        python, log, proc = run
        code = proc.wait(timeout=1500)
        got = subprocess.run([python, "-c", "import bpy; print(bpy.app.version_string)"],
                             capture_output=True, text=True, env=env, timeout=120)
        done[v] = (code, (log / "out.txt").read_text(), got.stdout.strip())
    return done


@pytest.mark.parametrize("version", other_blenders())
def test_the_every_blender_tests_pass_on(version, runs):
    if runs[version] is None:
        pytest.fail(f"no venv for Blender {version}: run `make blenders`")
    code, out, blender = runs[version]
    assert blender.startswith(version), blender
    assert code == 0, out[-6000:]
    passed = re.search(r"(\d+) passed", out)
    assert passed and int(passed.group(1)) >= 40 and "failed" not in out, out[-6000:]
