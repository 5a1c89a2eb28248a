"""QA round 4: a request's deadline is enforced while it waits in the worker queue.

Real worker processes, no Zenoh: one worker is kept busy by a long ridge fit while
requests wait behind it. A queued request whose deadline passes is answered
``deadline_exceeded`` by the pool's queue guard (never run), and every job gets exactly
one reply, also when its deadline falls as a worker frees up.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from promplan.service.codec import decode, encode
from promplan.service.dispatch import Reply, peek_deadline
from promplan.service.operations import Limits
from promplan.service.workers import Job, WorkerPool

SMALL = {"mean": [0.0], "cov": [[1.0]], "H": [[1.0]], "y": [3.0]}


def _long_fit() -> dict[str, Any]:
    """A ridge fit of 30 demos x 200 steps x 7 dofs with 200 basis functions (a 1400-weight
    covariance and its eigenvalue floor: 1-2 s in one worker)."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 200)
    demos = [np.stack([np.sin(2 * np.pi * t * (1 + 0.1 * k) + 0.1 * rng.standard_normal())
                       + 0.01 * rng.standard_normal(200) for k in range(7)], 1).tolist()
             for _ in range(30)]
    return {"demos": demos, "n_basis": 200, "method": "ridge"}


class Replies:
    """Collects the replies of jobs, in arrival order."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.got: list[tuple[str, Reply]] = []
        self.changed = threading.Condition(self.lock)

    def job(self, name: str, operation: str, params: dict[str, Any],
            deadline_ms: float | None = None, guard_s: float | None = None) -> Job:
        envelope: dict[str, Any] = {"schema": 1, "id": name, "params": params}
        if deadline_ms is not None:
            envelope["deadline_ms"] = deadline_ms

        def respond(reply: Reply) -> None:
            with self.changed:
                self.got.append((name, reply))
                self.changed.notify_all()

        now = time.time()
        guard = float("inf") if guard_s is None else now + guard_s
        return Job(operation, encode(envelope, "json"), "json", now, respond, guard=guard)

    def wait(self, n: int, timeout: float = 60.0) -> list[tuple[str, Reply]]:
        with self.changed:
            assert self.changed.wait_for(lambda: len(self.got) >= n, timeout), self.got
            return list(self.got)

    def names(self) -> list[str]:
        with self.lock:
            return [name for name, _ in self.got]


@pytest.fixture
def pool() -> Iterator[WorkerPool]:
    pool = WorkerPool(1, "test", Limits(max_queue=64))
    yield pool
    pool.close()


def _error(reply: Reply) -> dict[str, Any]:
    doc = decode(reply.payload, "json")
    assert not reply.ok, doc
    return doc["error"]  # type: ignore[no-any-return]


def test_peek_deadline_reads_the_deadline_serving_would_apply() -> None:
    limits = Limits(default_deadline_ms=5_000.0, max_deadline_ms=20_000.0)
    payload = encode({"schema": 1, "id": "a", "deadline_ms": 250, "params": {}}, "json")
    assert peek_deadline(payload, "json", 100.0, limits) == (100.25, "a")
    none = encode({"schema": 1, "params": {}}, "binary")
    assert peek_deadline(none, "binary", 100.0, limits) == (105.0, None)
    capped = encode({"schema": 1, "deadline_ms": 1e6, "params": {}}, "json")
    assert peek_deadline(capped, "json", 100.0, limits)[0] == 120.0
    for bad in (b"{not json", encode({"schema": 1, "deadline_ms": -1}, "json"),
                encode({"schema": 1, "deadline_ms": True}, "json")):
        assert peek_deadline(bad, "json", 100.0, limits)[0] is None


def test_a_queued_request_is_answered_deadline_exceeded_at_its_deadline_and_never_run(
        pool: WorkerPool) -> None:
    """The QA case: a raw client's request (its ``deadline_ms`` in the payload only, no
    attachment guard) queued behind a long fit was answered when the worker freed up."""
    replies = Replies()
    assert pool.submit(replies.job("long", "fit_promp", _long_fit()))
    time.sleep(0.2)  # the worker has it
    assert pool.submit(replies.job("short", "condition_gaussian", SMALL, deadline_ms=100))
    assert pool.submit(replies.job("attached", "condition_gaussian", SMALL, guard_s=0.1))
    assert pool.submit(replies.job("roomy", "condition_gaussian", SMALL, deadline_ms=60_000))
    got = dict(replies.wait(4))
    # both expired in the queue, while the fit still ran
    assert set(replies.names()[:2]) == {"short", "attached"}, replies.names()
    for name in ("short", "attached"):
        err = _error(got[name])
        assert err["code"] == "deadline_exceeded"
        assert "waiting for a worker" in err["message"] and "not run" in err["message"]
        assert decode(got[name].payload, "json")["id"] == name
    assert got["long"].ok
    assert got["roomy"].ok and decode(got["roomy"].payload, "json")["result"]["mean"] == [3.0]
    assert pool.expired == 2 and pool.queued == 0


def test_every_job_gets_exactly_one_reply_when_deadlines_fall_as_the_worker_frees_up(
        pool: WorkerPool) -> None:
    """Jobs queued behind short jobs with deadlines spread over the moments the worker
    takes the next one: each is either run or expired, never both, never neither."""
    replies = Replies()
    n = 40
    for i in range(n):
        # each conditioning takes about a millisecond in the worker: deadlines 1-40 ms
        assert pool.submit(replies.job(f"j{i}", "condition_gaussian", SMALL,
                                       deadline_ms=1.0 + i))
    got = replies.wait(n)
    time.sleep(0.5)  # a double answer would arrive now
    names = replies.names()
    assert sorted(names) == sorted(f"j{i}" for i in range(n)), names
    for _, reply in got:
        doc = decode(reply.payload, "json")
        assert reply.ok or doc["error"]["code"] == "deadline_exceeded", doc
    assert pool.queued == 0
