"""Updates from weights: weighted ML, KL-bounded M-step, contextual policy, reuse, bridge."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.errors import InvalidInputError
from promplan.solvers.linalg import gaussian_kl
from promplan.solvers.policy_search import (
    RolloutBuffer,
    fit_linear_gaussian_policy,
    gaussian_entropy,
    kl_bounded_update,
    latent_em_update,
    mixture_importance_weights,
    pi2_cma_update,
    solve_reps,
    weighted_ml_update,
)


def _problem(d: int, n: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    b = rng.normal(size=(d, d))
    cov = b @ b.T / d + np.eye(d)
    mean = 0.1 * rng.normal(size=d)
    theta = rng.multivariate_normal(mean, cov, size=n)
    r = -np.sum((theta - 1.0) ** 2, axis=1)
    return theta, r, mean, cov


def test_weighted_ml_unbiased_normaliser_and_duplicates() -> None:
    theta, _, _, _ = _problem(4, 12)
    d = np.arange(1, 13, dtype=float) % 3 + 1
    up = weighted_ml_update(theta, d)
    mu = d @ theta / d.sum()
    z = (d.sum() ** 2 - (d * d).sum()) / d.sum()
    cov = (theta - mu).T @ np.diag(d) @ (theta - mu) / z
    np.testing.assert_allclose(up.mean, mu, rtol=1e-12)
    np.testing.assert_allclose(up.cov, cov, rtol=1e-10)
    # uniform weights give numpy's unbiased covariance; scaling weights changes nothing
    np.testing.assert_allclose(weighted_ml_update(theta, np.ones(12)).cov, np.cov(theta.T))
    np.testing.assert_allclose(weighted_ml_update(theta, 7.5 * d).cov, up.cov, rtol=1e-12)
    assert up.entropy == pytest.approx(gaussian_entropy(cov))
    assert not up.mean.flags.writeable


def test_weighted_ml_reports_gaussian_kl_both_ways() -> None:
    theta, r, mean, cov = _problem(10, 50)
    res = solve_reps(r, 0.5)
    up = weighted_ml_update(theta, res.weights, mean, cov)
    assert up.kl == pytest.approx(gaussian_kl(up.mean, up.cov, mean, cov), rel=1e-9)
    assert up.kl_reverse == pytest.approx(gaussian_kl(mean, cov, up.mean, up.cov), rel=1e-9)
    assert up.kl > 0.5       # the sample KL bound lets the Gaussian KL through


def test_weighted_ml_degenerate() -> None:
    theta, _, _, _ = _problem(3, 5)
    with pytest.raises(InvalidInputError, match="weights"):
        weighted_ml_update(theta, [0, 0, 1.0, 0, 0])
    with pytest.raises(InvalidInputError, match="weights"):
        weighted_ml_update(theta, [-1, 1, 1, 1, 1.0])
    # fewer samples than dimensions: floored, positive definite, flagged
    theta, _, _, _ = _problem(20, 6)
    up = weighted_ml_update(theta, np.ones(6))
    assert up.floored and np.linalg.eigvalsh(up.cov).min() > 0


@pytest.mark.parametrize("divergence", ["forward", "reverse"])
@pytest.mark.parametrize("d,n", [(10, 50), (40, 200), (30, 10)])
def test_kl_bounded_update_holds_gaussian_kl_at_epsilon(divergence: str, d: int,
                                                        n: int) -> None:
    theta, r, mean, cov = _problem(d, n, d + n)
    w = solve_reps(r, 1.0).weights
    up = kl_bounded_update(theta, w, mean, cov, 0.3, divergence=divergence)
    exact_fwd = gaussian_kl(up.mean, up.cov, mean, cov)
    exact_rev = gaussian_kl(mean, cov, up.mean, up.cov)
    assert up.kl == pytest.approx(exact_fwd, rel=1e-8)
    assert up.kl_reverse == pytest.approx(exact_rev, rel=1e-8)
    held = exact_fwd if divergence == "forward" else exact_rev
    assert held == pytest.approx(0.3, rel=1e-7)
    assert up.nu > 0
    assert up.entropy == pytest.approx(gaussian_entropy(up.cov), rel=1e-9)
    assert np.linalg.eigvalsh(up.cov).min() > 0


def test_kl_bounded_reverse_is_the_constrained_maximiser() -> None:
    """No feasible nearby Gaussian (KL(old||new) <= eps) has a higher weighted likelihood
    ``sum_i p_i log N(theta_i | mu, Sigma)``."""
    theta, r, mean, cov = _problem(3, 40, 5)
    p = solve_reps(r, 1.0).weights
    p = p / p.sum()
    up = kl_bounded_update(theta, p, mean, cov, 0.2, divergence="reverse")
    mw = p @ theta
    scatter = (theta - mw).T @ np.diag(p) @ (theta - mw)

    def objective(mu: np.ndarray, s: np.ndarray) -> float:
        si = np.linalg.inv(s)
        return float(-0.5 * (np.trace(si @ scatter) + (mu - mw) @ si @ (mu - mw)
                             + np.linalg.slogdet(s)[1]))

    rng = np.random.default_rng(0)
    best = objective(up.mean, up.cov)
    checked = 0
    for _ in range(400):
        dm = 2e-3 * rng.normal(size=3)
        dc = 2e-3 * rng.normal(size=(3, 3))
        m2, c2 = up.mean + dm, up.cov + dc + dc.T
        if np.linalg.eigvalsh(c2).min() > 0 and gaussian_kl(mean, cov, m2, c2) <= 0.2:
            checked += 1
            assert objective(m2, c2) <= best + 1e-12
    assert checked > 20


def test_kl_bounded_reverse_matches_the_stationarity_conditions_solved_independently() -> None:
    """The maximiser of sum p log N - nu KL(old||new) is mu = (m + nu mu0)/(1 + nu),
    Sigma = (D + nu Sigma0 + nu/(1+nu) dd^T)/(1 + nu) with D the weighted scatter; nu
    from a dense root-find of KL(old||new) = eps (brentq on nu, inverses allowed here)."""
    from scipy.optimize import brentq

    theta, r, mean, cov = _problem(6, 30, 11)
    p = solve_reps(r, 0.8).weights
    p = p / p.sum()
    m = p @ theta
    scatter = (theta - m).T @ np.diag(p) @ (theta - m)
    delta = m - mean

    def family(nu: float) -> tuple[np.ndarray, np.ndarray]:
        return ((m + nu * mean) / (1 + nu),
                (scatter + nu * cov + nu / (1 + nu) * np.outer(delta, delta)) / (1 + nu))

    nu = brentq(lambda nu: gaussian_kl(mean, cov, *family(nu)) - 0.3, 1e-9, 1e9, xtol=1e-14)
    want_mean, want_cov = family(nu)
    up = kl_bounded_update(theta, p, mean, cov, 0.3, divergence="reverse")
    assert up.nu == pytest.approx(nu, rel=1e-7)
    np.testing.assert_allclose(up.mean, want_mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(up.cov, want_cov, rtol=1e-8, atol=1e-10)
    assert up.kl_reverse == pytest.approx(0.3, rel=1e-8)


def test_kl_bounded_returns_ml_when_within_bound() -> None:
    theta, r, mean, cov = _problem(5, 400, 9)
    w = solve_reps(r, 0.01).weights
    up = kl_bounded_update(theta, w, mean, cov, 5.0)
    ml = weighted_ml_update(theta, w, mean, cov)
    assert up.nu == 0.0
    np.testing.assert_allclose(up.cov, ml.cov)
    with pytest.raises(InvalidInputError, match="divergence"):
        kl_bounded_update(theta, w, mean, cov, 0.1, divergence="both")


def test_linear_gaussian_policy_recovers_gain() -> None:
    rng = np.random.default_rng(3)
    s = rng.normal(size=(300, 2))
    phi = np.column_stack([np.ones(300), s])
    gain = np.array([[1.0, -2.0, 0.5], [0.3, 0.0, 2.0]]).T     # (k=3, M=2)
    theta = phi @ gain + 0.05 * rng.normal(size=(300, 2))
    w = rng.uniform(0.5, 1.5, size=300)
    pol = fit_linear_gaussian_policy(phi, theta, w, ridge=0.0)
    np.testing.assert_allclose(pol.gain, gain, atol=0.02)
    np.testing.assert_allclose(pol.cov, 0.0025 * np.eye(2), atol=0.001)
    dw = np.diag(w)
    expected = np.linalg.solve(phi.T @ dw @ phi, phi.T @ dw @ theta)
    np.testing.assert_allclose(pol.gain, expected, rtol=1e-8)
    np.testing.assert_allclose(pol.mean(phi[:2]), phi[:2] @ pol.gain)


def test_pi2_cma_covariance_around_old_mean() -> None:
    theta, r, mean, _ = _problem(3, 20, 1)
    p = np.exp(r - r.max())
    p /= p.sum()
    m, c = pi2_cma_update(theta, p, mean)
    np.testing.assert_allclose(m, p @ theta)
    np.testing.assert_allclose(c, (theta - mean).T @ np.diag(p) @ (theta - mean), rtol=1e-9)


def test_importance_weights_single_batch_are_ratios_and_buffer() -> None:
    rng = np.random.default_rng(0)
    m0, c0 = np.zeros(2), np.eye(2)
    m1, c1 = np.array([0.3, 0.0]), 0.8 * np.eye(2)
    t0 = rng.multivariate_normal(m0, c0, size=30)
    buf = RolloutBuffer(2).add(t0, rng.normal(size=30), m0, c0)
    iw = buf.importance_weights(m1, c1, truncate=False)
    from promplan.solvers.policy_search import gaussian_logpdf
    ratio = np.exp(gaussian_logpdf(t0, m1, c1) - gaussian_logpdf(t0, m0, c0))
    np.testing.assert_allclose(iw.weights, ratio * 30 / ratio.sum(), rtol=1e-10)
    # the buffer keeps the last `capacity` batches; importance weights of the target
    # distribution that generated everything are 1
    buf = buf.add(t0[:10], np.zeros(10), m1, c1).add(t0[:5], np.zeros(5), m1, c1)
    assert len(buf.batches) == 2 and buf.params.shape == (15, 2)
    same = buf.importance_weights(m1, c1)
    np.testing.assert_allclose(same.weights, 1.0)
    assert same.effective_sample_size == pytest.approx(15)
    with pytest.raises(InvalidInputError, match="counts"):
        mixture_importance_weights(t0, np.zeros(30), np.zeros((1, 30)), [10])


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 1000))
def test_reps_with_importance_weights_uses_them_as_base(seed: int) -> None:
    rng = np.random.default_rng(seed)
    r = rng.normal(size=20)
    w = rng.uniform(0.1, 2.0, size=20)
    res = solve_reps(r, 0.4, importance_weights=w)
    q = w / w.sum()
    assert np.sum(res.weights * np.log(res.weights / q)) == pytest.approx(0.4, abs=1e-8)
    e = q * np.exp((r - r.max()) / res.eta)
    np.testing.assert_allclose(res.weights, e / e.sum(), rtol=1e-9)


def test_latent_em_bridge_weights_are_the_em_weights() -> None:
    from promplan.solvers.reduction.weighted_em import fit_reduced_promp

    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 50)
    demos = [np.column_stack([np.sin(2 * np.pi * t + 0.2 * rng.normal()),
                              np.cos(np.pi * t) * (1 + 0.1 * rng.normal())])
             + 0.01 * rng.normal(size=(50, 2)) for _ in range(8)]
    w = rng.uniform(0.1, 1.0, size=8)
    a = latent_em_update(demos, w, 3, basis=8, max_iter=20)
    b = fit_reduced_promp(demos, 3, basis=8, weights=w, max_iter=20)
    np.testing.assert_allclose(a.log_likelihood, b.log_likelihood)
    # continuing from a reduced ProMP keeps its basis and latent size
    c = latent_em_update(demos, 10 * w, a.promp, max_iter=5)
    assert c.promp.n_params == 3 and c.promp.basis == a.promp.basis


def test_latent_em_update_keeps_a_joint_space_model_joint_space() -> None:
    """QA C t28: r = 2 synergies, N_f = 6, d = 3 came back as a general (18, 12)
    projection, no longer kron(Omega', I_6) (max deviation 2.48)."""
    from promplan.solvers.basis import GaussianBasis
    from promplan.solvers.reduction import fit_joint_space_promp, fit_reduced_promp, joint_omega

    rng = np.random.default_rng(6)
    t = np.linspace(0, 1, 30)
    demos = [np.stack([a * np.sin(2 * np.pi * (1 + 0.3 * k) * t + p) + 0.1 * k
                       for k, (a, p) in enumerate(zip(1 + 0.2 * rng.standard_normal(3),
                                                      0.3 * rng.standard_normal(3),
                                                      strict=True))], 1)
             + 0.02 * rng.standard_normal((30, 3)) for _ in range(10)]
    basis = GaussianBasis(6, margin=0.1)
    syn = fit_joint_space_promp(demos, 2, basis=basis, duration=2.0, max_iter=50)
    np.testing.assert_array_equal(joint_omega(syn.promp), syn.omega)
    w = np.exp(-np.arange(10) / 3.0)
    up = latent_em_update(demos, w, syn.promp, max_iter=20)
    assert up.omega.shape == (3, 2) and up.promp.n_params == 12
    np.testing.assert_array_equal(up.promp.projection, np.kron(up.omega, np.eye(6)))
    assert up.promp.duration == 2.0
    np.testing.assert_array_equal(up.promp.basis.center_values, basis.center_values)
    ref = fit_joint_space_promp(demos, 2, basis=basis, weights=w, duration=2.0,
                                omega_init=syn.omega, max_iter=20)
    np.testing.assert_allclose(up.log_likelihood, ref.log_likelihood, rtol=1e-12)
    ll = up.log_likelihood
    assert np.all(np.diff(ll) >= -1e-9 * np.abs(ll[1:]))
    with pytest.raises(InvalidInputError, match="update_omega"):
        latent_em_update(demos, w, syn.promp, update_omega=False)
    # a parameter-space model stays parameter-space (its projection is no kron)
    par = fit_reduced_promp(demos, 4, basis=basis, max_iter=20)
    assert joint_omega(par.promp) is None
    assert latent_em_update(demos, w, par.promp, max_iter=5).omega.shape == (18, 4)
