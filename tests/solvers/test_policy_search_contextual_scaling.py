"""Contextual REPS weights do not depend on the units of the contexts over the whole
float range, and features at round-off level of their magnitude are dropped (QA 2,
findings 2 and 3: contexts of 1e155 lost a column to an overflowing square; the
products of contexts 5 + 1e-7 s made the eta -> 0 LP "infeasible")."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from promplan.solvers.policy_search import quadratic_features, solve_contextual_reps
from promplan.solvers.policy_search.contextual_limit import greedy_limit, mix_to_bound


def _batch(seed: int, n_s: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(size=30), rng.normal(size=(30, n_s))


@pytest.mark.parametrize("features", ["linear", "quadratic"])
def test_weights_are_invariant_to_context_units_over_the_float_range(features: str) -> None:
    r, s = _batch(3, 2)
    base = solve_contextual_reps(r, s, 0.5, features=features)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # no overflow/underflow warnings
        for unit in (1e-300, 1e-150, 1e77, 1e150, 1e155, 1e200, 1e300):
            res = solve_contextual_reps(r, s * unit, 0.5, features=features)
            assert res.status == base.status == "optimal"
            assert np.abs(res.weights - base.weights).max() < 1e-12, unit
            assert res.sample_kl == pytest.approx(0.5, abs=1e-9)
            if features == "linear":                  # representable features: matched
                err = np.abs(res.weighted_feature_mean - res.feature_mean)
                assert err.max() <= 1e-9 * np.abs(res.features).max(), unit
                np.testing.assert_allclose(res.theta[1:] * unit, base.theta[1:], rtol=1e-9)


def test_callable_and_precomputed_features_of_huge_magnitude_are_matched() -> None:
    r, s = _batch(3, 2)
    base = solve_contextual_reps(r, s, 0.5)
    phi = np.column_stack([np.ones(30), s * 1e200, s[:, :1] * 1e-200])
    for res in (solve_contextual_reps(r, phi, 0.5, features="precomputed"),
                solve_contextual_reps(r, s, 0.5, features=lambda c: phi)):
        assert np.abs(res.weights - base.weights).max() < 1e-12
        scale = np.abs(phi).max(axis=0)
        assert np.max(np.abs(res.weighted_feature_mean - res.feature_mean) / scale) < 1e-9


@pytest.mark.parametrize("seed", range(6))
def test_products_of_shifted_tiny_contexts_are_round_off_and_dropped(seed: int) -> None:
    # s_a s_b of 5 + 1e-7 s sit a few ulp of 25 from what [1, s] explains: collinear,
    # so the quadratic answer is the linear one (it raised SolverError "infeasible")
    r, s = _batch(seed, 3)
    lin = solve_contextual_reps(r, s, 0.5)
    for features in ("linear", "quadratic"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            res = solve_contextual_reps(r, 5 + 1e-7 * s, 0.5, features=features)
        assert res.status == "optimal"
        assert np.abs(res.weights - lin.weights).max() < 1e-7
        assert res.sample_kl <= 0.5 + 1e-9


def _noisy_whitening(phi: np.ndarray) -> np.ndarray:
    """Standardise, SVD, keep sv > 1e-10 sv_max: round-off directions amplified ~1e8."""
    c = phi - phi.mean(axis=0)
    spread = np.sqrt(np.mean(c * c, axis=0))
    varies = spread > 1e3 * np.finfo(float).eps * np.abs(phi).max(axis=0)
    cs = c[:, varies] / spread[varies]
    _, sv, vt = np.linalg.svd(cs / np.sqrt(phi.shape[0]), full_matrices=False)
    keep = sv > 1e-10 * sv[0]
    return cs @ (vt[keep].T / sv[keep])


@pytest.mark.parametrize("seed", [0, 3])
def test_lp_limit_survives_a_numerically_infeasible_lp(seed: int) -> None:
    # the LP is feasible by construction (p = q); HiGHS calls it infeasible on these
    # round-off directions: the limit drops them instead of raising
    r, s = _batch(seed, 3)
    z = _noisy_whitening(quadratic_features(5 + 1e-7 * s))
    r_std = (r - r.max()) / r.std()
    lb = np.full(30, -np.log(30))
    lim = greedy_limit(r_std, z, lb, 1e-9, 100)
    assert np.all(lim.weights >= 0) and lim.weights.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.isfinite(lim.kl) and lim.theta.shape == (z.shape[1],)
    # the kept (leading) directions are matched
    assert np.abs(lim.weights @ z[:, :3]).max() < 1e-8


@pytest.mark.parametrize("solver", ["numeric", "casadi"])
def test_optimal_results_satisfy_the_kl_bound_exactly(solver: str) -> None:
    # QA: "optimal" results exceeded epsilon by up to 9.6e-10 (relative 1.6e-7 at 0.004)
    n_optimal = 0
    for seed in range(8 if solver == "numeric" else 3):
        r, s = _batch(seed, 2)
        for eps in (0.004, 0.05, 0.5):
            res = solve_contextual_reps(r, s, eps, solver=solver)
            assert res.sample_kl <= eps
            if res.status == "optimal":
                n_optimal += 1
                assert res.sample_kl == pytest.approx(eps, abs=1e-9)
                err = np.abs(res.weighted_feature_mean - res.feature_mean).max()
                assert err <= 1e-8 * np.abs(res.features).max()
    assert n_optimal >= 6


@pytest.mark.parametrize("seed", range(5))
def test_mixing_to_the_bound_is_on_its_feasible_side(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lb = np.log(rng.dirichlet(np.ones(20)))
    p0 = np.zeros(20)
    p0[rng.choice(20, 3, replace=False)] = rng.dirichlet(np.ones(3))
    eps = float(rng.uniform(0.01, 1.0))
    p, t = mix_to_bound(p0, lb, eps)
    np.testing.assert_allclose(p, (1 - t) * p0 + t * np.exp(lb), rtol=0, atol=1e-15)
    kl = float(np.sum(p * (np.log(p) - lb)))
    assert kl <= eps and kl == pytest.approx(eps, abs=1e-9) and 0 < t < 1
