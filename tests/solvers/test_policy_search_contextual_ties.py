"""Contextual REPS with tied returns: the eta -> 0 limit is the least-KL point of the
LP's optimal face, found by an I-projection that must converge to round-off (QA 2,
finding 1: it gave up at a gradient of 1.2e-9 and the LP vertex, KL 2.70 instead of
1.85, was used), checked against an independent construction (one LP per rollout for
the face's support, scipy's BFGS on the projection's dual)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq, linprog, minimize
from scipy.special import logsumexp

from promplan.solvers.policy_search import linear_features, solve_contextual_reps

S17 = np.array([0.2609816525837876, 0.35438824342475944, -0.7261088283281923,
                0.8000440591328161, 1.0599681423540475, 2.6999110321378934,
                0.9151961120905852, -2.454719734122884, -1.2071017973078724,
                0.33010467030349916, 0.06506912089235681, -1.8644094883871256,
                -0.1439666414314209, -0.36271595241040244, -0.054278708897502914,
                -0.12726554273888452, 0.9157145928609024])[:, None]
R17 = np.array([0.5, -1.0, -1.0, -0.5, -0.0, -0.5, -0.5, -1.0, 1.0, 1.0, 1.0, -0.0, 0.5,
                -1.0, -1.0, -0.5, 0.5])


def _kl_uniform(p: np.ndarray) -> float:
    m = p > 0
    return float(np.sum(p[m] * np.log(p[m] * p.shape[0])))


def _least_kl_lp_optimum(r: np.ndarray, phi: np.ndarray) -> tuple[float, np.ndarray]:
    """LP value and least-KL optimum (uniform q), independently of the solver's path."""
    n = r.shape[0]
    a = np.vstack([phi.T, np.ones((1, n))])
    b = np.r_[phi.mean(axis=0), 1.0]
    lp = linprog(-r, A_eq=a, b_eq=b, bounds=(0, None), method="highs")
    assert lp.status == 0
    value = float(-lp.fun)
    a_opt, b_opt = np.vstack([a, r]), np.r_[b, value - 1e-12]
    support = np.array([
        -linprog(-np.eye(n)[i], A_eq=a_opt, b_eq=b_opt, bounds=(0, None),
                 method="highs").fun > 1e-9 for i in range(n)])
    w = phi[support] - phi.mean(axis=0)

    def dual(lam: np.ndarray) -> tuple[float, np.ndarray]:
        lz = logsumexp(w @ lam)
        return float(lz), np.exp(w @ lam - lz) @ w

    lam = minimize(dual, np.zeros(phi.shape[1]), jac=True, method="BFGS",
                   options={"gtol": 1e-12}).x
    p = np.zeros(n)
    p[support] = np.exp(w @ lam - logsumexp(w @ lam))
    return value, p


def test_tied_best_rollouts_give_the_tilted_greedy_answer() -> None:
    # QA: epsilon 2.0 and 2.5 gave "bound_mixed" (E_p[R] 0.845, 0.965 < 1), 3.0 "greedy"
    # at KL 2.699; tilting q over the three R = 1 rollouts matches the context mean
    best = np.flatnonzero(R17 == 1.0)                          # rollouts 8, 9, 10
    x = S17[best, 0]
    lam = brentq(lambda t: np.exp(t * x) @ (x - S17.mean()), -50.0, 50.0, xtol=1e-15)
    tilt = np.zeros(17)
    tilt[best] = np.exp(lam * x) / np.exp(lam * x).sum()
    kappa = _kl_uniform(tilt)                                   # 1.8486
    last = -np.inf
    for eps in (1.8, kappa + 1e-6, 2.0, 2.5, 3.0):
        res = solve_contextual_reps(R17, S17, eps)
        ret = float(res.weights @ R17)
        assert res.sample_kl <= eps + 1e-9 and ret >= last - 1e-12   # monotone in epsilon
        assert abs(res.weighted_feature_mean - res.feature_mean).max() < 1e-9
        if eps > kappa:
            assert res.status == "greedy" and ret == pytest.approx(1.0, abs=1e-12)
            assert res.sample_kl == pytest.approx(kappa, abs=1e-9)
            assert np.abs(res.weights - tilt).max() < 1e-9
        else:
            assert res.status == "optimal" and 0.99 < ret < 1.0
        last = ret


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(5, 16), n_s=st.integers(1, 2),
       levels=st.integers(2, 4))
def test_tied_returns_greedy_is_the_least_kl_lp_optimum(seed: int, n: int, n_s: int,
                                                        levels: int) -> None:
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(n, n_s))
    r = rng.integers(0, levels, size=n).astype(float)
    if np.ptp(r) == 0:
        r[0] += 1.0
    value, p_ref = _least_kl_lp_optimum(r, linear_features(s))
    kappa = _kl_uniform(p_ref)
    res = solve_contextual_reps(r, s, np.log(n) + 1.0)   # above any KL: bound inactive
    assert res.status == "greedy"
    assert res.weights @ r == pytest.approx(value, abs=1e-9)
    assert abs(res.weighted_feature_mean - res.feature_mean).max() < 1e-9
    assert res.sample_kl == pytest.approx(kappa, abs=1e-7)
    # between the least-KL optimum and any other LP vertex the answer stays greedy
    if kappa > 1e-6:
        mid = solve_contextual_reps(r, s, kappa * (1.0 + 1e-4) + 1e-9)
        assert mid.status == "greedy" and mid.weights @ r == pytest.approx(value, abs=1e-9)
        below = solve_contextual_reps(r, s, 0.5 * kappa)
        assert below.sample_kl <= 0.5 * kappa + 1e-9
        assert below.weights @ r <= value + 1e-9
