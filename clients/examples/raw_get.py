"""A plain Zenoh ``get`` on a promplan key: what any Zenoh client does, no promplan code.

``python -m promplan.clients.examples.raw_get [--connect tcp/10.0.0.2:7447] info``
``python -m promplan.clients.examples.raw_get condition_gaussian --request
'{"schema": 1, "params": {"mean": [0], "cov": [[4]], "H": [[1]], "y": [2]}}'``
"""

from __future__ import annotations

import json
from typing import Any

import zenoh


def main(config: zenoh.Config, operation: str = "info", request: dict[str, Any] | None = None,
         timeout: float = 10.0) -> list[tuple[bool, dict[str, Any]]]:
    """Send ``request`` (JSON; None: an empty payload) to ``promplan/v1/<operation>`` and
    print each reply; returns ``(ok, reply document)`` per reply (a promplan server sends
    exactly one)."""
    key = f"promplan/v1/{operation}"
    payload = b"" if request is None else json.dumps(request).encode()
    out = []
    with zenoh.open(config) as session:
        for reply in session.get(key, payload=payload, timeout=timeout):
            sample = reply.ok if reply.ok is not None else reply.err
            if sample is None:
                continue
            text = sample.payload.to_bytes()
            try:
                doc = json.loads(text)
            except ValueError:  # e.g. Zenoh's own "Timeout" error reply
                doc = {"error": {"code": "transport", "message": text.decode(errors="replace")}}
            out.append((reply.ok is not None, doc))
            print(f"{'result' if reply.ok is not None else 'error'} from {key}: "
                  f"{json.dumps(doc)[:300]}")
    if not out:
        print(f"no reply on {key} (no server reachable?)")
    return out


if __name__ == "__main__":
    import sys

    from promplan.clients.examples._args import config_from_args, parser, run

    p = parser("a plain Zenoh get on a promplan operation key")
    p.add_argument("operation", nargs="?", default="info")
    p.add_argument("--request", help="the request envelope as JSON (default: empty payload)")
    p.add_argument("--timeout", type=float, default=10.0)
    args = p.parse_args()
    sys.exit(run("raw_get", lambda: main(
        config_from_args(args), args.operation,
        None if args.request is None else json.loads(args.request), args.timeout),
        failed=lambda replies: not replies or not all(ok for ok, _ in replies)))
