"""The worker process pool: CPU-bound operations run in processes, one request each.

Each worker is a separate Python process (Pinocchio and numpy hold the GIL) started with
``python -m promplan.service.worker_main`` (never forked from the Zenoh-threaded server,
and independent of the caller's ``__main__``), talking over its stdin/stdout pipes in
frames (:mod:`promplan.service.worker_main`). A slot thread in the server feeds each
worker one request at a time from a bounded admission queue. Because a worker holds at
most one request, a worker that dies is known to have died on exactly that request: it
is answered with an ``internal`` error and the worker is replaced. A worker that overruns
its request's deadline (plus :data:`DEADLINE_GRACE`) is killed and replaced, and the
request answered with ``deadline_exceeded``: no input can hang a query.

Protocol (pickled tuples): server -> worker ``(operation, payload, fmt, received_at)``
or ``None`` (exit); worker -> server ``("ready", pid)`` once, then per request
``("deadline", t)`` (once the deadline is known) and ``("reply", ok, payload, encoding)``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import select
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import promplan
from promplan.service.codec import Format
from promplan.service.dispatch import Reply, encode_error, peek_request_id
from promplan.service.errors import DeadlineExceeded, InternalError
from promplan.service.operations import Limits
from promplan.service.worker_main import read_frame, write_frame

__all__ = ["DEADLINE_GRACE", "Job", "WorkerPool", "default_workers"]

#: Seconds a worker may overrun a request's deadline before it is killed.
DEADLINE_GRACE = 1.0
#: Seconds a new worker may take to import and report ready.
START_TIMEOUT = 60.0


@dataclass
class Job:
    """One admitted request: what to run and where the reply goes."""

    operation: str
    payload: bytes
    fmt: Format
    received_at: float
    respond: Callable[[Reply], None]


def default_workers() -> int:
    """The default worker count: the number of cores."""
    return os.cpu_count() or 1


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    root = str(Path(promplan.__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    return env


class _WorkerDied(Exception):
    pass


class _Slot:
    """A worker process and the server thread that feeds it."""

    def __init__(self, pool: WorkerPool, index: int) -> None:
        self.pool = pool
        self.index = index
        self.process: subprocess.Popen[bytes] | None = None
        self.last_start = 0.0
        self.launch()
        self.thread = threading.Thread(target=self.run, name=f"promplan-slot-{index}",
                                       daemon=True)

    # -- process lifecycle -------------------------------------------------------------

    def launch(self) -> None:
        """Start the worker process (it reports ready asynchronously)."""
        self.last_start = time.monotonic()
        self.ready = False
        self.process = subprocess.Popen(
            [sys.executable, "-m", "promplan.service.worker_main", self.pool.server_id,
             json.dumps(dataclasses.asdict(self.pool.limits))],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=_child_env(), bufsize=0)

    def wait_ready(self) -> None:
        """Block until the worker reported ready (raises _WorkerDied if it did not)."""
        if self.ready:
            return
        message = self.receive(time.monotonic() + START_TIMEOUT)
        if not (isinstance(message, tuple) and message[0] == "ready"):
            raise _WorkerDied(f"unexpected first frame {message!r}")
        self.ready = True

    def receive(self, until: float | None) -> Any:
        """Next frame from the worker; None on timeout; _WorkerDied on EOF."""
        process = self.process
        if process is None or process.stdout is None:
            raise _WorkerDied("no process")
        fd = process.stdout.fileno()
        timeout = None if until is None else max(until - time.monotonic(), 0.0)
        readable, _, _ = select.select([fd], [], [], timeout)
        if not readable:
            return None
        try:
            return read_frame(fd)
        except (EOFError, OSError) as exc:
            raise _WorkerDied(str(exc)) from exc

    def stop(self, kill: bool) -> None:
        process, self.process = self.process, None
        if process is None:
            return
        if not kill and process.stdin is not None:
            try:
                write_frame(process.stdin, None)
                process.stdin.close()
                process.wait(5.0)
            except (BrokenPipeError, OSError, subprocess.TimeoutExpired):
                pass
        if process.poll() is None:
            process.kill()
        process.wait()
        for stream in (process.stdin, process.stdout):
            if stream is not None:
                stream.close()

    def replace(self, reason: str) -> None:
        exit_code = self.process.poll() if self.process is not None else None
        self.stop(kill=True)
        self.pool.restarts += 1
        self.pool.log(f"worker {self.index} replaced ({reason}, exit code {exit_code})")
        if time.monotonic() - self.last_start < 1.0:
            time.sleep(0.5)  # a worker dying at start-up must not spin
        self.launch()

    # -- serving ----------------------------------------------------------------------

    def run(self) -> None:
        while True:
            job = self.pool.queue.get()
            if job is None:
                self.stop(kill=False)
                return
            reply = self.serve(job)
            try:
                job.respond(reply)
            except Exception as exc:
                self.pool.log(f"reply to {job.operation} failed: {exc}")

    def serve(self, job: Job) -> Reply:
        try:
            self.wait_ready()
            process = self.process
            if process is None or process.stdin is None:
                raise _WorkerDied("no process")
            try:
                write_frame(process.stdin, (job.operation, job.payload, job.fmt,
                                            job.received_at))
            except (BrokenPipeError, OSError) as exc:
                raise _WorkerDied(str(exc)) from exc
            kill_at: float | None = None
            while True:
                message = self.receive(kill_at)
                if message is None:  # overran the deadline: stop it
                    self.replace("deadline overrun")
                    return self.error(job, DeadlineExceeded(
                        "the request overran its deadline; its worker was stopped"))
                if message[0] == "deadline":
                    left = float(message[1]) - time.time()
                    kill_at = time.monotonic() + max(left, 0.0) + DEADLINE_GRACE
                elif message[0] == "reply":
                    _, ok, payload, encoding = message
                    return Reply(ok, payload, encoding)
        except _WorkerDied as exc:
            pid = self.process.pid if self.process is not None else None
            self.replace(f"died: {exc}")
            return self.error(job, InternalError(
                f"worker {pid} died while serving this request; it was replaced, retry"))

    def error(self, job: Job, error: InternalError | DeadlineExceeded) -> Reply:
        error.request_id = peek_request_id(job.payload, job.fmt)
        return encode_error(error, job.operation, self.pool.server_id, job.fmt)


class WorkerPool:
    """``n_workers`` worker processes behind a bounded admission queue.

    Parameters
    ----------
    n_workers : int
        Number of worker processes (>= 1).
    server_id : str
        Echoed in replies.
    limits : Limits
        ``max_queue`` bounds the admission queue; the rest goes to the workers.
    log : callable, optional
        Receives one-line events (worker replaced).
    """

    def __init__(self, n_workers: int, server_id: str, limits: Limits,
                 log: Callable[[str], None] | None = None) -> None:
        self.server_id = server_id
        self.limits = limits
        self.log = log or (lambda _msg: None)
        self.queue: queue.Queue[Job | None] = queue.Queue(maxsize=max(limits.max_queue, 1))
        self.closing = False
        self.restarts = 0
        self.slots = [_Slot(self, i) for i in range(max(n_workers, 1))]
        try:
            for slot in self.slots:
                slot.wait_ready()
        except _WorkerDied as exc:
            for slot in self.slots:
                slot.stop(kill=True)
            raise InternalError(f"a worker process failed to start: {exc}") from exc
        for slot in self.slots:
            slot.thread.start()

    def submit(self, job: Job) -> bool:
        """Admit ``job`` (True) or refuse it because the queue is full (False)."""
        if self.closing:
            return False
        try:
            self.queue.put_nowait(job)
        except queue.Full:
            return False
        return True

    @property
    def pids(self) -> list[int]:
        """Process ids of the current workers."""
        return [s.process.pid for s in self.slots if s.process is not None]

    def close(self) -> None:
        """Serve what was admitted, then stop every worker and join every thread."""
        if self.closing:
            return
        self.closing = True
        for _ in self.slots:
            self.queue.put(None)
        for slot in self.slots:
            slot.thread.join()
