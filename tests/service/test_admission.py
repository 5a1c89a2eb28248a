"""Admission control (bounded queue -> immediate overloaded) and the worker hang guard."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import promplan_zenoh_helpers as zh
import pytest

from promplan.clients.client import Client
from promplan.service.codec import BINARY_ENCODING, decode, encode
from promplan.service.config import server_config
from promplan.service.errors import Overloaded, ServiceError
from promplan.service.operations import Limits
from promplan.service.server import Server, serve

DEMOS = np.random.default_rng(0).normal(size=(60, 100, 7))


@pytest.fixture(scope="module")
def small_server() -> Iterator[tuple[Server, str]]:
    ep = zh.endpoint(zh.free_port())
    server = serve(server_config(listen=[ep]), workers=1,
                   limits=Limits(max_queue=1, inline_bytes=0), log=lambda _m: None)
    yield server, ep
    server.close()


def test_full_queue_answers_overloaded_at_once_and_recovers(
        small_server: tuple[Server, str]) -> None:
    _, ep = small_server
    outcomes: list[object] = []
    lock = threading.Lock()
    with Client(connect=[ep], retries=0, timeout=60, encoding="binary") as c:
        assert c.servers(wait=5)

        def slow() -> None:
            t0 = time.monotonic()
            try:
                # 400 EM iterations without early stop: ~1 s of work per accepted
                # request, so a refusal (no work) is orders of magnitude faster.
                c.fit_promp(demos=list(DEMOS), n_basis=20, method="em", max_iter=400,
                            tol=0.0)
                result: object = "ok"
            except ServiceError as exc:
                result = exc
            with lock:
                outcomes.append((result, time.monotonic() - t0))

        threads = [threading.Thread(target=slow) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        done = [o for o, _ in outcomes if o == "ok"]  # type: ignore[misc]
        refused = [(o, dt) for o, dt in outcomes if isinstance(o, Overloaded)]  # type: ignore[misc]
        assert len(done) + len(refused) == 8
        assert 1 <= len(done) <= 3 and len(refused) >= 5
        slowest_ok = max(dt for o, dt in outcomes if o == "ok")  # type: ignore[misc]
        assert all(dt < slowest_ok for _, dt in refused)  # refused without waiting
        assert c.info().limits["max_queue"] == 1
        post = c.condition_gaussian(mean=[0.0], cov=[[1.0]], H=[[1.0]], y=[1.0])
        assert post.mean[0] == pytest.approx(1.0)


def _slow_fit_error(ep: str, deadline_ms: float, guard_ms: float
                    ) -> tuple[dict[str, Any], float]:
    """A raw get of 10,000 EM iterations (tol 0: no early stop, several seconds of work)
    with ``deadline_ms`` in the request and ``guard_ms`` in the attachment: the one
    ``deadline_exceeded`` error reply it gets, and the elapsed time [s]."""
    request = encode({"schema": 1, "id": "slow", "deadline_ms": deadline_ms, "params": {
        "demos": list(DEMOS), "n_basis": 20, "method": "em", "max_iter": 10_000, "tol": 0.0}},
        "binary")
    session = zh.raw_session([ep])
    try:
        assert zh.wait_for(lambda: len(list(session.get("promplan/v1/info", timeout=2))) == 1)
        t0 = time.monotonic()
        replies = list(session.get("promplan/v1/fit_promp", payload=request,
                                   encoding=BINARY_ENCODING,
                                   attachment=f"{guard_ms}".encode(), timeout=20))
        elapsed = time.monotonic() - t0
    finally:
        session.close()
    assert len(replies) == 1 and replies[0].err is not None
    doc = decode(replies[0].err.payload.to_bytes(), "binary")
    assert doc["error"]["code"] == "deadline_exceeded" and doc["id"] == "slow"
    return doc, elapsed


def test_worker_overrunning_its_deadline_is_stopped_and_replaced(
        small_server: tuple[Server, str]) -> None:
    server, ep = small_server
    before = server.worker_pids
    # the request's own budget is a minute, so the EM loop does not stop itself; the
    # guard (the client's 400 ms in the attachment + 1 s) stops the worker
    doc, elapsed = _slow_fit_error(ep, 60_000, 400)
    assert "worker was stopped" in doc["error"]["message"]
    assert 1.3 < elapsed < 10
    assert zh.wait_for(lambda: server.worker_pids != before and bool(server.worker_pids), 15)
    assert not any(zh.pid_alive(p) for p in before)
    with Client(connect=[ep], timeout=30) as c:
        assert c.condition_gaussian(mean=[0.0], cov=[[1.0]], H=[[1.0]],
                                    y=[2.0]).mean[0] == pytest.approx(2.0)


def test_deadline_reaches_the_em_loop_in_the_worker(small_server: tuple[Server, str]) -> None:
    server, ep = small_server
    before = server.worker_pids
    doc, elapsed = _slow_fit_error(ep, 400, 400)
    assert "EM iteration" in doc["error"]["message"]
    assert elapsed < 1.3  # stopped by the solver itself, before the guard would act
    assert server.worker_pids == before  # and the worker was kept


def test_flood_of_light_requests_is_refused_at_once_beyond_the_backlog() -> None:
    """Light requests served on the dispatch threads are admission-controlled too: a
    burst beyond ``max_queue`` waiting queries gets immediate ``overloaded`` errors,
    every query gets exactly one answer, and the server keeps serving."""
    ep = zh.endpoint(zh.free_port())
    server = serve(server_config(listen=[ep]), workers=1, limits=Limits(max_queue=2),
                   log=lambda _m: None)
    rng = np.random.default_rng(1)
    # a REPS dual on 2000 returns: light (served inline) but not instantaneous
    request = encode({"schema": 1, "params": {"returns": rng.normal(size=2000),
                                              "epsilon": 0.5}}, "json")
    session = zh.raw_session([ep])
    try:
        assert zh.wait_for(lambda: len(list(session.get("promplan/v1/info", timeout=2))) == 1)
        # 200 queries sent without waiting for any answer (get returns at once)
        handlers = [session.get("promplan/v1/reps", payload=request, timeout=30)
                    for _ in range(200)]
        codes = []
        for handler in handlers:
            replies = list(handler)
            assert len(replies) == 1
            if replies[0].ok is not None:
                doc = decode(replies[0].ok.payload.to_bytes(), "json")
                assert abs(doc["result"]["sample_kl"] - 0.5) < 1e-6
                codes.append("ok")
            else:
                doc = decode(replies[0].err.payload.to_bytes(), "json")
                codes.append(doc["error"]["code"])
        assert set(codes) <= {"ok", "overloaded"}
        assert codes.count("ok") >= 1 and codes.count("overloaded") >= 1
        assert server.refused >= codes.count("overloaded")
        # and it still serves
        replies = list(session.get("promplan/v1/reps", payload=request, timeout=30))
        assert len(replies) == 1 and replies[0].ok is not None
    finally:
        session.close()
        server.close()
