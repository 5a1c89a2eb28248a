"""``promplan router``: run a Zenoh router (a session in router mode) until Ctrl-C."""

from __future__ import annotations

import argparse
import sys

from promplan.errors import InvalidInputError

HELP = "run a Zenoh router so servers and clients on several machines meet"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the router's options."""
    from promplan.service.config import DEFAULT_ROUTER_ENDPOINT

    parser.add_argument("--config", help="Zenoh JSON5 configuration (the format zenohd "
                        "reads: endpoints, TLS/mTLS, access control, user/password)")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help=f"listen endpoint (repeatable; default {DEFAULT_ROUTER_ENDPOINT})")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="another router to connect to (repeatable)")


def run(args: argparse.Namespace) -> int:
    """Route until interrupted; a configuration or endpoint that cannot be opened (a
    taken listen port) is an :class:`InvalidInputError` (exit 2), as for ``serve``."""
    import zenoh

    from promplan.clients.commands.serve import StopSignal
    from promplan.service.router import open_router

    stop = StopSignal()
    try:
        session = open_router(args.config, listen=args.listen, connect=args.connect)
    except zenoh.ZError as exc:  # e.g. the listen endpoint is taken
        raise InvalidInputError("config", "a Zenoh router configuration this process can "
                                "open", str(exc)) from exc
    try:
        print(f"promplan router {session.zid()} ready", file=sys.stderr, flush=True)
        stop.wait()
    finally:
        session.close()
    return 0
