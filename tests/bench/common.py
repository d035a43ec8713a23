"""Helpers shared by the benchmarks: results folder, timing, markdown tables, plots."""

from __future__ import annotations

import json
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results"


def best_of(fn, repeats: int = 5) -> float:
    """Smallest wall time of ``repeats`` calls of ``fn`` (the least disturbed run)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def table(header: list[str], rows: list[list]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def write(name: str, result: dict, lines: list[str], out: Path = RESULTS) -> None:
    """Write <out>/<name>.json and <out>/<name>.md (out: results/), and print the markdown."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(result, indent=2, sort_keys=True))
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines), flush=True)


def in_order(names, order) -> list:
    """``names`` in ``order`` (those it lacks last, as they came): a result's scenes as run,
    whatever order its JSON (written with sorted keys) or a partial rerun left them in."""
    names = list(names)
    return sorted(names, key=lambda n: order.index(n) if n in order else len(order))


def plot(name: str, draw, out: Path = RESULTS) -> str:
    """Save a matplotlib figure drawn by ``draw(ax)`` to <out>/<name>.png; returns the file name."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    draw(ax)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / f"{name}.png")
    plt.close(fig)
    return f"{name}.png"


WORK = Path(__file__).parent / "work"


def demo_blend() -> Path:
    """The demo scene's .blend (``farm scene demo``), built once."""
    import os
    import subprocess
    import sys
    root = Path(__file__).resolve().parents[2]
    blend = WORK / "demo.blend"
    if not blend.is_file():
        subprocess.run([sys.executable, "-m", "farm", "scene", "demo", str(blend)], check=True,
                       env={**os.environ, "PYTHONPATH": str(root)}, cwd=root,
                       capture_output=True)
    return blend


def demo_store(name: str = "demo_d2", *bake_args) -> tuple[Path, Path]:
    """A baked demo-scene store for benchmarks (built once, reused): (blend, store)."""
    import os
    import subprocess
    import sys
    root = Path(__file__).resolve().parents[2]
    blend = demo_blend()
    store = WORK / name
    env = {**os.environ, "PYTHONPATH": str(root)}
    if not (store / "store.sqlite").is_file():
        args = bake_args or ("--depth", "2", "--levels", "1", "--res", "32", "--samples", "32")
        subprocess.run([sys.executable, "-m", "farm", "bake", str(blend), "--out", str(store),
                        *args], check=True, env=env, cwd=root, capture_output=True)
    return blend, store


def scene_blend(name: str) -> Path:
    """A generated benchmark scene (``farm scene NAME``), built once: its .blend."""
    import os
    import subprocess
    import sys
    if name == "demo":
        return demo_store()[0]
    blend = WORK / f"{name}.blend"
    if not blend.is_file():
        root = WORK.parents[2]
        subprocess.run([sys.executable, "-m", "farm", "scene", name, str(blend)], check=True,
                       cwd=root, capture_output=True, env={**os.environ, "PYTHONPATH": str(root)})
    return blend
