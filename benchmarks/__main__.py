"""Run the benchmark modules: ``python -m benchmarks [--quick] [NAME ...]``."""

from __future__ import annotations

import os

# Single-threaded BLAS: small solves with many right-hand sides run 10-50x slower with
# OpenBLAS threads on a shared 2-core machine, and timings should not depend on load.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import pkgutil  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402


def main() -> int:
    """Discover ``bench_*.py`` beside this file and run the selected ones."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks")
    parser.add_argument("names", nargs="*", help="benchmark names (default: all)")
    parser.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    args = parser.parse_args()
    here = Path(__file__).parent
    names = sorted(
        m.name[len("bench_"):]
        for m in pkgutil.iter_modules([str(here)])
        if m.name.startswith("bench_")
    )
    chosen = args.names or names
    unknown = [n for n in chosen if n not in names]
    if unknown:
        print(f"unknown benchmark(s) {unknown}; valid: {names}", file=sys.stderr)
        return 2
    for name in chosen:
        print(f"\n## {name}")
        module = importlib.import_module(f"benchmarks.bench_{name}")
        module.main(quick=args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
