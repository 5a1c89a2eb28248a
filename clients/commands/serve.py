"""``promplan serve``: run a planning server until Ctrl-C or SIGTERM."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

HELP = "run a promplan server (Zenoh queryables on promplan/v1/<operation>)"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the server's options."""
    from promplan.service.config import DEFAULT_ENDPOINT

    parser.add_argument("--config", help="Zenoh JSON5 configuration file (client/peer mode, "
                        "endpoints, TLS, ACL, user/password); default: a peer listening on "
                        f"{DEFAULT_ENDPOINT}")
    parser.add_argument("--mode", choices=["peer", "client"], help="override the Zenoh mode")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help="listen endpoint (repeatable), e.g. tcp/127.0.0.1:17447")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="connect endpoint (repeatable), e.g. a router tcp/10.0.0.1:7447")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes (default: the core count)")
    parser.add_argument("--max-queue", type=int, default=64,
                        help="requests that may wait, both for a dispatch thread and "
                        "for a worker process; beyond it requests get 'overloaded'")
    parser.add_argument("--max-request-bytes", type=int, default=16 * 1024 * 1024,
                        help="largest accepted request payload")
    parser.add_argument("--inline-bytes", type=int, default=65_536,
                        help="light operations (conditioning, REPS/PI2) up to this request "
                        "size run on the dispatch threads; 0: every request to a worker")


class StopSignal:
    """Catches SIGTERM from construction on (so a stop right after start-up is clean)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.previous = signal.signal(signal.SIGTERM, lambda *_: self.event.set())

    def wait(self) -> None:
        """Block until SIGINT or SIGTERM, then restore the previous SIGTERM handler."""
        try:
            while not self.event.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            signal.signal(signal.SIGTERM, self.previous)


def run(args: argparse.Namespace) -> int:
    """Serve until interrupted; 0 on a clean shutdown."""
    from promplan.service.config import server_config
    from promplan.service.operations import Limits
    from promplan.service.server import serve

    stop = StopSignal()
    limits = Limits(max_queue=args.max_queue, max_request_bytes=args.max_request_bytes,
                    inline_bytes=args.inline_bytes)
    conf = server_config(args.config, mode=args.mode, listen=args.listen,
                         connect=args.connect)
    server = serve(conf, workers=args.workers, limits=limits)
    try:
        ops = ", ".join(sorted(server.operations))
        print(f"promplan server {server.server_id} ready: {server.limits.workers} workers, "
              f"operations: {ops}", file=sys.stderr, flush=True)
        stop.wait()
    finally:
        server.close()
        print("promplan server stopped", file=sys.stderr, flush=True)
    return 0
