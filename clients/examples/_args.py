"""Command-line options shared by the examples (zenoh-python's ``--connect``/``--mode``)."""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from typing import Any

import zenoh

from promplan.service.config import DEFAULT_ENDPOINT


def parser(description: str) -> argparse.ArgumentParser:
    """An argument parser with ``--connect`` (repeatable), ``--mode`` and ``--config``."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"endpoint to connect to (default {DEFAULT_ENDPOINT})")
    p.add_argument("--mode", choices=["peer", "client"], default="peer")
    p.add_argument("--config", help="a Zenoh JSON5 configuration file instead")
    return p


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The Zenoh configuration of the options: multicast scouting off, as promplan's."""
    if args.config:
        return zenoh.Config.from_file(args.config)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(args.mode))
    conf.insert_json5("connect/endpoints", json.dumps(args.connect or [DEFAULT_ENDPOINT]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def run(name: str, body: Callable[[], Any], failed: Callable[[Any], bool] = lambda _r: False
        ) -> int:
    """Run an example's ``main`` from the shell: a failure is one line on stderr and exit
    code 1 (2 for a bad option or configuration), never a traceback."""
    from promplan.errors import PromplanError

    try:
        result = body()
    except (zenoh.ZError, OSError, ValueError) as exc:
        text = re.sub(r" at \S+?\.rs:\d+\.?", "", str(exc))  # (Zenoh's Rust locations)
        print(f"{name}: error: {' '.join(text.split())}", file=sys.stderr)
        return 2
    except PromplanError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 1
    return 1 if failed(result) else 0
