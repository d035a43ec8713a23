"""Helpers shared by the tests: test vectors, and the farm CLI as a subprocess (real bpy)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VECTORS = ROOT / "tests" / "vectors"
ARTIFACTS = ROOT / "tests" / "artifacts"

#: Tiny bake settings used by the tests: depth 1, every node of levels 0..1, 16 px, 16 samples.
TINY_BAKE = ("--depth", "1", "--levels", "1", "--res", "16", "--samples", "16", "--no-denoise")


def load_vectors(name: str):
    return json.loads((VECTORS / f"{name}.json").read_text())


def run_farm(*args, timeout=600, check=False) -> subprocess.CompletedProcess:
    """Run ``python -m farm ARGS`` in a fresh interpreter (bpy breaks after a fork)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "farm", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"farm {args} exited {proc.returncode}:\n{proc.stderr[-4000:]}")
    return proc
