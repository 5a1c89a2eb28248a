"""``promplan batch requests.jsonl -o results.jsonl``: many requests, resumable."""

from __future__ import annotations

import argparse
import sys

from promplan.clients.commands.arguments import check_client_arguments, int_at_least

HELP = "run a JSONL file of requests over all discovered servers (resumable)"

check_args = check_client_arguments


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the files, the concurrency and the client options."""
    from promplan.clients.client import add_client_arguments

    parser.add_argument("requests", help='JSONL: {"id": ..., "operation": ..., "params": {}}')
    parser.add_argument("-o", "--output", required=True,
                        help="JSONL results (appended; rerun to resume)")
    parser.add_argument("-j", "--concurrency", type=int_at_least(1), default=8,
                        help="requests in flight, >= 1 (default 8)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_client_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Run the batch; 0 when every request has a final answer, 1 otherwise."""
    from promplan.clients.batch import read_requests, run_batch
    from promplan.clients.client import client_from_args

    read_requests(args.requests)  # bad input fails before any connection
    with open(args.output, "a", encoding="utf-8"):  # so does an unwritable output
        pass
    with client_from_args(args) as client:
        client.servers(wait=2.0)
        summary = run_batch(args.requests, args.output, client,
                            concurrency=args.concurrency, progress=not args.no_progress)
    for line in summary.lines():
        print(line, file=sys.stderr)
    return 0 if summary.pending == 0 and summary.failed == 0 else 1
