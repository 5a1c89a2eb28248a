"""Dual REPS (solvers/policy_search/dual_reps.py): input checks and feasibility."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.errors import InvalidInputError, NoSolutionFound
from promplan.service.codec import decode, encode
from promplan.service.dispatch import serve_request
from promplan.solvers.policy_search import (
    dual_reps_dual,
    dual_reps_log_ratios,
    solve_dual_reps,
    solve_reps,
)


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


# ---------------------------------------------------------------- feasibility (finding 1)
def _primal_check(res, r: np.ndarray, eps: float, ell: np.ndarray, sign: np.ndarray,  # type: ignore[no-untyped-def]
                  bound: np.ndarray, q: np.ndarray | None = None) -> None:
    """The returned weights satisfy every constraint, and dual_value bounds E_p[R]."""
    p = res.weights
    q = np.full(len(r), 1.0 / len(r)) if q is None else q
    m = p > 0
    kl = float(np.sum(p[m] * np.log(p[m] / q[m])))
    assert kl <= eps + 1e-9 and res.sample_kl == pytest.approx(kl, abs=1e-12)
    assert np.all(sign * (kl + ell @ p - bound) >= -1e-8)
    assert res.dual_value >= p @ r - 1e-9 * max(1.0, abs(p @ r))


def _slsqp_value(r: np.ndarray, lb: np.ndarray, eps: float, xi: float) -> float:
    """Best E_p[R] of SLSQP on the primal in softmax logits (an independent local check)."""
    from scipy.optimize import minimize
    from scipy.special import softmax

    n = len(r)

    def kl(x: np.ndarray) -> float:
        p = softmax(x)
        return float(np.sum(p * np.log(n * p + 1e-300)))

    cons = [{"type": "ineq", "fun": lambda x: eps - kl(x)},
            {"type": "ineq", "fun": lambda x: kl(x) + softmax(x) @ lb - xi}]
    best = -np.inf
    for x0 in (np.zeros(n), 3.0 * lb, 3.0 * r):
        out = minimize(lambda x: -softmax(x) @ r, x0, constraints=cons, method="SLSQP",
                       options={"maxiter": 400, "ftol": 1e-12})
        if all(c["fun"](out.x) > -1e-7 for c in cons):
            best = max(best, float(softmax(out.x) @ r))
    return best


def _qa_best_rollout_in_the_bad_region() -> tuple[np.ndarray, np.ndarray]:
    # N = 20, the best rollout where p_bad is dense (l_bad = -5)
    rng = np.random.default_rng(4)
    lb, r = rng.normal(size=20), rng.normal(size=20)
    lb[int(np.argmax(r))] = -5.0
    return r, lb


@pytest.mark.parametrize("solver", ["numeric", "casadi"])
def test_larger_epsilon_never_makes_dual_reps_infeasible(solver: str) -> None:
    # QA A finding 1: epsilon 2.0, 2.3 optimal, epsilon 2.5, 2.796, 10 NoSolutionFound
    # ("cannot hold within KL(p||q) <= epsilon") although the epsilon = 2 weights are
    # feasible for every larger epsilon (the optimum has eta* = 0, c = -lambda < 0)
    r, lb = _qa_best_rollout_in_the_bad_region()
    xi = 1.0
    values = []
    for eps in (2.0, 2.3, 2.5, 2.796, 10.0):
        res = solve_dual_reps(r, eps, lb, xi, solver=solver)
        assert res.status in ("optimal", "locally_optimal")
        _primal_check(res, r, eps, lb[None], np.ones(1), np.array([xi]))
        values.append(float(res.weights @ r))
        if eps > 2.3:
            assert res.sample_kl < eps - 0.1          # the KL bound is slack there
            assert res.kl_bad == pytest.approx(xi, abs=1e-6) and res.lam > 0
    assert np.all(np.diff(values) >= -1e-9)           # monotone in epsilon


def test_slack_kl_bound_solution_is_at_least_as_good_as_slsqp() -> None:
    r, lb = _qa_best_rollout_in_the_bad_region()
    res = solve_dual_reps(r, 2.796, lb, 1.0)
    assert res.weights @ r >= _slsqp_value(r, lb, 2.796, 1.0) - 1e-7
    assert res.dual_value >= res.weights @ r            # honest bound of the gap


@pytest.mark.parametrize("eps", [0.5, 10.0])
def test_equal_returns_with_a_reachable_repulsion_are_optimal(eps: float) -> None:
    # QA A finding 1: solve_dual_reps(zeros, 0.5, lb, 1.0) raised though a tilted p with
    # KL 0.252 <= 0.5 and KL_bad 1.002 >= 1 exists; every feasible p is optimal there
    lb = np.random.default_rng(4).normal(size=20)
    r = np.zeros(20)
    res = solve_dual_reps(r, eps, lb, 1.0)
    assert res.status == "optimal"
    _primal_check(res, r, eps, lb[None], np.ones(1), np.array([1.0]))
    assert res.dual_value == pytest.approx(0.0, abs=1e-9)


def test_unreachable_repulsion_raises_naming_the_constraint() -> None:
    r, lb = _qa_best_rollout_in_the_bad_region()
    # the largest KL(pi||p_bad) within the ball is the REPS point of returns l_bad
    top = solve_reps(lb, 0.5).weights
    reach = float(np.sum(top * np.log(20 * top)) + top @ lb)
    with pytest.raises(NoSolutionFound) as info:
        solve_dual_reps(r, 0.5, lb, reach + 0.05)
    msg = str(info.value)
    assert "KL(pi||p_bad) >= xi" in msg and "epsilon = 0.5" in msg
    found = re.search(r"the largest reached is ([0-9.e+-]+)", msg)
    assert found and float(found.group(1)) == pytest.approx(reach, abs=1e-5)
    assert "that is the largest value reachable" in msg        # certain, not a search
    ok = solve_dual_reps(r, 0.5, lb, reach - 0.05)     # just below it: feasible
    _primal_check(ok, r, 0.5, lb[None], np.ones(1), np.array([reach - 0.05]))


def test_attractor_with_slack_kl_bound_is_a_certified_kkt_point() -> None:
    # eta* = 0 with the attractor active: c = kappa > 0, a valid KKT point that the
    # active-set search (eta > 0 only) missed; CasADi's dual had no eta >= 0 bound and
    # returned eta < 0 called "optimal" (a case of QA's stress run: eta = -0.48, and
    # E_p[R] -0.1375 against the KKT point's -0.1054)
    rng = np.random.default_rng(5)
    th = rng.normal(size=(30, 2))
    r = -np.sum((th - np.array([0.8, -0.3])) ** 2, axis=1)
    lb, lg = dual_reps_log_ratios(th, r, np.zeros(2), np.eye(2), bad_fraction=0.5,
                                  good_fraction=0.3)
    free = solve_dual_reps(r, 2.0, lb, 0.0, log_ratio_good=lg, epsilon_good=50.0)
    eg = 0.5 * free.kl_good                     # the attractor binds, KL(p||q) does not
    res = solve_dual_reps(r, 2.0, lb, 0.0, log_ratio_good=lg, epsilon_good=eg)
    assert res.status == "optimal" and res.active == ("kappa",)
    assert res.eta == 0.0 and res.kappa > 0 and res.sample_kl < 2.0 - 0.1
    assert res.kl_good == pytest.approx(eg, abs=1e-8)
    assert res.dual_value == pytest.approx(res.weights @ r, abs=1e-9)
    _primal_check(res, r, 2.0, np.vstack([lb, lg]), np.r_[1.0, -1.0], np.r_[0.0, eg])
    ca = solve_dual_reps(r, 2.0, lb, 0.0, log_ratio_good=lg, epsilon_good=eg,
                         solver="casadi")
    assert ca.status == "optimal" and ca.eta >= 0.0
    np.testing.assert_allclose(ca.weights, res.weights, atol=1e-7)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n_clusters=st.integers(1, 2), good=st.booleans(),
       eps=st.sampled_from([0.5, 1.0, 2.0, 4.0]), xi=st.floats(0.3, 2.5))
def test_every_result_is_feasible_and_bounded_by_its_dual_value(
        seed: int, n_clusters: int, good: bool, eps: float, xi: float) -> None:
    rng = np.random.default_rng(seed)
    th = rng.normal(size=(20, 2))
    r = -np.sum((th - rng.normal(size=2)) ** 2, axis=1)
    lb, lg = dual_reps_log_ratios(th, r, np.zeros(2), np.eye(2), bad_fraction=0.5,
                                  n_clusters=n_clusters, good_fraction=0.3 if good else None)
    lb2 = np.atleast_2d(lb)
    eg = float(rng.uniform(0.5, 3.0)) if good else None
    try:
        res = solve_dual_reps(r, eps, lb, xi, log_ratio_good=lg, epsilon_good=eg)
    except NoSolutionFound as exc:
        assert "cannot be met within KL(p||q) <= epsilon" in str(exc)
        return
    assert res.status in ("optimal", "locally_optimal", "greedy", "returns_equal")
    k = lb2.shape[0]
    ell = np.vstack([lb2, lg[None]]) if good else lb2
    sign = np.r_[np.ones(k), -1.0] if good else np.ones(k)
    bound = np.r_[np.full(k, xi), eg] if good else np.full(k, xi)
    _primal_check(res, r, eps, ell, sign, bound)
