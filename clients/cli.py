"""The ``promplan`` command line.

Subcommands live in :mod:`promplan.clients.commands`, one module each (``HELP``,
``configure(parser)``, ``run(args) -> int``). They are imported lazily, so that
``promplan --help`` stays fast and a subcommand's heavy imports (Zenoh, MuJoCo) are
paid only when it runs.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from types import ModuleType

from promplan import PromplanError, __version__

__all__ = ["SUBCOMMANDS", "build_parser", "main"]

#: Subcommand name -> module under promplan.clients.commands.
SUBCOMMANDS: dict[str, str] = {
    "demo": "demo",
    "serve": "serve",
    "router": "router",
    "call": "call",
    "batch": "batch",
    "bench": "bench",
    "info": "info",
}


def _load(module: str) -> ModuleType | None:
    try:
        return importlib.import_module(f"promplan.clients.commands.{module}")
    except ModuleNotFoundError as exc:
        if exc.name == f"promplan.clients.commands.{module}":
            return None
        raise


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, ModuleType]]:
    """Build the argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog="promplan",
        description="promplan: movement-primitive planning service (ProMP/DMP, REPS, "
        "constrained conditioning, collision, MuJoCo validation) over Zenoh.",
    )
    parser.add_argument("--version", action="version", version=f"promplan {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    loaded: dict[str, ModuleType] = {}
    for name, module_name in SUBCOMMANDS.items():
        module = _load(module_name)
        if module is None:
            continue
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.configure(p)
        loaded[name] = module
    return parser, loaded


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``promplan`` console script.

    The command line's processes (server, workers, demo, batch) parallelise by processes
    and threads of their own, so BLAS runs single-threaded in them unless the caller
    says otherwise (BLAS threads on top oversubscribe the cores: a server request cost
    twice the CPU with them). Set before numpy is first imported.
    """
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    parser, loaded = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    try:
        return int(loaded[args.command].run(args))
    except PromplanError as exc:
        print(f"promplan {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"promplan {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
