"""Command-line options shared by the examples (zenoh-python's ``--connect``/``--mode``)."""

from __future__ import annotations

import argparse
import json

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
