"""``promplan batch requests.jsonl -o results.jsonl``: many requests, resumable."""

from __future__ import annotations

import argparse
import sys

from promplan.clients.commands.arguments import check_client_arguments, int_at_least

HELP = "run a JSONL file of requests over all discovered servers (resumable)"

#: Exit codes of a batch run: they describe the results file after the run, so a rerun
#: over a finished file exits as the run that finished it did.
EXIT_ALL_OK = 0  # every request has a final answer, all of them results
EXIT_UNFINISHED = 1  # some requests have no final answer yet: rerun to resume
EXIT_FINAL_ERRORS = 3  # every request has a final answer, some are final errors

EPILOG = f"""\
Each request gets one line in the results file: its result, or a final error (one the
request itself caused: invalid_request, unsupported_version, infeasible,
deadline_exceeded). Transient failures (no server, timeout, overloaded, internal) are
not written; rerunning the same command resumes with them, skipping the ids already in
the results file.

Exit codes (the state of the results file after the run; a rerun over a finished file
gives the same one):
  {EXIT_ALL_OK}  every request has a final answer and all of them are results
  {EXIT_UNFINISHED}  some requests are not finished (transient failures): rerun to resume
  2  usage error, or a requests/results file that cannot be read, written or parsed
  {EXIT_FINAL_ERRORS}  every request has a final answer, some of them final errors (see "ok": false
     lines; rerunning does not retry them)
  130  interrupted (what was written is kept: rerun to resume)"""

check_args = check_client_arguments


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the files, the concurrency and the client options."""
    from promplan.clients.client import add_client_arguments

    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("requests", help='JSONL: {"id": ..., "operation": ..., "params": {}}')
    parser.add_argument("-o", "--output", required=True,
                        help="JSONL results (appended; rerun to resume)")
    parser.add_argument("-j", "--concurrency", type=int_at_least(1), default=8,
                        help="requests in flight, >= 1 (default 8)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_client_arguments(parser)


def exit_code(complete: bool, failures: int) -> int:
    """The exit code of a batch whose results file is ``complete`` (every request has a
    final answer) and holds ``failures`` final errors."""
    if not complete:
        return EXIT_UNFINISHED
    return EXIT_FINAL_ERRORS if failures else EXIT_ALL_OK


def run(args: argparse.Namespace) -> int:
    """Run the batch; the exit code says what the results file holds (see EPILOG)."""
    from promplan.clients.batch import read_requests, run_batch
    from promplan.clients.client import client_from_args

    requests = read_requests(args.requests)  # bad input fails before any connection
    with open(args.output, "a", encoding="utf-8"):  # so does an unwritable output
        pass
    with client_from_args(args) as client:
        client.servers(wait=2.0)
        summary = run_batch(requests, args.output, client,
                            concurrency=args.concurrency, progress=not args.no_progress)
    for line in summary.lines():
        print(line, file=sys.stderr)
    return exit_code(summary.complete, summary.failures)
