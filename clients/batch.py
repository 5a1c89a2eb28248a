"""Batch planning: a JSONL file of requests in, a JSONL file of results out.

Input lines: ``{"id": "r1", "operation": "condition_gaussian", "params": {...}}``
(``id`` defaults to ``line-<n>``; ids must be unique). Output lines, one per finished
request, appended and flushed as each result arrives::

    {"id": "r1", "operation": "...", "ok": true, "server": "...", "result": {...}}
    {"id": "r2", "operation": "...", "ok": false, "error": {"code": "...", ...}}

Requests run with bounded concurrency over all discovered servers (the client's
least-outstanding choice). A final answer (a result, or an error the request itself
caused: ``invalid_request``, ``unsupported_version``, ``infeasible``,
``deadline_exceeded``) is written; a transient failure that outlived the client's
retries (no responder, timeout, ``overloaded``, ``internal``) is not, so rerunning the
same command resumes: ids already in the output are skipped, a torn last line from a
crash is cut off, and nothing is lost or duplicated. When a request finds no server and
none is alive any more, no further request is started (each would wait the client's
discovery time): the run stops with the rest pending.

The :class:`BatchSummary` describes the results file after the run, not only what the
run did: ``complete`` (every request has a final answer) and ``failures`` (final error
answers, from this run and from earlier ones) are the same on a rerun over a finished
file as at the end of the run that finished it.
"""

from __future__ import annotations

import json
import os
import threading
from collections import Counter
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, as_completed, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from promplan.clients.client import Client, ClientError
from promplan.errors import InvalidInputError
from promplan.service.errors import ServiceError

__all__ = [
    "BatchRequest",
    "BatchSummary",
    "finished_ids",
    "finished_records",
    "read_requests",
    "run_batch",
]

@dataclass(frozen=True)
class BatchRequest:
    """One line of the requests file."""

    id: str
    operation: str
    params: dict[str, Any]


@dataclass
class BatchSummary:
    """What a batch run did, and the state of the results file after it.

    Attributes
    ----------
    total : int
        Requests in the requests file.
    skipped : int
        Requests already answered in the results file before this run.
    failed_before : int
        Of the skipped, those whose answer is a final error.
    ok, failed : int
        Results and final errors written by this run.
    pending : int
        Requests left without a final answer (transient failures, or not started after
        the run stopped): rerun to resume.
    stopped : str or None
        Why the run stopped before starting every request (no server reachable).
    """

    total: int = 0
    skipped: int = 0
    ok: int = 0
    failed: int = 0
    pending: int = 0
    failed_before: int = 0
    stopped: str | None = None
    errors: Counter[str] = field(default_factory=Counter)
    servers: Counter[str] = field(default_factory=Counter)

    @property
    def complete(self) -> bool:
        """Every request of the file has a final answer (a result or a final error)."""
        return self.pending == 0

    @property
    def failures(self) -> int:
        """Final error answers in the results file (this run's and earlier runs')."""
        return self.failed + self.failed_before

    def lines(self) -> list[str]:
        """A readable summary."""
        resume = " (rerun to resume)" if self.pending else ""
        before = f" ({self.failed_before} of them failed)" if self.failed_before else ""
        out = [f"{self.total} requests: {self.skipped} already done{before}, {self.ok} ok, "
               f"{self.failed} failed, {self.pending} not finished{resume}"]
        if self.stopped:
            out.append(f"stopped: {self.stopped}; the unfinished requests were not sent")
        if self.errors:
            out.append("errors: " + ", ".join(f"{k} {v}" for k, v in sorted(self.errors.items())))
        if self.servers:
            out.append("servers: " + ", ".join(f"{k[:8]} {v}"
                                               for k, v in sorted(self.servers.items())))
        return out


def read_requests(path: str | Path) -> list[BatchRequest]:
    """Parse the requests file (blank lines ignored); bad lines raise InvalidInputError."""
    requests: list[BatchRequest] = []
    seen: set[str] = set()
    with open(path, "rb") as f:
        for n, raw in enumerate(f, 1):
            where = f"{path}:{n}"
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise InvalidInputError(where, "UTF-8 JSON text",
                                        f"{exc.reason} at byte {exc.start}") from exc
            if not line.strip():
                continue
            try:
                doc = json.loads(line)
            except json.JSONDecodeError as exc:
                raise InvalidInputError(where, "a JSON object per line", str(exc)) from exc
            if not isinstance(doc, dict) or not isinstance(doc.get("operation"), str):
                raise InvalidInputError(where, 'an object with "operation" (and "params")',
                                        line.strip()[:80])
            rid = str(doc.get("id", f"line-{n}"))
            if rid in seen:
                raise InvalidInputError(where, "unique request ids", f"duplicate id {rid!r}")
            seen.add(rid)
            params = doc.get("params", {})
            if not isinstance(params, dict):
                raise InvalidInputError(f"{where}.params", "an object", type(params).__name__)
            requests.append(BatchRequest(rid, doc["operation"], params))
    return requests


def finished_records(path: str | Path) -> dict[str, bool]:
    """Id -> ``ok`` of every answer in a results file; a torn (unterminated) last line
    is cut off (the file is truncated to its last complete line)."""
    p = Path(path)
    if not p.exists():
        return {}
    data = p.read_bytes()
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        with open(p, "r+b") as f:
            f.truncate(cut)
        data = data[:cut]
    records: dict[str, bool] = {}
    for line in data.splitlines():
        try:
            doc = json.loads(line.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            continue  # not one of our records: its request is run again
        if isinstance(doc, dict) and "id" in doc:
            records[str(doc["id"])] = doc.get("ok") is True
    return records


def finished_ids(path: str | Path) -> set[str]:
    """Ids already in a results file (see :func:`finished_records`)."""
    return set(finished_records(path))


def _run_one(client: Client, request: BatchRequest) -> dict[str, Any]:
    try:
        doc = client.request_raw(request.operation, request.params, request_id=request.id)
    except ServiceError as exc:
        transient = exc.retryable  # (overloaded, a crashed worker's internal)
        return {"id": request.id, "operation": request.operation, "ok": False,
                "server": exc.server, "error": exc.to_dict(), "_transient": transient}
    except ClientError as exc:
        return {"id": request.id, "operation": request.operation, "ok": False,
                "error": {"code": type(exc).__name__, "message": str(exc)},
                "_transient": True}
    except Exception as exc:  # a bug on this side: recorded, never the end of the batch
        return {"id": request.id, "operation": request.operation, "ok": False,
                "error": {"code": "internal", "message": f"client side: "
                          f"{type(exc).__name__}: {exc}"}, "_transient": False}
    return {"id": request.id, "operation": request.operation, "ok": True,
            "server": doc.get("server"), "result": doc.get("result")}


def _progress(total: int, initial: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, unit="req",
                dynamic_ncols=True)


def _bounded(executor: ThreadPoolExecutor, client: Client, todo: Iterator[BatchRequest],
             concurrency: int, stop: threading.Event) -> Iterator[Future[dict[str, Any]]]:
    """Futures of the requests, at most ``concurrency`` running; none is started once
    ``stop`` is set (the running ones still finish)."""
    running: set[Future[dict[str, Any]]] = set()
    for request in todo:
        if stop.is_set():
            break
        running.add(executor.submit(_run_one, client, request))
        if len(running) >= concurrency:
            done, running = wait(running, return_when=FIRST_COMPLETED)
            yield from done
    yield from as_completed(running)


def _write(out: IO[str], lock: threading.Lock, record: dict[str, Any]) -> None:
    from promplan.service.codec import encode_json

    line = encode_json(record).decode() + "\n"
    with lock:
        out.write(line)
        out.flush()
        os.fsync(out.fileno())


def run_batch(requests: str | Path | Sequence[BatchRequest], results_path: str | Path,
              client: Client, *, concurrency: int = 8, progress: bool = True) -> BatchSummary:
    """Run every request not yet in ``results_path``; append each final answer.

    Parameters
    ----------
    requests : path or sequence of BatchRequest
        The JSONL requests file (read by :func:`read_requests`) or its parsed requests.
    results_path : path
        JSONL out (appended; created if missing).
    client : Client
        Connected client (its servers are discovered through liveliness).
    concurrency : int
        Requests in flight at once (over all servers).
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    BatchSummary
        Counts of this run and the state of the results file after it.

    Raises
    ------
    InvalidInputError
        A malformed requests file or ``concurrency < 1``.
    OSError
        A requests or results file that cannot be read or written.
    """
    if concurrency < 1:
        raise InvalidInputError("concurrency", "an integer >= 1", repr(concurrency))
    if isinstance(requests, (str, Path)):
        requests = read_requests(requests)
    done = finished_records(results_path)
    summary = BatchSummary(total=len(requests))
    todo = [r for r in requests if r.id not in done]
    summary.skipped = len(requests) - len(todo)
    summary.failed_before = sum(1 for r in requests if done.get(r.id) is False)
    lock = threading.Lock()
    stop = threading.Event()
    bar = _progress(len(requests), summary.skipped, progress)
    try:
        with open(results_path, "a", encoding="utf-8") as out, \
                ThreadPoolExecutor(max_workers=concurrency) as executor:
            for future in _bounded(executor, client, iter(todo), concurrency, stop):
                record = future.result()
                if record.pop("_transient", False):
                    summary.errors[str(record["error"]["code"])] += 1
                    if record["error"]["code"] == "NoResponder" and not client.servers():
                        # no server alive: every other request would wait the client's
                        # discovery time for nothing (QA: 514 requests, 132 s)
                        stop.set()
                        summary.stopped = ("no server reachable (none alive after the "
                                           "client's discovery wait)")
                    continue
                _write(out, lock, record)
                if record["ok"]:
                    summary.ok += 1
                    summary.servers[str(record.get("server"))] += 1
                else:
                    summary.failed += 1
                    summary.errors[str(record["error"]["code"])] += 1
                bar.update(1)
    finally:
        bar.close()
    summary.pending = len(todo) - summary.ok - summary.failed  # (transient or not started)
    return summary
