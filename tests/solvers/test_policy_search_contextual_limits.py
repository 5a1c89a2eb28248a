"""Contextual REPS at its limits: the eta -> 0 (linear-programming) optimum, and
features that do not vary or are tiny in their units (the result never depends on
them)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from promplan.solvers.policy_search import (
    ContextualPolicySearchOptimizer,
    linear_features,
    solve_contextual_reps,
    solve_reps,
)


def _lp_value(r: np.ndarray, phi: np.ndarray) -> float:
    """max p.r s.t. p >= 0, sum p = 1, sum p phi = mean(phi): the KL-free relaxation."""
    n = r.shape[0]
    res = linprog(-r, A_eq=np.vstack([phi.T, np.ones((1, n))]),
                  b_eq=np.r_[phi.mean(axis=0), 1.0], bounds=(0, None), method="highs")
    assert res.status == 0
    return float(-res.fun)


def _check_feasible(res, eps: float) -> None:  # type: ignore[no-untyped-def]
    assert res.sample_kl <= eps + 1e-8
    assert np.all(res.weights >= 0) and res.weights.sum() == pytest.approx(1.0, abs=1e-12)
    scale = np.max(np.abs(res.features), axis=0) + 1e-300
    assert np.max(np.abs(res.weighted_feature_mean - res.feature_mean) / scale) < 1e-8


def _qa_problem() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    s = rng.uniform(-1, 1, size=(20, 2))
    return -(rng.normal(size=20) - s[:, 0]) ** 2, s


def test_greedy_result_is_the_lp_optimum_within_the_kl_bound() -> None:
    # QA: "greedy" came back with KL 2.99 > epsilon = 2.5 and feature error 0.18;
    # the LP optimum (E[R] = -0.0642) has KL 2.497 <= 2.5 and is the solution
    r, s = _qa_problem()
    value = _lp_value(r, linear_features(s))
    res = solve_contextual_reps(r, s, 2.5)
    assert res.status == "greedy" and res.eta == 0.0
    _check_feasible(res, 2.5)
    assert res.weights @ r == pytest.approx(value, abs=1e-10)
    assert res.dual_value == pytest.approx(value, abs=1e-10)
    cas = solve_contextual_reps(r, s, 2.5, solver="casadi")
    assert cas.weights @ r == pytest.approx(value, abs=1e-6)
    _check_feasible(cas, 2.5)


def test_just_below_the_lp_limit_the_bound_is_active_and_continuous() -> None:
    r, s = _qa_problem()
    value = _lp_value(r, linear_features(s))
    kappa = solve_contextual_reps(r, s, 2.5).sample_kl        # KL of the eta -> 0 limit
    last = -np.inf
    for eps in (0.3, 1.0, kappa - 1e-3, kappa * (1 - 1e-6), kappa * (1 + 1e-6), 2.5, 4.0):
        res = solve_contextual_reps(r, s, eps)
        _check_feasible(res, eps)
        ret = float(res.weights @ r)
        assert ret <= value + 1e-10 and ret >= last - 1e-10   # monotone in epsilon
        if eps < kappa:
            assert res.status == "optimal" and res.eta > 0
            assert res.sample_kl == pytest.approx(eps, abs=1e-9)
        else:
            assert res.status == "greedy" and ret == pytest.approx(value, abs=1e-10)
        last = ret
    assert last - solve_contextual_reps(r, s, kappa * (1 - 1e-6)).weights @ r < 1e-6


def test_one_hot_returns_with_epsilon_near_log_n_do_not_raise() -> None:
    # QA: N = 1000, R = [0]*999 + [1], epsilon = log N - 1e-6 raised ConvergenceError
    n = 1000
    s = np.random.default_rng(3).uniform(-1, 1, size=(n, 2))
    r = np.r_[np.zeros(n - 1), 1.0]
    for eps in (np.log(n) - 1e-6, 0.5):
        res = solve_contextual_reps(r, s, eps)
        _check_feasible(res, eps)
        assert res.weights @ r <= _lp_value(r, linear_features(s)) + 1e-10
    assert res.status == "optimal" and res.sample_kl == pytest.approx(0.5, abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 60), log_eps=st.floats(-4.0, 2.0),
       discrete=st.booleans())
def test_contextual_result_is_always_feasible(seed: int, n: int, log_eps: float,
                                              discrete: bool) -> None:
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1, 1, size=(n, 2))
    r = -(rng.normal(size=n) - s[:, 0]) ** 2
    if discrete:                                       # ties: degenerate LP faces
        s, r = np.round(2 * s) / 2, np.round(r)
    eps = float(np.exp(log_eps))
    res = solve_contextual_reps(r, s, eps)
    if res.status in ("returns_equal", "single_rollout"):
        return
    _check_feasible(res, eps)
    value = _lp_value(r, linear_features(s))
    assert res.weights @ r <= value + 1e-9
    if res.status == "greedy":
        assert res.weights @ r == pytest.approx(value, abs=1e-8)
    else:
        assert res.status == "optimal" and res.sample_kl == pytest.approx(eps, abs=1e-8)


# --------------------------------------------------------------- feature units
@pytest.mark.parametrize("ctx_scale", [1e-7, 1e-3, 1e4])
def test_weights_do_not_depend_on_context_units(ctx_scale: float) -> None:
    # span [1, a + b s] is that of [1, s]: QA had ConvergenceError at 1e-7 * s
    rng = np.random.default_rng(0)
    r, s = rng.normal(size=50), rng.normal(size=(50, 1))
    ref = solve_contextual_reps(r, s, 0.5)
    for ctx in (ctx_scale * s, 5.0 + ctx_scale * s):
        res = solve_contextual_reps(r, ctx, 0.5)
        assert res.status == "optimal"
        np.testing.assert_allclose(res.weights, ref.weights, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("features", ["linear", "quadratic", "constant_only"])
def test_constant_contexts_reduce_to_episodic_reps(features: str) -> None:
    rng = np.random.default_rng(0)
    r = rng.normal(size=50)
    ctx = np.full((50, 2), 0.3)
    ep = solve_reps(r, 0.5, tol=1e-9)                  # contextual REPS' default tol
    if features == "constant_only":
        res = solve_contextual_reps(r, np.ones((50, 1)), 0.5, features="precomputed")
    else:
        res = solve_contextual_reps(r, ctx, 0.5, features=features)
    assert res.status == "optimal"
    # solve_reps' answer tempered to KL <= epsilon (it stops at |eps - KL| <= tol)
    np.testing.assert_allclose(res.weights, ep.weights, rtol=1e-8, atol=1e-15)
    assert res.eta == pytest.approx(ep.eta, rel=1e-8) and res.eta >= ep.eta
    assert res.sample_kl <= 0.5
    np.testing.assert_allclose(solve_reps(r, 0.5).weights, ep.weights, rtol=1e-7)
    np.testing.assert_array_equal(res.theta, 0.0)


def test_contextual_optimizer_with_constant_contexts_learns_like_reps() -> None:
    opt = ContextualPolicySearchOptimizer(np.zeros(2), np.eye(2), n_contexts=1, epsilon=0.5,
                                          seed=0, on_collapse="ignore")
    ctx = np.full((30, 1), 0.3)
    for _ in range(5):
        th = opt.ask(ctx)
        rec = opt.tell(ctx, th, -np.sum((th - 1.0) ** 2, axis=1))
        assert rec.status == "optimal"
        assert rec.sample_kl == pytest.approx(0.5, abs=1e-9)
    assert np.all(opt.mean(ctx[:1])[0] > 0.5)


@pytest.mark.parametrize("seed", [0, 11, 14])
def test_greedy_weights_are_the_limit_of_the_interior_solutions(seed: int) -> None:
    # tied returns and contexts: the LP's optimal face holds many points; the greedy
    # answer is its least-KL point, which the eta > 0 solutions converge to
    rng = np.random.default_rng(seed)
    s = np.round(2 * rng.uniform(-1, 1, size=(30, 1))) / 2
    r = np.round(-(rng.normal(size=30) - s[:, 0]) ** 2)
    g = solve_contextual_reps(r, s, 50.0)
    assert g.status == "greedy" and np.count_nonzero(g.weights) > 3   # a face, not a vertex
    near = solve_contextual_reps(r, s, g.sample_kl * (1 - 1e-7))
    assert near.status == "optimal"
    np.testing.assert_allclose(near.weights, g.weights, atol=1e-7)


@pytest.mark.parametrize("tol", [1e-9, 1e-6, 1e-3])
@pytest.mark.parametrize("importance", [False, True])
def test_constant_contexts_hold_the_kl_bound_exactly(tol: float, importance: bool) -> None:
    # QA A finding 5: the no-varying-feature branch returned solve_reps' result untempered
    # (KL - epsilon +3.6e-9 at tol 1e-6, +7.1e-5 at tol 1e-3)
    rng = np.random.default_rng(3)
    n = 60
    r = -(rng.normal(size=n) - rng.uniform(-1, 1, n)) ** 2
    iw = rng.uniform(0.2, 2.0, n) if importance else None
    res = solve_contextual_reps(r, np.ones((n, 2)), 0.5, tol=tol, importance_weights=iw)
    ep = solve_reps(r, 0.5, tol=tol, importance_weights=iw)
    assert res.status == "optimal"
    assert res.sample_kl <= 0.5                         # exactly, not up to tol
    assert res.sample_kl >= 0.5 - 10 * tol
    assert res.eta >= ep.eta and res.eta == pytest.approx(ep.eta, rel=100 * tol)
    np.testing.assert_allclose(res.weights, ep.weights, atol=10 * tol)
    # the reported dual value is the dual at the reported temperature
    q = np.ones(n) / n if iw is None else iw / iw.sum()
    g = res.eta * 0.5 + r.max() + res.eta * np.log(q @ np.exp((r - r.max()) / res.eta))
    assert res.dual_value == pytest.approx(g, rel=1e-12)
    assert res.gradient_norm == pytest.approx(0.5 - res.sample_kl, abs=1e-15)
