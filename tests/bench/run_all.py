"""Run every benchmark in tests/bench and write tests/bench/results/README.md linking them."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).parent


def main() -> int:
    sys.path[:0] = [str(HERE.parents[1]), str(HERE.parent), str(HERE)]
    reports = []
    # storage measures the maps that warp_quality bakes; the rest in any order.
    order = ["warp_quality", "storage"]
    paths = sorted(HERE.glob("bench_*.py"),
                   key=lambda p: (order.index(p.stem[6:]) if p.stem[6:] in order else 99, p.stem))
    # e.g. `run_all.py lookup farm`; options after the names go to the one benchmark named:
    # `run_all.py warp_quality --scene FILE.blend --out DIR`.
    args = sys.argv[1:]
    cut = next((i for i, a in enumerate(args) if a.startswith("--")), len(args))
    only, options = args[:cut], args[cut:]
    if options and len(only) != 1:
        raise SystemExit("options go to one benchmark: run_all.py NAME --option ...")
    for path in paths:
        if only and path.stem.removeprefix("bench_") not in only:
            continue
        print(f"== {path.stem}", flush=True)
        spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(spec)
        # Registered before it runs, as an import would: dataclasses look their module up there.
        sys.modules[path.stem] = module
        spec.loader.exec_module(module)
        module.main(options) if options else module.main()
        reports.append(path.stem.removeprefix("bench_"))
    index = ["# Benchmark results", "", "Written by `make bench`.", ""]
    index += [f"- [{p.stem[6:]}]({p.stem[6:]}.md)" for p in paths
              if (HERE / "results" / f"{p.stem[6:]}.md").is_file()]
    (HERE / "results" / "README.md").write_text("\n".join(index) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
