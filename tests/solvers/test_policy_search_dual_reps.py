"""Dual REPS (solvers/policy_search/dual_reps.py): input checks and feasibility."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.errors import InvalidInputError
from promplan.service.codec import decode, encode
from promplan.service.dispatch import serve_request
from promplan.solvers.policy_search import dual_reps_dual, solve_dual_reps


def _problem(n: int = 20, seed: int = 4) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(size=n), rng.normal(size=n)


# ---------------------------------------------------------------- input checks
@pytest.mark.parametrize("bad", [-1.0, np.float64(-1.0), np.array(-1.0), float("nan")])
def test_scalar_xi_errors_name_xi_and_plain_numbers(bad: object) -> None:
    # QA A finding 4: "invalid xi[0]: ... got np.float64(-1.0)" for a scalar xi
    r, lb = _problem()
    with pytest.raises(InvalidInputError) as info:
        solve_dual_reps(r, 0.5, lb, bad)
    assert info.value.argument == "xi"
    assert "np." not in str(info.value) and "array(" not in str(info.value)
    with pytest.raises(InvalidInputError) as info:
        dual_reps_dual(np.r_[1.0, 0.0, 0.0], r, lb, 0.5, bad)
    assert info.value.argument == "xi"


def test_listed_xi_errors_name_the_element_and_the_length() -> None:
    r, lb = _problem()
    l2 = np.stack([lb, -lb])
    with pytest.raises(InvalidInputError) as info:
        solve_dual_reps(r, 0.5, l2, [0.1, -2.0])
    assert info.value.argument == "xi[1]" and info.value.got == "-2.0"
    with pytest.raises(InvalidInputError) as info:       # was a raw numpy ValueError
        solve_dual_reps(r, 0.5, l2, [0.1, 0.2, 0.3])
    assert info.value.argument == "xi" and "2 values" in info.value.expected
    ok = solve_dual_reps(r, 0.5, l2, [0.0, 0.0])           # a list is accepted
    np.testing.assert_allclose(ok.weights, solve_dual_reps(r, 0.5, l2, 0.0).weights)


def test_service_reply_names_params_xi_for_a_scalar() -> None:
    r, lb = _problem()
    payload = encode({"schema": 1, "id": "q", "params": {
        "returns": r.tolist(), "epsilon": 0.5, "log_ratio_bad": lb.tolist(), "xi": -1.0}},
        "json")
    reply = serve_request("dual_reps", payload, "json")
    err = decode(reply.payload, "json")["error"]
    assert not reply.ok and err["code"] == "invalid_request"
    assert err["field"] == "params.xi"
    assert "got -1.0" in err["message"] and "np." not in err["message"]


def test_epsilon_good_without_log_ratio_good_is_refused() -> None:
    # QA A finding 1: epsilon_good alone was silently ignored
    r, lb = _problem()
    with pytest.raises(InvalidInputError) as info:
        solve_dual_reps(r, 0.5, lb, 0.0, epsilon_good=0.3)
    assert info.value.argument == "epsilon_good" and "log_ratio_good" in info.value.expected
    with pytest.raises(InvalidInputError) as info:
        solve_dual_reps(r, 0.5, lb, 0.0, log_ratio_good=lb)
    assert info.value.argument == "epsilon_good"
