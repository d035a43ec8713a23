"""The bake CLI: one clear line and exit code 2 for each bad input, nothing written."""

import json
import subprocess
import sys

import pytest

from helpers import ROOT, TINY_BAKE, run_farm


#: Tested on every Blender the extension claims (tests/blender/test_blender_versions.py).
pytestmark = pytest.mark.every_blender


@pytest.fixture
def garbage_blend(tmp_path):
    path = tmp_path / "garbage.blend"
    path.write_bytes(b"this is not a blend file" * 10)
    return path


def bad_cases(blend, garbage, tmp_path):
    blocked = tmp_path / "a_file"
    blocked.write_text("x")
    return {
        "missing blend": ([tmp_path / "nope.blend"], "does not exist"),
        "unreadable blend": ([garbage], "cannot open"),
        "depth too deep": ([blend, "--depth", "17"], "depth must be 0..16"),
        "zero resolution": ([blend, "--res", "0"], "--res: must be positive"),
        "negative samples": ([blend, "--samples", "-4"], "--samples: must be positive"),
        "levels above depth": ([blend, "--depth", "1", "--levels", "2"], "levels must be 0..depth"),
        "unknown bounds object": ([blend, "--bounds", "NoSuchBox"], "no object named 'NoSuchBox'"),
        "output not writable": ([blend, "--out", blocked / "store"], "cannot be written"),
    }


@pytest.mark.parametrize("case", ["missing blend", "unreadable blend", "depth too deep",
                                  "zero resolution", "negative samples", "levels above depth",
                                  "unknown bounds object", "output not writable"])
def test_bad_input_exits_2_with_one_clear_line(case, cornell_blend, garbage_blend, tmp_path):
    args, message = bad_cases(cornell_blend, garbage_blend, tmp_path)[case]
    out = tmp_path / "store"
    if "--out" not in args:
        args = [*args, "--out", out]
    proc = run_farm("bake", *args)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    errors = [l for l in proc.stderr.splitlines() if l.startswith("gimap bake: error:")]
    assert len(errors) == 1 and message in errors[0], proc.stderr
    assert proc.stdout == ""
    assert not (out / "store.sqlite").exists()


def test_blender_door_bakes_the_open_file_like_the_module_door(cornell_blend, tmp_path):
    """What `blender -b SCENE.blend -c gimap bake ...` runs once Blender has loaded the file."""
    code = ("import sys, bpy\n"
            f"bpy.ops.wm.open_mainfile(filepath={str(cornell_blend)!r}, use_scripts=False)\n"
            "import addon\naddon.register()\n"
            "from addon.blender import cli, compat\n"
            "compat.exit_process(cli.gimap_command(sys.argv[1:]))\n")
    proc = subprocess.run([sys.executable, "-c", code, "bake", "--out", str(tmp_path / "s"),
                           *TINY_BAKE, "--json"], cwd=ROOT, capture_output=True, text=True,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (summary["baked"], summary["skipped"], summary["moved"]) == (9, 0, 1)


def test_blender_door_usage_error(cornell_blend):
    code = "import sys\nfrom addon.blender import cli\nsys.exit(cli.gimap_command(['frobnicate']))"
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 2 and "usage:" in proc.stderr


def test_help_lists_the_options():
    proc = run_farm("bake", "--help")
    assert proc.returncode == 0
    for option in ("--out", "--depth", "--levels", "--res", "--samples", "--bounds",
                   "--denoise", "--json"):
        assert option in proc.stdout


def test_an_adaptive_bake_splits_only_where_it_pays(cornell_blend, tmp_path):
    """``--adaptive``: the children the root predicts within the tolerance are skipped as not
    needed (a loose tolerance), all of them are baked at a tight one; the store says which."""
    from addon.core.store import BAKED, SKIPPED_NOT_NEEDED, Store
    runs = {}
    for tolerance in (0.05, 0.5):
        out = tmp_path / f"store_{tolerance}"
        proc = run_farm("bake", cornell_blend, "--out", out, "--adaptive", "--depth", "1",
                        "--levels", "0", "--res", "8", "--samples", "4", "--no-denoise",
                        "--split-tolerance", tolerance, "--json", "--progress", "json",
                        check=True)
        summary = json.loads(proc.stdout)
        # One count over the levels, carried-over and skipped nodes included: it never starts
        # again at a new level, and ends at every node the bake settled.
        steps = [json.loads(line.split(" ", 1)[1]) for line in proc.stderr.splitlines()
                 if line.startswith("GIMAP_PROGRESS ")]
        assert [p["i"] for p in steps] == list(range(1, len(steps) + 1))
        assert all(p["i"] <= p["n"] for p in steps) and {p["level"] for p in steps} == {0, 1}
        assert steps[-1]["i"] == summary["baked"] + summary["skipped"] + summary["failed"]
        with Store(out) as store:
            light = store.meta["light_key"]
            statuses = [store.status(n.key, light) for n in store.nodes()]
            assert store.meta["split_tolerance"] == tolerance
        assert summary["failed"] == 0 and summary["probes"] >= 7
        assert statuses.count(BAKED) == summary["baked"]
        assert statuses.count(SKIPPED_NOT_NEEDED) == summary["skipped_not_needed"]
        runs[tolerance] = summary
    assert runs[0.05]["baked"] == 9 and runs[0.05]["skipped_not_needed"] == 0
    # The root and the camera's node are kept whatever their probes say.
    assert runs[0.5]["baked"] >= 2 and runs[0.5]["skipped_not_needed"] >= 5
