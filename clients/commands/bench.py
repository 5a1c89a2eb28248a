"""``promplan bench``: run the benchmark tables of a promplan checkout."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from promplan.errors import InvalidInputError

HELP = "print the benchmark tables (runs `python -m benchmarks` in a promplan checkout)"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the bench arguments."""
    parser.add_argument("names", nargs="*", help="benchmark names (default: all)")
    parser.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    parser.add_argument(
        "--repo", type=Path, default=None,
        help="the promplan checkout holding benchmarks/ (default: the current directory)",
    )


def find_checkout(start: Path) -> Path:
    """The nearest folder at or above ``start`` holding ``benchmarks/__main__.py``."""
    for folder in (start, *start.parents):
        if (folder / "benchmarks" / "__main__.py").is_file():
            return folder
    raise InvalidInputError(
        "--repo", "a promplan checkout containing benchmarks/", f"nothing found from {start}"
    )


def run(args: argparse.Namespace) -> int:
    """Run the benchmarks in a subprocess rooted at the checkout."""
    repo = find_checkout((args.repo or Path.cwd()).resolve())
    cmd = [sys.executable, "-m", "benchmarks", *args.names]
    if args.quick:
        cmd.append("--quick")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(repo), env.get("PYTHONPATH", "")]))
    return subprocess.call(cmd, cwd=repo, env=env)
