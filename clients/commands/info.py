"""``promplan info``: what the running servers (or this installation) offer."""

from __future__ import annotations

import argparse
import json
import time
from typing import TYPE_CHECKING

from promplan.clients.commands.arguments import check_client_arguments

if TYPE_CHECKING:
    from promplan.clients.client import Client

HELP = "show the servers' version, operations, robots and limits (--local: no Zenoh)"

check_args = check_client_arguments

#: Discovery has settled when no new server appeared for this long [s].
SETTLE = 0.4


def configure(parser: argparse.ArgumentParser) -> None:
    """Add ``--local`` and the client options."""
    from promplan.clients.client import add_client_arguments

    parser.add_argument("--local", action="store_true",
                        help="describe this installation without contacting a server")
    add_client_arguments(parser)


def discover_servers(client: Client, wait: float, settle: float = SETTLE) -> list[str]:
    """Ids of the servers alive, once discovery has settled.

    Liveliness tokens arrive one by one: after the first, keep collecting until no new
    server appeared for ``settle`` s, all within ``wait`` s (empty: none in ``wait``).
    """
    end = time.monotonic() + wait
    seen = set(client.servers(wait=wait))
    quiet_since = time.monotonic()
    while seen:
        now = time.monotonic()
        if now >= end or now - quiet_since >= settle:
            break
        time.sleep(min(0.05, end - now))
        current = set(client.servers())
        if current - seen:
            quiet_since = time.monotonic()
        seen |= current
    return client.servers() if seen else []


def run(args: argparse.Namespace) -> int:
    """Print a JSON list with one info object per discovered server (``--local``: one
    object describing this installation)."""
    from promplan.service.operations import call

    if args.local:
        print(json.dumps(call("info", {}).model_dump(mode="json"), indent=2))
        return 0
    from promplan.clients.client import client_from_args

    with client_from_args(args) as client:
        servers = discover_servers(client, wait=min(args.timeout, 2.0))
        client.discovery_timeout = 0.0  # waited just now: do not wait again per request
        targets: list[str | None] = list(servers) if servers else [None]
        replies = [client.info(server=server).model_dump(mode="json") for server in targets]
    print(json.dumps(replies, indent=2))
    return 0
