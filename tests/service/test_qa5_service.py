"""QA round 5 of the service: extreme finite values, deterministic failures, a NaN
deadline attachment, a killed server's busy worker, and the client's time budgets."""

from __future__ import annotations

import json
import math
import os
import signal
import time

import numpy as np
import promplan_zenoh_helpers as zh
import pytest

from promplan.clients.client import Client
from promplan.errors import InvalidInputError, SolverError
from promplan.service.codec import decode
from promplan.service.dispatch import serve_request, service_error_from
from promplan.service.errors import InternalError, error_from_code


def _serve(operation: str, params: dict[str, object]) -> dict[str, object]:
    reply = serve_request(operation, json.dumps(
        {"schema": 1, "id": "q", "params": params}).encode(), "json")
    doc = decode(reply.payload, "json")
    assert isinstance(doc, dict)
    return doc


def _demos(scale: float) -> list[list[list[float]]]:
    t = np.linspace(0, 1, 50)
    return [(scale * np.stack([np.sin(2 * t + 0.1 * k), np.cos(t) + 0.05 * k], 1)).tolist()
            for k in range(8)]


@pytest.mark.parametrize("y", [1e155, 1e308])
def test_huge_finite_values_are_served_not_an_overflow(y: float) -> None:
    # (max|mean|**2 of a Python float raised OverflowError: 'internal')
    doc = _serve("condition_gaussian", {"mean": [0.0, 0.0], "cov": [[1.0, 0.2], [0.2, 1.0]],
                                        "H": [[1.0, 0.0]], "y": [y]})
    result = doc["result"]
    assert isinstance(result, dict)
    assert result["mean"][0] == pytest.approx(y, rel=1e-12)


def test_a_huge_promp_mean_is_conditioned_not_an_overflow() -> None:
    from promplan.service.operations.promp import model_from_promp
    from promplan.solvers.promp import fit_promp

    prior = fit_promp([np.asarray(d) for d in _demos(1.0)], 5).promp
    model = model_from_promp(prior).model_dump(mode="json")
    model["mean"] = [1e160] * len(model["mean"])
    doc = _serve("condition_promp", {"promp": model, "observations": [
        {"phase": 1.0, "value": [0.3, 0.2]}]})
    assert "result" in doc, doc


def test_demos_whose_squares_overflow_are_refused_by_field() -> None:
    for op, extra in (("fit_promp", {}), ("fit_reduced_promp", {"n_latent": 2})):
        doc = _serve(op, {"demos": _demos(1e155), "n_basis": 5, **extra})
        error = doc["error"]
        assert isinstance(error, dict)
        assert error["code"] == "invalid_request" and error["field"] == "params.demos[0]"
        assert "at most 1e+150" in str(error["message"])


def test_a_result_beyond_float64_is_an_invalid_request() -> None:
    # every value finite, but H Sigma H^T = 1e320 overflows float64
    doc = _serve("condition_gaussian", {"mean": [0.0], "cov": [[1e300]], "H": [[1e10]],
                                        "y": [1.0]})
    error = doc["error"]
    assert isinstance(error, dict)
    assert error["code"] == "invalid_request" and error["field"] == "params"
    assert "not finite" in str(error["message"]) and "rescale" in str(error["message"])


def test_a_result_beyond_float64_in_process_is_the_same_invalid_request() -> None:
    """QA8: operations.call raised pydantic's ValidationError of the reply model; now the
    server's error, naming params and saying to rescale."""
    from promplan.service.errors import InvalidRequest
    from promplan.service.operations import call

    with pytest.raises(InvalidRequest, match="rescale") as info:
        call("condition_gaussian", {"mean": [0.0], "cov": [[1e300]], "H": [[1e10]],
                                    "y": [1.0]})
    assert info.value.field == "params"


def test_a_solver_failure_is_internal_but_not_retryable() -> None:
    # (a solver failing on the request's values fails the same way on every retry)
    error = service_error_from(SolverError("Cholesky factorisation failed"))
    assert isinstance(error, InternalError) and not error.retryable
    body = error.to_dict()
    assert body["code"] == "internal" and body["retryable"] is False
    rebuilt = error_from_code(body["code"], body["message"], retryable=body["retryable"])
    assert isinstance(rebuilt, InternalError) and not rebuilt.retryable
    assert not service_error_from(KeyError("a bug")).retryable
    crashed = InternalError("worker 12 died while serving this request")
    assert crashed.retryable and "retryable" not in crashed.to_dict()
    assert error_from_code("internal", "worker died").retryable


@pytest.mark.parametrize("timeout", [math.inf, math.nan, 0.0, -1.0, 2e9])
def test_client_time_budgets_must_be_finite_and_positive(timeout: float) -> None:
    with pytest.raises(InvalidInputError, match="timeout"):
        Client(connect=["tcp/127.0.0.1:9"], timeout=timeout)
    with Client(connect=["tcp/127.0.0.1:9"], discovery_timeout=0.0) as client, \
            pytest.raises(InvalidInputError, match="timeout"):
        client.info(timeout=timeout)


def _long_fit() -> dict[str, object]:
    """A ridge fit of 1000 basis functions: seconds of one uninterruptible solve."""
    t = np.linspace(0, 1, 2000)
    return {"demos": [np.stack([np.sin(t + k), np.cos(t) * (1 + 0.01 * k)], 1).tolist()
                      for k in range(5)], "n_basis": 1000}


def test_a_nan_deadline_attachment_keeps_the_worker_guard() -> None:
    port = zh.free_port()
    server = zh.start_server(listen=[zh.endpoint(port)], workers=1)
    try:
        with zh.raw_session([zh.endpoint(port)]) as session:
            time.sleep(0.3)
            key = f"promplan/v1/@{server.server_id}/fit_promp"
            payload = json.dumps({"schema": 1, "id": "nan", "deadline_ms": 100,
                                  "params": _long_fit()})
            start = time.monotonic()
            replies = list(session.get(key, payload=payload, attachment=b"nan", timeout=60))
            took = time.monotonic() - start
        assert len(replies) == 1 and replies[0].err is not None
        error = json.loads(replies[0].err.payload.to_bytes())["error"]
        assert error["code"] == "deadline_exceeded"
        assert took < 5.0  # (the guard ignored: the whole fit ran, ~10 s, and replied ok)
    finally:
        server.stop()


def test_a_killed_servers_busy_worker_exits_at_once() -> None:
    port = zh.free_port()
    server = zh.start_server(listen=[zh.endpoint(port)], workers=1)
    workers = zh.children(server.popen.pid)
    assert workers
    try:
        with zh.raw_session([zh.endpoint(port)]) as session:
            time.sleep(0.3)
            session.get(f"promplan/v1/@{server.server_id}/fit_promp", timeout=60,
                        payload=json.dumps({"schema": 1, "id": "long", "deadline_ms": 60_000,
                                            "params": _long_fit()}))
            time.sleep(1.0)  # the worker is solving
            assert all(zh.pid_alive(pid) for pid in workers)
            os.kill(server.popen.pid, signal.SIGKILL)
            server.popen.wait(10)
            # (it ran on to the end of its request, ~10 s, before reading its pipe's EOF)
            assert zh.wait_for(lambda: not any(zh.pid_alive(p) for p in workers), 3.0)
    finally:
        server.stop()
        for pid in workers:
            if zh.pid_alive(pid):
                os.kill(pid, signal.SIGKILL)
