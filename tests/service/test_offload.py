"""Light operations whose cost a small payload does not bound (``n_steps``,
``n_samples``) are sized before any work: refused when the reply would exceed the array
limit, sent to a worker process (deadline-guarded) when above ``Limits.inline_cost``."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import promplan_zenoh_helpers as zh
import pytest

from promplan.clients.client import Client, Timeout
from promplan.service.codec import decode, encode
from promplan.service.config import server_config
from promplan.service.dispatch import serve_inline, serve_request
from promplan.service.errors import InvalidRequest
from promplan.service.operations import Limits, call
from promplan.service.operations.promp import model_from_promp
from promplan.service.server import Server, serve
from promplan.solvers.promp import fit_promp


def _promp(n_dofs: int = 7, n_basis: int = 20) -> Any:
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, 50)
    demos = [np.stack([np.sin(2 * np.pi * (1 + 0.1 * k) * t + 0.1 * rng.normal())
                       for k in range(n_dofs)], axis=1) for _ in range(10)]
    return model_from_promp(fit_promp(demos, n_basis).promp)


PROMP = _promp()


def _payload(params: dict[str, Any]) -> bytes:
    return encode({"schema": 1, "id": "q", "params": params}, "json")


def test_a_reply_over_the_array_limit_is_refused_up_front_naming_the_request_field() -> None:
    for params, field in (({"n_steps": 20_000, "n_samples": 10_000}, "params.n_samples"),
                          ({"n_steps": 100_000, "n_samples": 6}, "params.n_samples")):
        with pytest.raises(InvalidRequest) as info:
            call("promp_trajectory", {"promp": PROMP, **params})
        assert info.value.field == field
        doc = decode(serve_request("promp_trajectory", _payload(
            {"promp": PROMP, **params}), "json").payload, "json")
        assert doc["error"]["code"] == "invalid_request" and doc["error"]["field"] == field
        assert doc["id"] == "q"


def test_costly_light_requests_are_left_to_workers_and_cheap_ones_served_inline() -> None:
    cheap = _payload({"promp": PROMP, "n_steps": 50})
    costly = _payload({"promp": PROMP, "n_steps": 100_000})
    via = [{"phase": 1.0, "value": [0.1] * 7}]
    reply = serve_inline("promp_trajectory", cheap, "json")
    assert reply is not None and reply.ok
    assert serve_inline("promp_trajectory", costly, "json") is None
    assert serve_inline("condition_promp", _payload(
        {"promp": PROMP, "observations": via, "n_steps": 100_000}), "json") is None
    assert serve_inline("condition_promp", _payload(
        {"promp": PROMP, "observations": via}), "json") is not None
    lowered = Limits(inline_cost=1.0)  # the budget is the server's
    assert serve_inline("promp_trajectory", cheap, "json", limits=lowered) is None
    bad = serve_inline("promp_trajectory", _payload({"promp": PROMP, "n_steps": -1}), "json")
    assert bad is not None and not bad.ok  # invalid requests are answered where they are


@pytest.fixture(scope="module")
def server() -> Iterator[tuple[Server, str]]:
    ep = zh.endpoint(zh.free_port())
    srv = serve(server_config(listen=[ep]), workers=1, log=lambda _m: None)
    yield srv, ep
    srv.close()


def test_a_costly_light_request_runs_in_a_worker_under_its_deadline(
        server: tuple[Server, str]) -> None:
    srv, ep = server
    params = {"promp": PROMP, "n_steps": 20_000, "n_samples": 5}  # over inline_cost
    with Client(connect=[ep], encoding="binary", retries=0) as client:
        assert client.servers(wait=5)
        got = client.promp_trajectory(**params, timeout=60)
        want = call("promp_trajectory", params)
        # (the worker's single-threaded BLAS sums in another order: 1e-12 differences)
        np.testing.assert_allclose(got.std, want.std, rtol=1e-9, atol=1e-10)  # type: ignore[attr-defined]
        np.testing.assert_allclose(got.samples, want.samples, rtol=1e-9, atol=1e-10)  # type: ignore[attr-defined]
        before = srv.worker_pids
        with pytest.raises(Timeout):  # ~4 s of work against 0.2 s (+ the 1 s grace)
            client.promp_trajectory(promp=_promp(n_basis=60), n_steps=100_000, timeout=0.2)
        # only a worker can be stopped at its deadline: it was, and it was replaced
        assert zh.wait_for(lambda: srv.worker_pids and srv.worker_pids != before, 20)
        assert client.info().server == srv.server_id


@pytest.mark.parametrize("bad", [{"max_queue": -1}, {"max_request_bytes": 0},
                                 {"workers": 0}, {"inline_bytes": -5},
                                 {"default_deadline_ms": 0.0}, {"max_deadline_ms": -1.0},
                                 {"inline_cost": float("nan")}, {"max_queue": 2.5}])
def test_nonsensical_limits_are_refused_naming_the_limit(bad: dict[str, Any]) -> None:
    name = next(iter(bad))
    with pytest.raises(InvalidRequest, match=name.split("_")[0]):
        Limits(**bad)


def test_a_raw_clients_deadline_stops_a_worker_whose_step_ignores_it(
        server: tuple[Server, str]) -> None:
    """A raw Zenoh get sends no attachment: the worker reports the request's own
    ``deadline_ms`` to the server's guard, which stops the uninterruptible step (a 2000-
    weight ridge fit, ~4 s) and answers deadline_exceeded instead of a late result."""
    srv, ep = server
    rng = np.random.default_rng(0)
    demos = [rng.standard_normal((50, 20)).round(3).tolist() for _ in range(3)]
    request = {"schema": 1, "id": "late", "deadline_ms": 300,
               "params": {"demos": demos, "n_basis": 100, "method": "ridge"}}
    with zh.raw_session([ep]) as session:
        warm = {"schema": 1, "params": {"demos": demos[:1], "n_basis": 5}}
        # a worker replaced by an earlier test is up once it has served this
        warmed = list(session.get("promplan/v1/fit_promp", payload=encode(warm, "json"),
                                  timeout=60))
        assert len(warmed) == 1 and warmed[0].ok is not None
        before = srv.worker_pids
        replies = list(session.get("promplan/v1/fit_promp",
                                   payload=encode(request, "json"), timeout=60))
        # answered as soon as the worker is stopped, not after its successor's start-up
        answered_before_restart = not srv.pool.slots[0].ready
    assert len(replies) == 1 and replies[0].err is not None
    doc = decode(replies[0].err.payload.to_bytes(), "json")
    assert doc["error"]["code"] == "deadline_exceeded" and doc["id"] == "late"
    assert answered_before_restart
    assert zh.wait_for(lambda: srv.worker_pids and srv.worker_pids != before, 20)


def test_a_fit_whose_covariance_would_exceed_the_array_limit_is_refused_up_front() -> None:
    demos = [np.zeros((30, 30)).tolist()]
    for op in ("fit_promp", "fit_contextual_promp"):
        params: dict[str, Any] = {"demos": demos, "n_basis": 100}
        if op == "fit_contextual_promp":
            params["contexts"] = [0.0]
        doc = decode(serve_request(op, _payload(params), "json").payload, "json")
        assert doc["error"]["code"] == "invalid_request", doc
        assert doc["error"]["field"] == "params.n_basis"


def test_an_internal_error_is_answered_and_logged_by_the_server() -> None:
    import os
    import signal
    import threading

    logged: list[str] = []
    ep = zh.endpoint(zh.free_port())
    srv = serve(server_config(listen=[ep]), workers=1, log=logged.append)
    demos = np.random.default_rng(0).normal(size=(60, 100, 7))
    request = {"schema": 1, "id": "dies", "params": {
        "demos": demos.tolist(), "n_basis": 20, "method": "em", "max_iter": 2000,
        "tol": 0.0}}
    replies: list[Any] = []
    try:
        with zh.raw_session([ep]) as session:
            victim = srv.worker_pids[0]
            getter = threading.Thread(target=lambda: replies.extend(session.get(
                "promplan/v1/fit_promp", payload=encode(request, "json"), timeout=60)))
            getter.start()
            assert zh.wait_for(lambda: srv.pool.slots[0].current is not None, 20)
            os.kill(victim, signal.SIGKILL)
            getter.join(60)
        assert len(replies) == 1 and replies[0].err is not None
        doc = decode(replies[0].err.payload.to_bytes(), "json")
        assert doc["error"]["code"] == "internal" and doc["id"] == "dies"
        assert any("fit_promp request failed: internal" in line for line in logged), logged
    finally:
        srv.close()


def test_reply_encoding_counts_in_the_cost_of_a_light_request() -> None:
    """800 samples of 2000 steps: little arithmetic but 3.2 million reply elements (over a
    second of JSON encoding): sent to a worker, not answered on a dispatch thread."""
    small = _promp(n_dofs=2, n_basis=5)
    payload = _payload({"promp": small, "n_steps": 2000, "n_samples": 800})
    assert serve_inline("promp_trajectory", payload, "json") is None
    assert serve_inline("promp_trajectory", _payload(
        {"promp": small, "n_steps": 100, "n_samples": 5}), "json") is not None


def test_condition_constrained_sizes_its_trajectory_up_front() -> None:
    wide = _promp(n_dofs=41, n_basis=3)
    doc = decode(serve_request("condition_constrained", _payload(
        {"promp": wide, "n_steps": 100_000}), "json").payload, "json")
    assert doc["error"]["code"] == "invalid_request", doc
    assert doc["error"]["field"] == "params.n_steps"


def test_light_requests_whose_work_hides_in_a_small_payload_go_to_workers() -> None:
    """QA round 3: 4000 exact scalar observations of a 1-d prior (32 kB: an m^3 solve),
    a projected ProMP of 4000 basis functions (its (d N_f)^2 weight covariance) and 1000
    observations of a 1-basis ProMP (k^3) all leave the dispatch threads."""
    m = 4000
    gauss = _payload({"mean": [0.0], "cov": [[1.0]], "H": [[1.0]] * m, "y": [0.0] * m})
    assert len(gauss) < 65_536 and serve_inline("condition_gaussian", gauss, "json") is None
    small = _payload({"mean": [0.0, 0.0], "cov": [[1.0, 0.0], [0.0, 1.0]],
                      "H": [[1.0, 0.0]], "y": [1.0]})
    assert serve_inline("condition_gaussian", small, "json") is not None
    wide = {"basis": {"n_basis": 4000, "centers": [0.0] * 4000, "width": 0.01},
            "n_dofs": 1, "mean": [0.0], "cov": [[1.0]], "noise_cov": [[1e-4]],
            "projection": [[1.0]] * 4000}
    projected = _payload({"promp": wide, "n_steps": 100})
    assert len(projected) < 65_536
    assert serve_inline("promp_trajectory", projected, "json") is None
    one = {"basis": {"n_basis": 1, "centers": [0.5], "width": 0.5}, "n_dofs": 1,
           "mean": [0.0], "cov": [[1.0]], "noise_cov": [[1e-4]]}
    many = _payload({"promp": one, "observations": [
        {"phase": i / 999, "value": [0.0], "noise": 1e-2} for i in range(1000)]})
    assert len(many) < 65_536 and serve_inline("condition_promp", many, "json") is None


def test_condition_gaussian_accepts_its_own_fully_observed_posterior() -> None:
    rng = np.random.default_rng(0)
    mean, cov = rng.normal(size=6), np.eye(6)
    for _ in range(8):  # 6 exact observations observe every direction, then 2 more
        row = rng.normal(size=(1, 6))
        reply = serve_request("condition_gaussian", _payload(
            {"mean": mean, "cov": cov, "H": row, "y": [float(rng.normal())]}), "json")
        doc = decode(reply.payload, "json")
        assert reply.ok, doc
        mean, cov = np.asarray(doc["result"]["mean"]), np.asarray(doc["result"]["cov"])
