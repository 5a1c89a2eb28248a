"""A process that owns its Zenoh session serves promplan on it (``attach``) and queries
itself through the same session; the session stays open after the server closes.

``python -m promplan.clients.examples.embedded --listen tcp/127.0.0.1:7448``
"""

from __future__ import annotations

import zenoh

from promplan.clients.client import Client
from promplan.service.server import attach


def main(config: zenoh.Config, workers: int = 1) -> list[str]:
    """Attach the promplan queryables to a session opened on ``config``, list the
    operations through the same session, detach; returns the operations."""
    with zenoh.open(config) as session:
        server = attach(session, workers=workers, log=lambda _msg: None)
        try:
            with Client(session=session, timeout=30) as client:
                client.servers(wait=5)
                info = client.info()
                print(f"server {info.server[:8]} in this process serves "
                      f"{len(info.operations)} operations")
                operations = [o.name for o in info.operations]
        finally:
            server.close()
        session.put("example/still-open", b"yes")  # the session is still ours
    return operations


def _config(mode: str, listen: list[str], connect: list[str] | None,
            path: str | None) -> zenoh.Config:
    """``--config`` as it is (options override only what they name), or a peer."""
    import json

    conf = zenoh.Config() if not path else zenoh.Config.from_file(path)
    if not path:
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    return conf


if __name__ == "__main__":
    import sys

    from promplan.clients.examples._args import parser, run

    p = parser("attach promplan to a session this process owns")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", default=[])
    args = p.parse_args()
    sys.exit(run("embedded", lambda: main(_config(args.mode, args.listen, args.connect,
                                                  args.config))))
