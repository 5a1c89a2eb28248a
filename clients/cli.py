"""The ``promplan`` command line.

Subcommands live in :mod:`promplan.clients.commands`, one module each (``HELP``,
``configure(parser)``, ``run(args) -> int``, optionally ``check_args(args) -> str |
None`` for checks across options). They are imported lazily, so that ``promplan --help``
stays fast and a subcommand's heavy imports (Zenoh, MuJoCo) are paid only when it runs.

Exit codes common to every subcommand (each command's ``--help`` lists its own):

* 0: success;
* 1: the work failed (an error reply, no server answered, a failed run);
* 2: a usage or input error: a bad option value, a missing, unreadable or malformed
  input file, an invalid configuration or an endpoint that cannot be opened;
* 130: interrupted (Ctrl-C); 141: the standard output was closed early (broken pipe,
  e.g. ``promplan call ... | head -c 10``).

Failures print one line ``promplan <command>: error: ...`` on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Sequence
from types import ModuleType

from promplan import PromplanError, __version__
from promplan.errors import InvalidInputError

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


#: Exit codes (see the module docstring).
EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED, EXIT_BROKEN_PIPE = 1, 2, 130, 141


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, ModuleType]]:
    """Build the argument parser with every available subcommand.

    Returns the parser and, per subcommand name, its module; each module's subparser is
    set as its ``parser`` default (``args.parser``), for errors found after parsing.
    """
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
        p.set_defaults(parser=p)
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
    args, extra = parser.parse_known_args(argv)
    if not args.command:
        if extra:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        parser.print_help()
        return EXIT_USAGE
    if extra:  # named by the subcommand's own usage line (promplan call: error: ...)
        args.parser.error(f"unrecognized arguments: {' '.join(extra)}")
    module = loaded[args.command]
    check = getattr(module, "check_args", None)
    problem = check(args) if check is not None else None
    if problem:
        args.parser.error(problem)  # usage and the message on stderr, exit 2
    return _run(module, args)


def _readable(exc: Exception) -> str:
    """An error's text on one line, without the Rust source locations Zenoh's errors
    carry (``... (os error 98) at /root/.cargo/.../tcp.rs:61.``)."""
    return " ".join(re.sub(r" at \S+?\.rs:\d+\.?", "", str(exc)).split())


def _run(module: ModuleType, args: argparse.Namespace) -> int:
    """Run a parsed subcommand; every expected failure is one stderr line and a code."""
    name = f"promplan {args.command}"
    try:
        code = int(module.run(args))
        sys.stdout.flush()  # a closed pipe fails here, not in the interpreter's exit
        return code
    except BrokenPipeError:
        # stdout's reader went away: no more output, and none at the interpreter's exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        print(f"{name}: error: the standard output was closed before the output was "
              "written (broken pipe)", file=sys.stderr)
        return EXIT_BROKEN_PIPE
    except PromplanError as exc:
        print(f"{name}: error: {_readable(exc)}", file=sys.stderr)
        return EXIT_USAGE if isinstance(exc, InvalidInputError) else EXIT_FAILED
    except UnicodeDecodeError as exc:  # a request or results file that is not UTF-8 text
        print(f"{name}: error: an input file is not UTF-8 text ({exc.reason} at byte "
              f"{exc.start})", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        if exc.filename is None:
            raise  # not a file this command was given: a bug, keep its traceback
        print(f"{name}: error: cannot open {exc.filename}: {exc.strerror}",
              file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
