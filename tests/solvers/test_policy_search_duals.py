"""Duals of the policy-search package: optimality, CasADi and finite-difference agreement."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.errors import InvalidInputError, NoSolutionFound
from promplan.solvers.policy_search import (
    contextual_reps_dual,
    dual_reps_dual,
    dual_reps_log_ratios,
    linear_features,
    pi2_weights,
    quadratic_features,
    reps_dual,
    reps_weights,
    solve_contextual_reps,
    solve_dual_reps,
    solve_reps,
)


def _returns(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    theta = rng.normal(size=(n, 3))
    return -np.sum((theta - 1.0) ** 2, axis=1) + 0.01 * rng.normal(size=n)


# ---------------------------------------------------------------- episodic REPS
@pytest.mark.parametrize("n,eps", [(50, 0.5), (300, 0.1), (20, 1.5)])
def test_reps_optimality_gradient_zero_and_kl_equals_epsilon(n: int, eps: float) -> None:
    r = _returns(n, n)
    res = solve_reps(r, eps)
    assert res.status == "optimal"
    g, dg, d2g = reps_dual(res.eta, r, eps)
    assert abs(dg) < 1e-9
    assert d2g > 0
    assert res.sample_kl == pytest.approx(eps, abs=1e-9)
    p = res.weights
    assert np.sum(p * np.log(n * p)) == pytest.approx(eps, abs=1e-9)
    assert g == pytest.approx(res.dual_value, rel=1e-12)
    # dual is at a minimum: neighbours are higher
    assert reps_dual(res.eta * 1.01, r, eps)[0] > g
    assert reps_dual(res.eta * 0.99, r, eps)[0] > g


def test_reps_derivatives_match_finite_differences() -> None:
    r = _returns(40, 3)
    for eta in (0.3, 2.0, 17.0):
        _g, dg, d2g = reps_dual(eta, r, 0.4)
        h = 1e-5 * eta
        gp, dgp, _ = reps_dual(eta + h, r, 0.4)
        gm, dgm, _ = reps_dual(eta - h, r, 0.4)
        assert dg == pytest.approx((gp - gm) / (2 * h), rel=1e-6, abs=1e-9)
        assert d2g == pytest.approx((dgp - dgm) / (2 * h), rel=1e-5, abs=1e-9)


@pytest.mark.parametrize("n,eps", [(50, 0.5), (300, 0.2)])
def test_reps_numeric_agrees_with_casadi(n: int, eps: float) -> None:
    r = _returns(n, 7)
    a = solve_reps(r, eps)
    b = solve_reps(r, eps, solver="casadi")
    assert b.eta == pytest.approx(a.eta, rel=1e-6)
    np.testing.assert_allclose(b.weights, a.weights, atol=1e-6)
    assert b.sample_kl == pytest.approx(eps, abs=1e-6)


@settings(max_examples=25, deadline=None)
@given(shift=st.floats(-1e6, 1e6), scale=st.floats(1e-3, 1e3), seed=st.integers(0, 1000))
def test_reps_weights_invariant_to_constant_and_scale(shift: float, scale: float,
                                                      seed: int) -> None:
    r = _returns(30, seed)
    a = solve_reps(r, 0.5)
    b = solve_reps(r + shift, 0.5)
    np.testing.assert_allclose(b.weights, a.weights, atol=1e-8)
    c = solve_reps(scale * r, 0.5)
    np.testing.assert_allclose(c.weights, a.weights, atol=1e-8)
    assert c.eta == pytest.approx(scale * a.eta, rel=1e-7)


def test_reps_weights_formula_and_huge_returns_do_not_overflow() -> None:
    r = _returns(25, 1) * 1e6 - 1e9
    res = solve_reps(r, 0.5)
    assert np.all(np.isfinite(res.weights))
    expected = np.exp((r - r.max()) / res.eta)
    np.testing.assert_allclose(res.weights, expected / expected.sum(), rtol=1e-10)
    np.testing.assert_allclose(reps_weights(r, res.eta), res.weights, rtol=1e-12)


def test_reps_importance_weights_equal_duplicates() -> None:
    r = _returns(10, 2)
    w = np.array([1, 2, 1, 3, 1, 1, 2, 1, 1, 1], dtype=float)
    dup = np.repeat(r, w.astype(int))
    a = solve_reps(r, 0.3, importance_weights=w)
    b = solve_reps(dup, 0.3)
    assert a.eta == pytest.approx(b.eta, rel=1e-8)
    # weight of an original sample = sum of its duplicates' weights
    np.testing.assert_allclose(a.weights, np.add.reduceat(b.weights, np.r_[0, np.cumsum(w)[:-1]
                                                                           .astype(int)]),
                               atol=1e-10)


def test_reps_degenerate_inputs() -> None:
    flat = solve_reps(np.full(7, 3.0), 0.5)
    assert flat.status == "returns_equal"
    np.testing.assert_allclose(flat.weights, np.full(7, 1 / 7))
    assert flat.sample_kl == 0.0
    one = solve_reps([1.0], 0.5)
    assert one.status == "single_rollout" and one.weights[0] == 1.0
    greedy = solve_reps([0.0, 1.0, 2.0], 5.0)     # log 3 < 5: bound cannot be reached
    assert greedy.status == "greedy" and greedy.eta == 0.0
    np.testing.assert_allclose(greedy.weights, [0, 0, 1])
    assert greedy.sample_kl == pytest.approx(np.log(3))
    with pytest.raises(InvalidInputError, match="returns"):
        solve_reps([1.0, np.nan, 2.0], 0.5)
    for bad in (0.0, -1.0, np.inf):
        with pytest.raises(InvalidInputError, match="epsilon"):
            solve_reps([1.0, 2.0], bad)
    with pytest.raises(InvalidInputError, match="solver"):
        solve_reps([1.0, 2.0], 0.5, solver="newton")


# ---------------------------------------------------------------- contextual REPS
def _contextual(n: int = 150, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1, 1, size=(n, 2))
    a = rng.normal(size=n)
    r = -10 * (a - s[:, 0]) ** 2 + 3 * s[:, 1] + 2 * s[:, 0] * s[:, 1]
    return r, s


@pytest.mark.parametrize("features", ["linear", "quadratic"])
def test_contextual_reps_matches_feature_mean_and_kl(features: str) -> None:
    r, s = _contextual()
    res = solve_contextual_reps(r, s, 0.5, features=features)
    phi = linear_features(s) if features == "linear" else quadratic_features(s)
    np.testing.assert_allclose(res.features, phi)
    np.testing.assert_allclose(res.weights @ phi, phi.mean(axis=0), atol=1e-8)
    assert res.sample_kl == pytest.approx(0.5, abs=1e-8)
    _, grad, hess = contextual_reps_dual(res.eta, res.theta, r, phi, 0.5)
    assert np.max(np.abs(grad)) < 1e-7
    assert np.min(np.linalg.eigvalsh(hess)) > -1e-10
    expected = np.exp((r - phi @ res.theta) / res.eta - np.max((r - phi @ res.theta) / res.eta))
    np.testing.assert_allclose(res.weights, expected / expected.sum(), rtol=1e-9)


def test_contextual_reps_callable_features_and_casadi() -> None:
    r, s = _contextual(120, 4)

    def feats(x: np.ndarray) -> np.ndarray:
        return np.column_stack([np.ones(len(x)), np.sin(x[:, 0]), x[:, 1] ** 2])

    a = solve_contextual_reps(r, s, 0.3, features=feats)
    b = solve_contextual_reps(r, s, 0.3, features=feats, solver="casadi")
    assert b.eta == pytest.approx(a.eta, rel=1e-6)
    np.testing.assert_allclose(b.theta, a.theta, atol=1e-6 * (1 + np.abs(a.theta).max()))
    np.testing.assert_allclose(b.weights, a.weights, atol=1e-6)
    np.testing.assert_allclose(a.weighted_feature_mean, feats(s).mean(axis=0), atol=1e-8)


def test_contextual_dual_derivatives_match_finite_differences() -> None:
    r, s = _contextual(60, 2)
    phi = linear_features(s)
    x = np.array([1.7, 0.3, -0.5, 1.1])
    _g, grad, hess = contextual_reps_dual(x[0], x[1:], r, phi, 0.4)
    h = 1e-6
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        gp, grp, _ = contextual_reps_dual(x[0] + e[0], x[1:] + e[1:], r, phi, 0.4)
        gm, grm, _ = contextual_reps_dual(x[0] - e[0], x[1:] - e[1:], r, phi, 0.4)
        assert grad[k] == pytest.approx((gp - gm) / (2 * h), rel=1e-5, abs=1e-7)
        np.testing.assert_allclose(hess[:, k], (grp - grm) / (2 * h), rtol=1e-4, atol=1e-6)


def test_contextual_reps_degenerate() -> None:
    s = np.random.default_rng(0).normal(size=(5, 2))
    res = solve_contextual_reps(np.ones(5), s, 0.5)
    assert res.status == "returns_equal"
    np.testing.assert_allclose(res.weights, 0.2)
    with pytest.raises(InvalidInputError, match="contexts"):
        solve_contextual_reps(np.ones(5), s[:4], 0.5)
    with pytest.raises(InvalidInputError, match="features"):
        solve_contextual_reps(np.arange(5.0), s, 0.5, features="cubic")


# ---------------------------------------------------------------- Dual REPS
def _dual_setup(seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                        np.ndarray]:
    rng = np.random.default_rng(seed)
    mu, cov = np.zeros(2), np.eye(2)
    theta = rng.multivariate_normal(mu, cov, size=100)
    r = -np.sum((theta - np.array([1.5, 0.0])) ** 2, axis=1)
    l_bad, l_good = dual_reps_log_ratios(theta, r, mu, cov, bad_fraction=0.2,
                                         good_fraction=0.2)
    assert l_good is not None
    return theta, r, l_bad, l_good, mu


def _check_kkt(res, eps: float, xi: float | None, eg: float | None) -> None:  # type: ignore[no-untyped-def]
    tol = 1e-7
    assert res.sample_kl <= eps + tol
    assert res.eta * (eps - res.sample_kl) == pytest.approx(0.0, abs=1e-6)
    if xi is not None:
        assert res.kl_bad >= xi - tol
        assert res.lam >= 0
        assert res.lam * (res.kl_bad - xi) == pytest.approx(0.0, abs=1e-6)
    if eg is not None:
        assert res.kl_good <= eg + tol
        assert res.kappa >= 0
        assert res.kappa * (eg - res.kl_good) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("dxi,deg,active", [(-0.5, None, ()), (0.1, None, ("lambda",)),
                                            (0.3, None, ("lambda",)),
                                            (-0.5, -0.05, ("kappa",)),
                                            (-0.5, 0.2, ()),
                                            (0.1, 0.03, ("lambda", "kappa"))])
def test_dual_reps_constraints_hold_at_solution(dxi: float, deg: float | None,
                                                active: tuple[str, ...]) -> None:
    """Bounds set relative to the plain REPS solution, so each case activates what it says."""
    _, r, l_bad, l_good, _ = _dual_setup()
    free = solve_dual_reps(r, 0.5, l_bad, 0.0, log_ratio_good=l_good, epsilon_good=1e3)
    xi = free.kl_bad + dxi
    eg = None if deg is None else free.kl_good + deg
    res = solve_dual_reps(r, 0.5, l_bad, xi, log_ratio_good=l_good if eg else None,
                          epsilon_good=eg)
    assert res.active == active
    _check_kkt(res, 0.5, xi, eg)
    # the reported KLs are the sample estimates of the module docstring
    p = res.weights
    klq = float(np.sum(p * np.log(p * len(p))))
    assert res.sample_kl == pytest.approx(klq, abs=1e-12)
    assert res.kl_bad == pytest.approx(klq + p @ l_bad, abs=1e-10)
    # agrees with IPOPT
    c = solve_dual_reps(r, 0.5, l_bad, xi, log_ratio_good=l_good if eg else None,
                        epsilon_good=eg, solver="casadi")
    np.testing.assert_allclose([c.eta, c.lam, c.kappa], [res.eta, res.lam, res.kappa],
                               atol=1e-6 * max(1.0, res.eta))
    np.testing.assert_allclose(c.weights, res.weights, atol=1e-6)


def test_dual_reps_gradient_matches_finite_differences() -> None:
    _, r, l_bad, l_good, _ = _dual_setup(3)
    y = np.array([2.0, 0.3, 0.2])
    _g, grad, hess = dual_reps_dual(y, r, l_bad, 0.5, 1.0, l_good, 0.8)
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        gp, grp, _ = dual_reps_dual(y + e, r, l_bad, 0.5, 1.0, l_good, 0.8)
        gm, grm, _ = dual_reps_dual(y - e, r, l_bad, 0.5, 1.0, l_good, 0.8)
        assert grad[k] == pytest.approx((gp - gm) / (2 * h), rel=1e-5, abs=1e-7)
        np.testing.assert_allclose(hess[:, k], (grp - grm) / (2 * h), rtol=1e-4, atol=1e-6)


def test_dual_reps_without_bad_is_reps_and_infeasible_raises() -> None:
    _, r, l_bad, _, _ = _dual_setup()
    a = solve_dual_reps(r, 0.5, None, 0.0)
    b = solve_reps(r, 0.5)
    assert a.eta == pytest.approx(b.eta, rel=1e-8)
    np.testing.assert_allclose(a.weights, b.weights, atol=1e-10)
    with pytest.raises(NoSolutionFound):
        solve_dual_reps(r, 0.5, l_bad, 50.0)
    with pytest.raises(InvalidInputError, match="epsilon_good"):
        solve_dual_reps(r, 0.5, l_bad, 1.0, log_ratio_good=l_bad)


# ---------------------------------------------------------------- PI2
@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), h=st.floats(0.1, 50.0))
def test_pi2_weights_against_the_formula(seed: int, h: float) -> None:
    s = np.random.default_rng(seed).normal(size=17) * 5
    res = pi2_weights(s, h)
    e = np.exp(-h * (s - s.min()) / (s.max() - s.min()))
    np.testing.assert_allclose(res.weights, e / e.sum(), rtol=1e-12)
    assert res.sample_kl == pytest.approx(np.sum(res.weights * np.log(17 * res.weights)))
    # invariant to affine transforms of the costs
    np.testing.assert_allclose(pi2_weights(3 * s + 7, h).weights, res.weights, rtol=1e-10)


def test_pi2_equal_costs_uniform_and_bad_h() -> None:
    np.testing.assert_allclose(pi2_weights(np.zeros(4)).weights, 0.25)
    with pytest.raises(InvalidInputError, match="h"):
        pi2_weights([1.0, 2.0], h=0.0)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 400), log_eps=st.floats(-9.0, 1.5),
       ties=st.booleans(), heavy=st.booleans())
def test_reps_robust_over_random_inputs(seed: int, n: int, log_eps: float, ties: bool,
                                        heavy: bool) -> None:
    rng = np.random.default_rng(seed)
    r = rng.standard_cauchy(n) if heavy else rng.normal(size=n)
    if ties:
        r = np.round(r)
    eps = float(np.exp(log_eps))
    res = solve_reps(r, eps)
    assert np.all(np.isfinite(res.weights)) and res.weights.sum() == pytest.approx(1.0)
    if res.status == "optimal":
        assert res.sample_kl == pytest.approx(eps, abs=1e-9)
    elif res.status == "greedy":
        n_best = int(np.sum(r == r.max()))
        assert eps >= np.log(n / n_best) - 1e-12
        assert res.sample_kl == pytest.approx(np.log(n / n_best))
    else:
        assert res.status == "returns_equal"
        assert np.all(r == r[0])


def test_dual_reps_dual_value_and_greedy_case() -> None:
    _, r, l_bad, _, _ = _dual_setup()
    a = solve_dual_reps(r, 0.5, l_bad, 0.0)
    assert a.dual_value == pytest.approx(solve_reps(r, 0.5).dual_value, rel=1e-10)
    xi = a.kl_bad + 0.1
    b = solve_dual_reps(r, 0.5, l_bad, xi)
    assert b.active == ("lambda",)
    g, grad, _ = dual_reps_dual(np.array([b.eta, b.lam, b.kappa]), r, l_bad, 0.5, xi)
    assert b.dual_value == pytest.approx(g, rel=1e-9)
    assert np.max(np.abs(grad[:2])) < 1e-6
    assert b.dual_value >= b.weights @ r - 1e-9          # weak duality
    # an epsilon the greedy weights satisfy: eta = 0, status from REPS, constraint checked
    g = solve_dual_reps(r, 10.0, l_bad, 0.5)
    assert g.status == "greedy" and g.eta == 0.0 and g.kl_bad >= 0.5


def test_dual_reps_casadi_checks_feasibility() -> None:
    _, r, l_bad, _, _ = _dual_setup()
    with pytest.raises(NoSolutionFound):
        solve_dual_reps(r, 0.5, l_bad, 50.0, solver="casadi")


def test_zero_importance_weight_equals_dropping_the_rollout() -> None:
    r = _returns(12, 5)
    w = np.ones(12)
    w[[2, 7]] = 0.0
    keep = w > 0
    a = solve_reps(r, 0.4, importance_weights=w)
    b = solve_reps(r[keep], 0.4)
    assert a.eta == pytest.approx(b.eta, rel=1e-9)
    assert np.all(a.weights[~keep] == 0.0)
    np.testing.assert_allclose(a.weights[keep], b.weights, atol=1e-12)
    rc, s = _contextual(40, 6)
    c = solve_contextual_reps(rc, s, 0.4, importance_weights=np.r_[np.zeros(5), np.ones(35)])
    d = solve_contextual_reps(rc[5:], s[5:], 0.4)
    assert c.eta == pytest.approx(d.eta, rel=1e-7)
    np.testing.assert_allclose(c.weights[5:], d.weights, atol=1e-9)


def test_contextual_integer_importance_weights_equal_duplicates() -> None:
    r, s = _contextual(30, 8)
    w = (np.arange(30) % 3 + 1).astype(float)
    a = solve_contextual_reps(r, s, 0.3, importance_weights=w)
    idx = np.repeat(np.arange(30), w.astype(int))
    b = solve_contextual_reps(r[idx], s[idx], 0.3)
    assert a.eta == pytest.approx(b.eta, rel=1e-7)
    np.testing.assert_allclose(a.theta, b.theta, atol=1e-6 * (1 + np.abs(b.theta).max()))


@settings(max_examples=15, deadline=None)
@given(shift=st.floats(-1e5, 1e5), scale=st.floats(1e-2, 1e2))
def test_contextual_and_dual_weights_invariant_to_affine_returns(shift: float,
                                                                 scale: float) -> None:
    r, s = _contextual(60, 3)
    a = solve_contextual_reps(r, s, 0.5)
    b = solve_contextual_reps(scale * r + shift, s, 0.5)
    np.testing.assert_allclose(b.weights, a.weights, atol=1e-7)
    assert b.eta == pytest.approx(scale * a.eta, rel=1e-6)
    _, rd, l_bad, _, _ = _dual_setup()
    xi = solve_dual_reps(rd, 0.5, l_bad, 0.0).kl_bad + 0.1
    c = solve_dual_reps(rd, 0.5, l_bad, xi)
    d = solve_dual_reps(scale * rd + shift, 0.5, l_bad, xi)
    np.testing.assert_allclose(d.weights, c.weights, atol=1e-7)
    assert d.lam == pytest.approx(scale * c.lam, rel=1e-6)


def test_dual_reps_several_bad_clusters_kkt_and_casadi() -> None:
    rng = np.random.default_rng(4)
    mu, cov = np.zeros(2), np.eye(2)
    theta = rng.multivariate_normal(mu, cov, size=120)
    r = np.exp(-np.sum((theta - [1.5, 0.5]) ** 2, axis=1)) - 0.3 * np.abs(theta[:, 1])
    l_bad, l_good = dual_reps_log_ratios(theta, r, mu, cov, bad_fraction=0.4, n_clusters=3,
                                         good_fraction=0.2)
    assert l_bad.shape == (3, 120) and l_good is not None
    free = solve_dual_reps(r, 0.5, l_bad, 0.0)
    xi = free.kl_bads + np.array([0.15, -1.0, 0.1])       # two repulsions active, one not
    res = solve_dual_reps(r, 0.5, l_bad, xi)
    assert set(res.active) == {"lambda[0]", "lambda[2]"}
    assert res.sample_kl == pytest.approx(0.5, abs=1e-7)
    assert np.all(res.kl_bads >= xi - 1e-7)
    np.testing.assert_allclose(res.lams * (res.kl_bads - xi), 0.0, atol=1e-6)
    assert res.lams[1] == 0.0 and res.lam == pytest.approx(res.lams.sum())
    y = np.r_[res.eta, res.lams, 0.0]
    g, grad, _ = dual_reps_dual(y, r, l_bad, 0.5, xi)
    assert g == pytest.approx(res.dual_value, rel=1e-9)
    assert abs(grad[0]) < 1e-7 and abs(grad[1]) < 1e-7 and abs(grad[3]) < 1e-7
    c = solve_dual_reps(r, 0.5, l_bad, xi, solver="casadi")
    np.testing.assert_allclose(c.lams, res.lams, atol=1e-6 * max(1.0, res.eta))
    np.testing.assert_allclose(c.weights, res.weights, atol=1e-6)
    with pytest.raises(InvalidInputError, match="bad_fraction"):     # < 2 per cluster
        dual_reps_log_ratios(theta, r, mu, cov, bad_fraction=0.05, n_clusters=4)


@pytest.mark.parametrize("scale", [1e-300, 1e-150, 1e150, 1e160, 1e300])
def test_weights_are_scale_invariant_up_to_the_float_range(scale: float) -> None:
    """Returns near the float range's ends (squares overflow, differences overflow)
    give the weights of unit-scale returns, never a silent greedy/uniform answer."""
    r = _returns(20, 4)
    r = r / np.abs(r).max()
    a = solve_reps(r, 0.5)
    b = solve_reps(r * scale, 0.5)
    assert b.status == a.status == "optimal"
    np.testing.assert_allclose(b.weights, a.weights, rtol=1e-9, atol=1e-12)
    assert b.eta == pytest.approx(a.eta * scale, rel=1e-9)
    assert b.sample_kl == pytest.approx(0.5, abs=1e-9)
    rc, s = _contextual(40, 2)
    rc = rc / np.abs(rc).max()
    c, d = solve_contextual_reps(rc, s, 0.5), solve_contextual_reps(rc * scale, s, 0.5)
    np.testing.assert_allclose(d.weights, c.weights, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(pi2_weights(r * scale).weights, pi2_weights(r).weights,
                               rtol=1e-12)


def test_pi2_costs_at_both_ends_of_the_float_range() -> None:
    w = pi2_weights([1e308, 0.0, -1e308]).weights
    np.testing.assert_allclose(w, pi2_weights([1.0, 0.0, -1.0]).weights, rtol=1e-12)
    s = solve_reps(np.array([1e308, 0.0, -1e308, 5e307]), 0.5)
    assert np.all(np.isfinite(s.weights)) and s.sample_kl == pytest.approx(0.5, abs=1e-9)


@pytest.mark.parametrize("offset", [1e6, 1e9, 1e12, -1e12, 1e15])
def test_pi2_costs_sharing_a_large_offset_lose_no_precision(offset: float) -> None:
    # QA A finding 2: dividing by max|S| before subtracting min S rounded the offset
    # away (relative weight errors 2.4e-10 / 2.4e-7 / 2.4e-4 at 1e6 / 1e9 / 1e12)
    base = np.arange(4.0)
    costs = offset + base
    assert np.all(costs - offset == base)              # exactly representable
    exact = np.exp(-10.0 * base / 3.0)
    exact /= exact.sum()
    np.testing.assert_allclose(pi2_weights(costs).weights, exact, rtol=1e-14)
    # random costs: the weights of offset + s are those of the differences the floats
    # hold ((offset + s) - offset is exact), to round-off
    s = np.random.default_rng(7).normal(size=25)
    held = (offset + s) - offset
    np.testing.assert_allclose(pi2_weights(offset + s).weights, pi2_weights(held).weights,
                               rtol=1e-13)
