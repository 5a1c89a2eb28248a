"""The worker pool without Zenoh: jobs given around a worker's death are never lost."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from promplan.service.codec import decode, encode
from promplan.service.dispatch import Reply
from promplan.service.operations import Limits
from promplan.service.workers import Job, WorkerPool

PARAMS = {"mean": [0.0], "cov": [[1.0]], "H": [[1.0]], "y": [3.0]}


def _job(replies: list[Reply], done: threading.Event, guard_s: float = 60.0) -> Job:
    def respond(reply: Reply) -> None:
        replies.append(reply)
        done.set()

    payload = encode({"schema": 1, "id": "j", "params": PARAMS}, "json")
    now = time.time()
    return Job("condition_gaussian", payload, "json", now, respond, guard=now + guard_s)


@pytest.fixture
def pool() -> WorkerPool:
    pool = WorkerPool(1, "test", Limits(max_queue=4))
    yield pool  # type: ignore[misc]
    pool.close()


def test_a_job_given_while_the_worker_is_replaced_is_sent_to_the_new_one(
        pool: WorkerPool) -> None:
    slot = pool.slots[0]
    slot.stop(kill=True)  # as a replacement does: no process until the next launch
    replies: list[Reply] = []
    done = threading.Event()
    assert pool.submit(_job(replies, done))  # the idle slot takes it: kept, not dropped
    # the slot thread notices the missing process, replaces it and sends the kept job
    assert done.wait(60), "the job given during the replacement was lost"
    assert replies[0].ok
    assert decode(replies[0].payload, "json")["result"]["mean"] == [3.0]
    assert pool.restarts == 1


def test_jobs_around_repeated_worker_deaths_are_all_answered(pool: WorkerPool) -> None:
    answered = 0
    for _ in range(4):
        pid = pool.pids[0]
        os.kill(pid, signal.SIGKILL)
        replies: list[Reply] = []
        done = threading.Event()
        assert pool.submit(_job(replies, done))  # at some point of the replacement
        assert done.wait(60), "a job given around a worker's death was lost"
        doc = decode(replies[0].payload, "json")
        # answered by the new worker, or (if the dead one took it) an internal error
        assert (replies[0].ok and doc["result"]["mean"] == [3.0]) or (
            doc["error"]["code"] == "internal")
        answered += 1
        deadline = time.monotonic() + 60
        while (not pool.pids or pool.pids[0] == pid) and time.monotonic() < deadline:
            time.sleep(0.05)
    assert answered == 4
