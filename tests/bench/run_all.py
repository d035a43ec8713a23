"""Run every benchmark in tests/bench and write tests/bench/results/README.md linking them."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).parent


def main() -> int:
    sys.path[:0] = [str(HERE.parents[1]), str(HERE.parent), str(HERE)]
    reports = []
    for path in sorted(HERE.glob("bench_*.py")):
        print(f"== {path.stem}", flush=True)
        spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        module.main()
        reports.append(path.stem.removeprefix("bench_"))
    index = ["# Benchmark results", "", "Written by `make bench`.", ""]
    index += [f"- [{name}]({name}.md)" for name in reports]
    (HERE / "results" / "README.md").write_text("\n".join(index) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
