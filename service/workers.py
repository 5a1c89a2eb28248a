"""The worker process pool: CPU-bound operations run in processes, one request each.

Each worker is a separate Python process (Pinocchio and numpy hold the GIL) started with
``python -m promplan.service.worker_main`` (never forked from the Zenoh-threaded server,
and independent of the caller's ``__main__``), talking over its stdin/stdout pipes in
frames (:mod:`promplan.service.worker_main`). A worker holds at most one request: an
admitted request is written straight to an idle worker's pipe by the thread that admitted
it (no thread hand-off on the way in), or waits in the bounded admission queue. One slot
thread per worker waits for its replies, answers the query and feeds the worker the next
queued request. A queued request's deadline is enforced while it waits: the pool's
queue-guard thread keeps a heap of the queued deadlines (the client's attachment
budget, and the request's own ``deadline_ms`` or the server's default, read from the
payload by that thread) and answers a request still queued at its deadline with
``deadline_exceeded``; it is never run. Taking a job off the queue (a slot, the guard)
happens under the pool's lock, so each job gets exactly one reply. A worker that dies
is known to have died on exactly its request: that request is answered with an
``internal`` error and the worker is replaced. A worker that overruns its request's
guard deadline (plus :data:`DEADLINE_GRACE`) is killed and replaced, and the request
answered with ``deadline_exceeded``: no input can hang a query.

Protocol (pickled tuples): server -> worker ``(operation, payload, fmt, received_at)``
or ``None`` (exit); worker -> server ``("ready", pid)`` once, then per request
``("deadline", at)`` (the request's own absolute deadline, once its envelope is decoded:
the guard uses the earlier of it and the client's attachment, so a raw Zenoh client's
``deadline_ms`` is enforced too) and ``("reply", ok, payload, encoding, error)`` (a
:class:`~promplan.service.dispatch.Reply`).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import heapq
import itertools
import json
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import promplan
from promplan.service.codec import Format
from promplan.service.dispatch import Reply, encode_error, peek_deadline, peek_request_id
from promplan.service.errors import DeadlineExceeded, InternalError
from promplan.service.operations import Limits
from promplan.service.worker_main import STOP_SIGNALS as _STOP_SIGNALS
from promplan.service.worker_main import read_frame, write_frame

__all__ = ["DEADLINE_GRACE", "Job", "WorkerPool", "default_workers"]

#: Seconds a worker may overrun a request's deadline before it is killed.
DEADLINE_GRACE = 1.0
#: Seconds a new worker may take to import and report ready.
START_TIMEOUT = 60.0
#: Seconds between a slot thread's checks of its guard deadline and of shutdown.
_POLL = 0.25


@dataclass(eq=False)
class Job:
    """One admitted request: what to run and where the reply goes (compared by identity)."""

    operation: str
    payload: bytes
    fmt: Format
    received_at: float
    respond: Callable[[Reply], None]
    guard: float = float("inf")
    """``time.time()`` [s] after which the worker serving this job is stopped."""
    waiting: bool = field(default=False, init=False, repr=False)
    """In the admission queue (changed only under the pool's lock)."""


def default_workers() -> int:
    """The default worker count: the number of cores."""
    return os.cpu_count() or 1


def _child_env() -> dict[str, str]:
    """Environment of a worker process: this package importable, and single-threaded
    BLAS (parallelism comes from the worker processes; BLAS threads on top of them
    oversubscribe the cores and make small factorisations 10-100x slower)."""
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    root = str(Path(promplan.__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    return env


class _WorkerDied(Exception):
    pass


class _Slot:
    """A worker process and the server thread that collects its replies."""

    def __init__(self, pool: WorkerPool, index: int) -> None:
        self.pool = pool
        self.index = index
        self.process: subprocess.Popen[bytes] | None = None
        self.current: Job | None = None
        self.last_start = 0.0
        self.ready = False
        self._send_lock = threading.Lock()
        self._unsent: Job | None = None  # given while the worker was being replaced
        self.launch()
        self.thread = threading.Thread(target=self.run, name=f"promplan-slot-{index}",
                                       daemon=True)

    # -- process lifecycle -------------------------------------------------------------

    def launch(self) -> None:
        """Start the worker process (it reports ready asynchronously).

        The worker starts with SIGINT and SIGTERM blocked (the signal mask of the
        launching thread, blocked around the spawn, is inherited): a Ctrl-C to the
        process group while its interpreter starts stays pending until the worker
        ignores both and unblocks them (:func:`~promplan.service.worker_main.main`),
        so it never interrupts a worker's start-up with a traceback."""
        self.last_start = time.monotonic()
        with self._send_lock:
            self.ready = False
        previous = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "promplan.service.worker_main", self.pool.server_id,
                 json.dumps(dataclasses.asdict(self.pool.limits))],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=_child_env(), bufsize=0)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)

    def wait_ready(self) -> None:
        """Block until the worker reported ready (raises _WorkerDied if it did not)."""
        if self.ready:
            return
        message = self.receive(time.monotonic() + START_TIMEOUT)
        if not (isinstance(message, tuple) and message[0] == "ready"):
            raise _WorkerDied(f"unexpected first frame {message!r}")
        with self._send_lock:
            self.ready = True

    def receive(self, until: float) -> Any:
        """Next frame from the worker; None on timeout; _WorkerDied on EOF."""
        process = self.process
        if process is None or process.stdout is None:
            raise _WorkerDied("no process")
        fd = process.stdout.fileno()
        readable, _, _ = select.select([fd], [], [], max(until - time.monotonic(), 0.0))
        if not readable:
            return None
        try:
            return read_frame(fd)
        except (EOFError, OSError) as exc:
            raise _WorkerDied(str(exc)) from exc

    def send(self, job: Job) -> None:
        """Write ``job`` to the worker (a dead pipe is noticed by the slot thread). While
        the worker is being replaced the job is kept and sent once the new one is ready
        (:meth:`take_unsent`), never dropped."""
        with self._send_lock:
            process = self.process
            if process is None or process.stdin is None or not self.ready:
                self._unsent = job
                return
            with contextlib.suppress(BrokenPipeError, OSError, ValueError):
                write_frame(process.stdin, (job.operation, job.payload, job.fmt,
                                            job.received_at))

    def peek_unsent(self) -> Job | None:
        """The job given while the worker was being replaced, if any (kept)."""
        with self._send_lock:
            return self._unsent

    def take_unsent(self) -> Job | None:
        """The job given while the worker was being replaced (and forget it)."""
        with self._send_lock:
            job, self._unsent = self._unsent, None
        return job

    def stop(self, kill: bool) -> None:
        with self._send_lock:
            process, self.process = self.process, None
            self.ready = False
        if process is None:
            return
        if not kill and process.stdin is not None:
            try:
                write_frame(process.stdin, None)
                process.stdin.close()
                process.wait(5.0)
            except (BrokenPipeError, OSError, ValueError, subprocess.TimeoutExpired):
                pass
        if process.poll() is None:
            process.kill()
        process.wait()
        for stream in (process.stdin, process.stdout):
            if stream is not None:
                stream.close()

    def replace(self, reason: str, answer: Callable[[], None] | None = None) -> None:
        """Kill the worker, run ``answer`` (reply to its request: the client hears at
        once, not after the new worker's start-up), then start a new worker."""
        exit_code = self.process.poll() if self.process is not None else None
        self.stop(kill=True)
        if answer is not None:
            answer()
        self.pool.restarts += 1
        self.pool.log(f"worker {self.index} replaced ({reason}, exit code {exit_code})")
        if time.monotonic() - self.last_start < 1.0:
            time.sleep(0.5)  # a worker dying at start-up must not spin
        self.launch()
        try:
            self.wait_ready()
        except _WorkerDied as exc:
            self.pool.log(f"worker {self.index} failed to start: {exc}")

    # -- serving ----------------------------------------------------------------------

    def run(self) -> None:
        while True:
            if self.current is None and self.pool.closing:
                self.stop(kill=False)
                return
            try:
                message = self.receive(time.monotonic() + _POLL)
            except _WorkerDied as exc:
                job, pid = self.current, (self.process.pid if self.process else None)
                if job is not None and job is not self.peek_unsent():  # the dead one had it
                    self.replace(f"died: {exc}", functools.partial(
                        self.finish, job, self.error(job, InternalError(
                            f"worker {pid} died while serving this request; it was "
                            "replaced, retry"))))
                else:
                    self.replace(f"died: {exc}")
                self.resend(self.take_unsent())
                continue
            job = self.current
            if message is None:
                if job is not None and time.time() > job.guard + DEADLINE_GRACE:
                    self.replace("deadline overrun", functools.partial(
                        self.finish, job, self.error(job, DeadlineExceeded(
                            "the request overran its deadline; its worker was stopped"))))
                    self.resend(self.take_unsent())
                continue
            if message[0] == "deadline" and job is not None:
                # the request's own deadline (a raw Zenoh client sends no attachment)
                own = float(message[1])
                if math.isfinite(own):
                    job.guard = min(job.guard, own)
            elif message[0] == "reply" and job is not None:
                self.finish(job, Reply(*message[1:]))

    def resend(self, job: Job | None) -> None:
        """Send ``job`` (given during a replacement) if it is still this slot's job; if no
        new worker could be started, answer it with an ``internal`` error instead."""
        if job is None or job is not self.current:
            return
        if self.ready:
            self.send(job)
        else:
            self.finish(job, self.error(job, InternalError(
                "no worker process could be started for this request; retry")))

    def finish(self, job: Job, reply: Reply) -> None:
        try:
            job.respond(reply)
        except Exception as exc:
            self.pool.log(f"reply to {job.operation} failed: {exc}")
        self.pool.release(self)

    def error(self, job: Job, error: InternalError | DeadlineExceeded) -> Reply:
        return _error_reply(job, error, self.pool.server_id)


def _error_reply(job: Job, error: InternalError | DeadlineExceeded, server_id: str) -> Reply:
    """The error reply to ``job`` (its request id echoed)."""
    error.request_id = peek_request_id(job.payload, job.fmt)
    return encode_error(error, job.operation, server_id, job.fmt)


class WorkerPool:
    """``n_workers`` worker processes behind a bounded admission queue.

    Parameters
    ----------
    n_workers : int
        Number of worker processes (>= 1).
    server_id : str
        Echoed in replies.
    limits : Limits
        ``max_queue`` bounds the requests waiting for a worker; the rest goes to them.
    log : callable, optional
        Receives one-line events (worker replaced).
    """

    def __init__(self, n_workers: int, server_id: str, limits: Limits,
                 log: Callable[[str], None] | None = None) -> None:
        self.server_id = server_id
        self.limits = limits
        self.log = log or (lambda _msg: None)
        self.closing = False
        self.restarts = 0
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)  # wakes the queue guard
        self._waiting: collections.deque[Job] = collections.deque()
        # queued deadlines: (time.time() [s], tie-break, job), stale entries included
        self._expiry: list[tuple[float, int, Job]] = []
        self._order = itertools.count()
        self._unread: list[Job] = []  # queued jobs whose payload's deadline is unread
        self._guard_stop = False
        self.expired = 0
        self.slots: list[_Slot] = []
        try:
            for i in range(max(n_workers, 1)):
                self.slots.append(_Slot(self, i))
            for slot in self.slots:
                slot.wait_ready()
        except BaseException as exc:  # also a Ctrl-C during start-up: stop what started
            for slot in self.slots:
                slot.stop(kill=True)
            if isinstance(exc, _WorkerDied):
                raise InternalError(f"a worker process failed to start: {exc}") from exc
            raise
        self._idle = list(reversed(self.slots))
        for slot in self.slots:
            slot.thread.start()
        self._guard = threading.Thread(target=self._guard_queue, name="promplan-queue-guard",
                                       daemon=True)
        self._guard.start()

    def submit(self, job: Job) -> bool:
        """Admit ``job`` (True) or refuse it because the queue is full (False)."""
        with self._lock:
            if self.closing:
                return False
            if not self._idle:
                if len(self._waiting) >= max(self.limits.max_queue, 1):
                    return False
                job.waiting = True
                self._waiting.append(job)
                self._expire_at(job.guard, job)
                self._unread.append(job)
                self._changed.notify()
                return True
            slot = self._idle.pop()
            slot.current = job
        slot.send(job)
        return True

    def release(self, slot: _Slot) -> None:
        """``slot`` finished its job: give it the next waiting one, or mark it idle."""
        with self._lock:
            if self._waiting:
                job = self._waiting.popleft()
                job.waiting = False
                slot.current = job
            else:
                slot.current = None
                self._idle.append(slot)
                return
        slot.send(job)

    # -- deadlines of queued jobs ------------------------------------------------------------

    def _expire_at(self, deadline: float, job: Job) -> None:
        """Answer ``job`` at ``deadline`` if it is still queued then (under the lock).
        Entries of jobs that left the queue stay until due, or until they outnumber the
        queue (then the heap is rebuilt: it never holds more than a few queues' worth)."""
        if deadline == float("inf"):
            return
        if len(self._expiry) > 2 * len(self._waiting) + 64:
            self._expiry = [e for e in self._expiry if e[2].waiting]
            heapq.heapify(self._expiry)
        heapq.heappush(self._expiry, (deadline, next(self._order), job))

    def _take_expired(self, now: float) -> list[tuple[Job, float]]:
        """Take every queued job whose deadline is at or before ``now`` off the queue
        (under the lock): they are this thread's to answer, and no slot's."""
        expired = []
        while self._expiry and self._expiry[0][0] <= now:
            deadline, _, job = heapq.heappop(self._expiry)
            if job.waiting:
                job.waiting = False
                self._waiting.remove(job)
                expired.append((job, deadline))
        return expired

    def _guard_queue(self) -> None:
        """The queue guard: read the deadline of each newly queued job from its payload,
        and answer each job still queued at its deadline with ``deadline_exceeded``."""
        while True:
            with self._changed:
                while not (self._guard_stop or self._unread or (
                        self._expiry and self._expiry[0][0] <= time.time())):
                    self._changed.wait(self._expiry[0][0] - time.time()
                                       if self._expiry else None)
                if self._guard_stop:
                    return
                unread, self._unread = self._unread, []
                expired = self._take_expired(time.time())
            for job, deadline in expired:
                self.expired += 1
                late = (time.time() - deadline) * 1e3
                reply = _error_reply(job, DeadlineExceeded(
                    f"deadline passed while waiting for a worker ({late:.1f} ms late; every "
                    "worker was busy); the request was not run"), self.server_id)
                try:
                    job.respond(reply)
                except Exception as exc:
                    self.log(f"reply to {job.operation} failed: {exc}")
            for job in unread:  # (decoding outside the lock: slots keep taking jobs)
                own, _ = peek_deadline(job.payload, job.fmt, job.received_at, self.limits)
                if own is not None and own < job.guard:
                    with self._changed:
                        if job.waiting:
                            self._expire_at(own, job)

    @property
    def queued(self) -> int:
        """Requests admitted and waiting for a worker."""
        return len(self._waiting)

    @property
    def pids(self) -> list[int]:
        """Process ids of the current workers."""
        return [s.process.pid for s in self.slots if s.process is not None]

    def close(self) -> None:
        """Serve what was admitted, then stop every worker and join every thread."""
        with self._lock:
            if self.closing:
                return
            self.closing = True
        while True:
            with self._lock:
                if not self._waiting:
                    break
            time.sleep(0.01)
        for slot in self.slots:
            slot.thread.join()
        with self._changed:
            self._guard_stop = True
            self._changed.notify()
        self._guard.join()
