"""``promplan info``: what the running servers (or this installation) offer."""

from __future__ import annotations

import argparse
import json

from promplan.clients.commands.arguments import check_client_arguments

HELP = "show the servers' version, operations, robots and limits (--local: no Zenoh)"

check_args = check_client_arguments


def configure(parser: argparse.ArgumentParser) -> None:
    """Add ``--local`` and the client options."""
    from promplan.clients.client import add_client_arguments

    parser.add_argument("--local", action="store_true",
                        help="describe this installation without contacting a server")
    add_client_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Print a JSON list with one info object per discovered server (``--local``: one
    object describing this installation)."""
    from promplan.service.operations import call

    if args.local:
        print(json.dumps(call("info", {}).model_dump(mode="json"), indent=2))
        return 0
    from promplan.clients.client import client_from_args

    with client_from_args(args) as client:
        servers = client.servers(wait=min(args.timeout, 2.0))
        client.discovery_timeout = 0.0  # waited just now: do not wait again per request
        targets: list[str | None] = list(servers) if servers else [None]
        replies = [client.info(server=server).model_dump(mode="json") for server in targets]
    print(json.dumps(replies, indent=2))
    return 0
