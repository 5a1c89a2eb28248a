"""QA round 4: the policy-search duals declare their cost, so a small payload whose work
is not small (contextual REPS with quadratic features: ``n_s^2 / 2`` features) leaves
the dispatch threads for a worker process, while small requests stay inline."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from promplan.service.codec import decode, encode
from promplan.service.dispatch import serve_inline, serve_request
from promplan.service.operations import Limits, call, get_operation
from promplan.service.operations.policy_search import contextual_reps_cost, feature_count


def _payload(params: dict[str, Any]) -> bytes:
    return encode({"schema": 1, "id": "q", "deadline_ms": 100, "params": params}, "json")


def _integers(shape: tuple[int, ...], seed: int = 0) -> list[Any]:
    return np.random.default_rng(seed).integers(0, 9, shape).tolist()  # type: ignore[no-any-return]


def test_feature_count_matches_the_solvers_feature_maps() -> None:
    from promplan.solvers.policy_search.contextual_features import (
        linear_features,
        quadratic_features,
    )

    s = np.random.default_rng(1).standard_normal((4, 7))
    assert feature_count(7, "linear") == linear_features(s).shape[1]
    assert feature_count(7, "quadratic") == quadratic_features(s).shape[1]
    assert feature_count(7, "precomputed") == 7


def test_a_small_quadratic_contextual_reps_payload_with_huge_work_goes_to_a_worker() -> None:
    """The QA request: 100 contexts x 280 dimensions of small integers, 56 kB (under the
    64 kB inline limit), 39,621 quadratic features: seconds of work, which ran on a
    dispatch thread ignoring its 100 ms deadline."""
    params = {"returns": _integers((100,)), "contexts": _integers((100, 280), 1),
              "epsilon": 0.5, "features": "quadratic"}
    payload = _payload(params)
    assert len(payload) <= Limits().inline_bytes
    assert serve_inline("contextual_reps", payload, "json") is None
    request = get_operation("contextual_reps").request.model_validate(params)
    assert get_operation("contextual_reps").cost is not None
    assert get_operation("contextual_reps").cost(request) == contextual_reps_cost(
        100, 280, "quadratic")
    # 20 of those dimensions with linear features (21 of them) are cheap: answered inline
    narrow = {**params, "contexts": [row[:20] for row in params["contexts"]],
              "features": "linear"}
    linear = serve_inline("contextual_reps", _payload(narrow), "json")
    assert linear is not None and linear.ok, linear


@pytest.mark.parametrize(("op", "params"), [
    ("contextual_reps", {"returns": _integers((50,)), "contexts": _integers((50, 10), 2),
                         "epsilon": 0.5, "features": "quadratic"}),
    ("contextual_reps", {"returns": _integers((4000,)), "contexts": _integers((4000, 1), 3),
                         "epsilon": 0.5}),
    ("reps", {"returns": _integers((8000,)), "epsilon": 0.5}),
    ("pi2", {"costs": _integers((8000,))}),
])
def test_small_policy_search_requests_stay_inline_and_are_answered_there(
        op: str, params: dict[str, Any]) -> None:
    reply = serve_inline(op, _payload(params), "json")
    assert reply is not None and reply.ok, reply
    got = decode(reply.payload, "json")["result"]
    np.testing.assert_allclose(got["weights"], call(op, params).weights,  # type: ignore[attr-defined]
                               rtol=1e-12, atol=1e-15)


def test_dual_reps_leaves_the_dispatch_threads_for_its_possible_primal_path() -> None:
    # however small: when the dual has no valid KKT point it solves the primal with
    # IPOPT (tens of ms, up to 0.5 s), which cannot be told before the work
    params = {"returns": _integers((20,)), "epsilon": 0.5,
              "log_ratio_bad": (np.asarray(_integers((20,), 4)) / 4 - 1).tolist(),
              "xi": 0.1}
    assert serve_inline("dual_reps", _payload(params), "json") is None
    served = serve_request("dual_reps", _payload(params), "json")  # (as a worker does)
    assert served.ok, served
    np.testing.assert_allclose(decode(served.payload, "json")["result"]["weights"],
                               call("dual_reps", params).weights,  # type: ignore[attr-defined]
                               rtol=1e-12, atol=1e-15)


def test_the_casadi_solver_is_costed_per_sample_and_large_solves_leave_the_dispatch_threads(
        ) -> None:
    returns = _integers((8000,))
    numeric = {"returns": returns, "epsilon": 0.5}
    ipopt = {**numeric, "solver": "casadi"}
    cost = get_operation("reps").cost
    assert cost is not None
    model = get_operation("reps").request
    assert cost(model.model_validate(ipopt)) > Limits().inline_cost
    assert cost(model.model_validate(numeric)) < Limits().inline_cost
    assert serve_inline("reps", _payload(ipopt), "json") is None
    small = serve_inline("reps", _payload({**ipopt, "returns": returns[:200]}), "json")
    assert small is not None and small.ok


def test_the_contextual_cost_grows_with_the_feature_count_not_the_payload() -> None:
    # the same payload size (n x d numbers), ever more features
    few, many, most = (contextual_reps_cost(n, 24_000 // n, "quadratic")
                       for n in (8000, 400, 100))
    assert few < Limits().inline_cost < min(many, most)
    assert contextual_reps_cost(100, 20, "linear") < Limits().inline_cost
    assert contextual_reps_cost(100, 280, "quadratic", "casadi") > contextual_reps_cost(
        100, 280, "quadratic")
