"""Argument types and checks shared by the subcommands (not a subcommand itself).

The converters are ``argparse`` ``type=`` callables: a value out of range is refused at
argument parsing, where argparse prints ``promplan <command>: error: argument
<option>: <message>`` with the usage and exits 2, before anything starts.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["check_client_arguments", "int_at_least", "positive_float"]


def int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer ``>= low`` (the message names the valid range)."""

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}")
        return value

    convert.__name__ = f"integer >= {low}"
    return convert


def positive_float(text: str) -> float:
    """An argparse type: a finite number ``> 0``."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def check_client_arguments(args: argparse.Namespace) -> str | None:
    """The error message of a nonsensical client option (``--timeout``), or None.

    ``add_client_arguments`` (promplan.clients.client) parses ``--timeout`` as a plain
    float; the command line refuses a budget that is not a finite number of seconds > 0.
    """
    timeout = getattr(args, "timeout", None)
    if timeout is not None and not (math.isfinite(timeout) and timeout > 0):
        return f"argument --timeout: expected a finite number of seconds > 0, got {timeout!r}"
    return None
