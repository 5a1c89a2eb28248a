"""The client's busy-poll of a lone request's reply (``Client(poll=...)``), over real Zenoh.

A plain Zenoh session plays a server that answers ``promplan/v1/@slow/*`` after a delay
(a thread replies), so how long and how often the client polls shows in its CPU time.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from typing import Any

import promplan_zenoh_helpers as zh
import pytest
import zenoh

from promplan.clients.client import Client, ClientError, NoResponder

#: How long the slow server waits before it replies [s].
DELAY = 0.5


@pytest.fixture(scope="module")
def slow_endpoint() -> Iterator[str]:
    """A plain session answering every query on ``promplan/v1/@slow/*`` after DELAY s
    with a promplan result envelope echoing the request id."""
    ep = zh.endpoint(zh.free_port())
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([ep]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    def answer(query: Any) -> None:
        time.sleep(DELAY)
        request = json.loads(query.payload.to_bytes())
        query.reply(query.key_expr, json.dumps(
            {"schema": 1, "id": request["id"], "operation": "info", "server": "slow",
             "result": {"answered": True}}).encode())
        query.drop()

    queryable = session.declare_queryable(
        "promplan/v1/@slow/*", lambda q: threading.Thread(target=answer, args=(q,)).start(),
        complete=True)
    yield ep
    queryable.undeclare()
    session.close()


def _cpu_of_requests(endpoint: str, poll: float, n_threads: int) -> list[float]:
    """CPU time [s] of each of ``n_threads`` threads sending one request each, at once,
    to the slow server through one client."""
    with Client(connect=[endpoint], timeout=10, poll=poll) as client:
        client.request_raw("info", {}, server="slow")  # the connection is up
        results: list[dict[str, Any]] = []
        cpu: list[float] = []

        def one() -> None:
            start = time.thread_time()
            results.append(client.request_raw("info", {}, server="slow"))
            cpu.append(time.thread_time() - start)

        threads = [threading.Thread(target=one) for _ in range(n_threads)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert [r["result"] for r in results] == [{"answered": True}] * n_threads
    return cpu


@pytest.mark.parametrize("poll", [-0.001, float("nan"), float("-inf")])
def test_a_negative_or_undefined_poll_is_refused(poll: float) -> None:
    with pytest.raises(ClientError, match="poll must be a duration >= 0"):
        Client(connect=[zh.endpoint(zh.free_port())], poll=poll)


def test_a_lone_request_polls_for_the_window_then_blocks(slow_endpoint: str) -> None:
    # polling all the time the reply takes: the thread is busy about DELAY s
    assert _cpu_of_requests(slow_endpoint, poll=30.0, n_threads=1)[0] > 0.4 * DELAY
    # a 50 ms window, then blocking: far less than DELAY s of CPU
    assert _cpu_of_requests(slow_endpoint, poll=0.05, n_threads=1)[0] < 0.3 * DELAY
    assert _cpu_of_requests(slow_endpoint, poll=0.0, n_threads=1)[0] < 0.3 * DELAY


def test_only_a_lone_request_polls(slow_endpoint: str) -> None:
    # two requests in flight at once: one polls, the other blocks (polling, they would
    # share the GIL and each be busy a good part of DELAY s)
    cpu = sorted(_cpu_of_requests(slow_endpoint, poll=30.0, n_threads=2))
    assert cpu[0] < 0.1 * DELAY < 0.4 * DELAY < cpu[1], cpu


def test_a_query_without_replies_ends_the_poll() -> None:
    # nobody serves the key: the query is finalised at once and the poll stops there
    # (30 s of polling would run into the test's timeout)
    with Client(connect=[zh.endpoint(zh.free_port())], timeout=60, poll=30.0,
                retries=0) as client:
        start = time.monotonic()
        with pytest.raises(NoResponder, match="no reply from server nobody"):
            client.request_raw("info", {}, server="nobody")
        assert time.monotonic() - start < 10.0
