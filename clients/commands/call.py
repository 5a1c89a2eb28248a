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
import random
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from promplan.clients.commands.arguments import check_client_arguments
from promplan.errors import InvalidInputError

if TYPE_CHECKING:
    from promplan.clients.client import Client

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
    text = sys.stdin.read() if source == "-" else Path(source).read_text(encoding="utf-8")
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


def send_envelope(client: Client, operation: str, envelope: Mapping[str, Any], *,
                  server: str | None = None) -> dict[str, Any]:
    """Send a whole request envelope once, unchanged, and return the reply envelope.

    The server is ``server``, else one of the discovered servers with the fewest of the
    client's requests outstanding (on its worker-private key, as :class:`Client` does),
    else the public key. Raises what :meth:`Client.request_raw` raises: a
    :class:`~promplan.service.errors.ServiceError` subclass for an error reply,
    :class:`Timeout` or :class:`NoResponder`.
    """
    import zenoh

    from promplan.clients.client import ClientError, NoResponder, Timeout
    from promplan.service.codec import BINARY_ENCODING, JSON_ENCODING, decode, encode
    from promplan.service.errors import ServiceError, error_from_code
    from promplan.service.server import KEY_PREFIX, private_prefix

    if server is None:
        alive = client.servers(wait=client.discovery_timeout)
        load = client.outstanding()
        least = min((load.get(s, 0) for s in alive), default=0)
        server = random.choice([s for s in alive if load.get(s, 0) == least] or [None])
    prefix = KEY_PREFIX if server is None else private_prefix(server)
    key = f"{prefix}/{operation}"
    wait = _wait_for(envelope, client.timeout)
    encoding = BINARY_ENCODING if client.format == "binary" else JSON_ENCODING
    replies = client.session.get(key, payload=encode(dict(envelope), client.format),
                                 encoding=zenoh.Encoding(encoding),
                                 attachment=f"{wait * 1e3:.3f}".encode(), timeout=wait)
    for reply in replies:
        if reply.ok is not None:
            doc = decode(reply.ok.payload.to_bytes(), client.format)
            if isinstance(doc, dict) and "result" in doc:
                return doc
            raise ClientError(f"malformed reply from {server}: {str(doc)[:200]}")
        raw = reply.err.payload.to_bytes() if reply.err is not None else b""
        try:
            doc = decode(raw, client.format)
        except ServiceError:
            doc = None
        if isinstance(doc, dict) and isinstance(doc.get("error"), dict):
            err = doc["error"]
            raise error_from_code(str(err.get("code")), str(err.get("message")),
                                  field=err.get("field"), request_id=doc.get("id"),
                                  server=doc.get("server"))
        text = raw.decode(errors="replace")
        if text.strip().lower() == "timeout":
            raise Timeout(f"{operation}: no reply within {wait:.3g} s "
                          f"(server {server or 'any'})")
        raise ClientError(f"{operation}: error reply without a promplan error body: "
                          f"{text[:200]}")
    where = f"server {server}" if server else "any server"
    raise NoResponder(f"{operation}: no reply from {where} (no server running, an "
                      "access-control denial, a refused TLS handshake or login, or the "
                      "server went away)")


def run(args: argparse.Namespace) -> int:
    """Send the request; print the reply envelope; exit 1 on an error reply."""
    from promplan.clients.client import ClientError, client_from_args
    from promplan.service.codec import encode_json
    from promplan.service.errors import ServiceError

    data = read_request(args.request)
    with client_from_args(args) as client:
        try:
            if is_envelope(data):
                doc = send_envelope(client, args.operation, data, server=args.server)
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
