"""``promplan serve``: run a planning server until Ctrl-C or SIGTERM."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from promplan.clients.commands.arguments import int_at_least, positive_float

HELP = "run a promplan server (Zenoh queryables on promplan/v1/<operation>)"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the server's options."""
    from promplan.service.config import DEFAULT_ENDPOINT
    from promplan.service.cpu_latency import CPU_LATENCY_DEVICE, CPU_LATENCY_MODES

    parser.add_argument("--config", help="Zenoh JSON5 configuration file (client/peer mode, "
                        "endpoints, TLS, ACL, user/password); default: a peer listening on "
                        f"{DEFAULT_ENDPOINT}")
    parser.add_argument("--mode", choices=["peer", "client"], help="override the Zenoh mode")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help="listen endpoint (repeatable), e.g. tcp/127.0.0.1:17447")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="connect endpoint (repeatable), e.g. a router tcp/10.0.0.1:7447")
    parser.add_argument("--workers", type=int_at_least(1), default=None,
                        help="worker processes, >= 1 (default: the core count)")
    parser.add_argument("--max-queue", type=int_at_least(1), default=64,
                        help="requests that may wait, both for a dispatch thread and "
                        "for a worker process, >= 1; beyond it requests get 'overloaded' "
                        "(default 64)")
    parser.add_argument("--max-request-bytes", type=int_at_least(1),
                        default=16 * 1024 * 1024,
                        help="largest accepted request payload in bytes, >= 1 "
                        "(default 16 MiB)")
    parser.add_argument("--inline-bytes", type=int_at_least(0), default=65_536,
                        help="light operations (conditioning, REPS/PI2) up to this request "
                        "size run on the dispatch threads, >= 0; 0: every request to a "
                        "worker (default 65536)")
    parser.add_argument("--default-deadline-ms", type=positive_float, default=60_000.0,
                        help="deadline of a request that sends none [ms], > 0 (default "
                        "60000)")
    parser.add_argument("--cpu-latency", choices=list(CPU_LATENCY_MODES), default="auto",
                        help="keep idle CPUs polling (a system-wide PM QoS request on "
                        f"{CPU_LATENCY_DEVICE}): 'burst' while requests flow, 'hold' "
                        "always, 'off' never; 'auto' (default): 'burst' when this process "
                        "may open the device, else 'off'")
    parser.add_argument("--max-deadline-ms", type=positive_float, default=600_000.0,
                        help="longest deadline granted [ms], > 0 and >= "
                        "--default-deadline-ms (default 600000)")


def check_args(args: argparse.Namespace) -> str | None:
    """The deadlines' order (each option's range is checked by its type)."""
    if args.default_deadline_ms > args.max_deadline_ms:
        return (f"argument --default-deadline-ms: expected at most --max-deadline-ms "
                f"({args.max_deadline_ms:g}), got {args.default_deadline_ms:g}")
    return None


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
                    inline_bytes=args.inline_bytes,
                    default_deadline_ms=args.default_deadline_ms,
                    max_deadline_ms=args.max_deadline_ms)
    conf = server_config(args.config, mode=args.mode, listen=args.listen,
                         connect=args.connect)
    server = serve(conf, workers=args.workers, limits=limits, cpu_latency=args.cpu_latency)
    try:
        ops = ", ".join(sorted(server.operations))
        print(f"promplan server {server.server_id} ready: {server.limits.workers} workers, "
              f"cpu latency {server.cpu_latency.mode}, operations: {ops}", file=sys.stderr,
              flush=True)
        stop.wait()
    finally:
        server.close()
        print("promplan server stopped", file=sys.stderr, flush=True)
    return 0
