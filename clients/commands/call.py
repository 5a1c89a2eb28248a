"""``promplan call <operation> [request.json]``: one request from the shell, reply printed."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from promplan.clients.commands.arguments import check_client_arguments
from promplan.errors import InvalidInputError

HELP = "send one request to the service and print the reply (JSON)"

check_args = check_client_arguments


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the operation, the request file and the client options."""
    from promplan.clients.client import add_client_arguments

    parser.add_argument("operation", help="operation name (see `promplan info`)")
    parser.add_argument("request", nargs="?", default=None,
                        help="JSON file with the operation's params ('-' for stdin; "
                        "default: no params)")
    parser.add_argument("--server", help="pin a server id (default: least loaded)")
    add_client_arguments(parser)


def read_request(source: str | None) -> dict[str, Any]:
    """The JSON object of a request file (``"-"``: stdin; None: ``{}``).

    Raises OSError when the file cannot be read and :class:`InvalidInputError` (naming
    the file) when it is not one JSON object.
    """
    if source is None:
        return {}
    name = "request (stdin)" if source == "-" else f"request file {source}"
    text = sys.stdin.read() if source == "-" else Path(source).read_text(encoding="utf-8")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInputError(name, "one JSON object", f"invalid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise InvalidInputError(name, "one JSON object", type(data).__name__)
    return data


def run(args: argparse.Namespace) -> int:
    """Send the request; print the reply envelope; exit 1 on an error reply."""
    from promplan.clients.client import ClientError, client_from_args
    from promplan.service.codec import encode_json
    from promplan.service.errors import ServiceError

    params = read_request(args.request)
    if "params" in params and "schema" in params:
        params = params["params"]
    with client_from_args(args) as client:
        try:
            doc = client.request_raw(args.operation, params, server=args.server)
        except ServiceError as exc:
            print(encode_json({"id": exc.request_id, "server": exc.server,
                               "error": exc.to_dict()}).decode())
            print(f"promplan call: error: {exc}", file=sys.stderr)
            return 1
        except ClientError as exc:
            print(f"promplan call: error: {exc}", file=sys.stderr)
            return 1
    print(encode_json(doc).decode())
    return 0
