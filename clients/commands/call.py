"""``promplan call <operation> [request.json]``: one request from the shell, reply printed.

The request file holds either the operation's fields (``{"mean": ..., "cov": ...}``),
which are sent as the ``params`` of a fresh envelope (schema, id and deadline from the
client, retried on another server after a retryable failure), or a whole request
envelope (an object with a ``"schema"`` or a ``"params"`` key: ``{"schema": 1, "id":
"r1", "deadline_ms": 5000, "params": {...}}``), which is sent once exactly as it is:
its schema version, id and deadline are the server's to judge (an unsupported schema
comes back as ``unsupported_version``, a bad id or deadline as ``invalid_request``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from promplan.clients.commands.arguments import check_client_arguments
from promplan.errors import InvalidInputError

HELP = "send one request to the service and print the reply (JSON)"

EPILOG = """\
The request file holds the operation's fields, or a whole envelope ({"schema": 1, "id":
..., "deadline_ms": ..., "params": {...}}) that is sent as it is.
Exit codes: 0 a result was printed; 1 an error reply (printed on stdout as
{"id", "server", "error"}) or no reply; 2 a usage error or an unreadable or malformed
request file; 141 stdout closed early (broken pipe)."""

#: Grace [s] past an envelope's own deadline for the server's deadline_exceeded reply.
DEADLINE_GRACE = 1.0

#: Keys that make a request file an envelope rather than the operation's fields (no
#: operation has a field of these names).
ENVELOPE_MARKERS = frozenset({"schema", "params"})

check_args = check_client_arguments


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the operation, the request file and the client options."""
    from promplan.clients.client import add_client_arguments

    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("operation", help="operation name (see `promplan info`)")
    parser.add_argument("request", nargs="?", default=None,
                        help="JSON file with the operation's params or a whole request "
                        "envelope ('-' for stdin; default: no params)")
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
    try:
        text = sys.stdin.read() if source == "-" else Path(source).read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InvalidInputError(name, "UTF-8 JSON text",
                                f"{exc.reason} at byte {exc.start}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInputError(name, "one JSON object", f"invalid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise InvalidInputError(name, "one JSON object", type(data).__name__)
    return data


def is_envelope(data: Mapping[str, Any]) -> bool:
    """Whether a request file's object is a whole envelope (has "schema" or "params")."""
    return not ENVELOPE_MARKERS.isdisjoint(data)


def _wait_for(envelope: Mapping[str, Any], default: float) -> float:
    """How long to wait for the reply of ``envelope`` [s]: its own deadline (if it is a
    usable one) plus a grace for the server's reply, else the client's timeout."""
    deadline = envelope.get("deadline_ms")
    if (isinstance(deadline, (int, float)) and not isinstance(deadline, bool)
            and math.isfinite(deadline) and deadline > 0):
        return min(deadline / 1e3, 1e6) + DEADLINE_GRACE
    return default


def run(args: argparse.Namespace) -> int:
    """Send the request; print the reply envelope; exit 1 on an error reply."""
    from promplan.clients.client import ClientError, client_from_args
    from promplan.service.codec import encode_json
    from promplan.service.errors import ServiceError

    data = read_request(args.request)
    with client_from_args(args) as client:
        try:
            if is_envelope(data):
                doc = client.send_envelope(args.operation, data, server=args.server,
                                           timeout=_wait_for(data, client.timeout))
            else:
                doc = client.request_raw(args.operation, data, server=args.server)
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
