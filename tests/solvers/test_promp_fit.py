from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from promplan import InvalidInputError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.promp import demo_statistics, fit_promp, log_likelihood

from .promp_helpers import random_spd


def planted_demos(rng: np.random.Generator, n_demos: int, lengths, n_dofs: int = 2,
                  n_basis: int = 5, noise: float = 1e-3):
    """Demos drawn from a planted ProMP w ~ N(mu, Sigma), y = Phi w + N(0, noise^2 I)."""
    basis = GaussianBasis(n_basis)
    nw = n_dofs * n_basis
    mu = rng.standard_normal(nw)
    cov = random_spd(rng, nw, 0.05)
    w = rng.multivariate_normal(mu, cov, size=n_demos)
    demos = []
    for j in range(n_demos):
        n = lengths[j % len(lengths)]
        g = basis(np.linspace(0, 1, n))
        y = g @ w[j].reshape(n_dofs, n_basis).T
        demos.append(y + noise * rng.standard_normal(y.shape))
    return basis, mu, cov, demos


@pytest.mark.parametrize("method", ["ridge", "em"])
def test_fit_recovers_planted_distribution_from_unequal_lengths(method: str) -> None:
    rng = np.random.default_rng(0)
    basis, mu, cov, demos = planted_demos(rng, 3000, [30, 41, 57], noise=1e-3)
    res = fit_promp(demos, basis=basis, method=method)
    p = res.promp
    se = np.sqrt(np.diag(cov) / 3000)
    assert np.all(np.abs(p.mean - mu) < 5 * se + 1e-4)
    assert np.linalg.norm(p.cov - cov) / np.linalg.norm(cov) < 0.08
    if method == "em":
        np.testing.assert_allclose(np.diag(p.noise_cov), 1e-6, rtol=0.1)
        assert res.converged and res.n_iter >= 1
    assert res.demo_weights.shape == (3000, 10)


def test_log_likelihood_matches_dense_marginal() -> None:
    rng = np.random.default_rng(1)
    basis, mu, cov, demos = planted_demos(rng, 4, [7, 9], noise=0.05)
    noise = random_spd(rng, 2, 0.01)
    dj = np.array([1.0, 0.5, 2.0, 0.0])
    st = demo_statistics(demos, basis, weights=dj)
    expected = 0.0
    for j, y in enumerate(demos):
        g = basis(np.linspace(0, 1, y.shape[0]))
        psi = np.einsum("ab,tf->tabf", np.eye(2), g).reshape(-1, 10)  # rows (t, dof)
        c = psi @ cov @ psi.T + np.kron(np.eye(y.shape[0]), noise)
        expected += dj[j] * multivariate_normal(psi @ mu, c).logpdf(y.ravel())
    np.testing.assert_allclose(log_likelihood(st, mu, cov, noise), expected, rtol=1e-10)


def test_em_never_decreases_likelihood_and_improves_on_ridge() -> None:
    rng = np.random.default_rng(2)
    basis, _, _, demos = planted_demos(rng, 12, [20, 33], n_dofs=3, n_basis=6, noise=0.02)
    res = fit_promp(demos, basis=basis, method="em", tol=0.0, max_iter=40)
    ll = np.array(res.log_likelihood)
    assert len(ll) == 41 and res.n_iter == 40
    assert np.all(np.diff(ll) >= -1e-9 * np.abs(ll[:-1]))
    assert ll[-1] > ll[0]
    st = demo_statistics(demos, basis)
    p = res.promp
    # the reported objective is the one of the returned parameters
    np.testing.assert_allclose(log_likelihood(st, p.mean, p.cov, p.noise_cov), ll[-1],
                               rtol=1e-12)
    np.linalg.cholesky(p.cov)
    np.linalg.cholesky(p.noise_cov)


@pytest.mark.parametrize("cov_floor", [1e-6, 0.0])
def test_em_reports_the_likelihood_and_posteriors_of_the_returned_floored_model(
        cov_floor: float) -> None:
    """The floor lifts small eigenvalues of the returned covariance after EM: the last
    reported L and the demo weights are those of the returned model, not of the
    unfloored last iterate (they were off by 13.5 nats here)."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 50)
    demos = [np.stack([rng.normal(1, .2) * np.sin(2 * t), rng.normal() * t], 1)
             + 1e-3 * rng.normal(size=(50, 2)) for _ in range(30)]
    res = fit_promp(demos, 10, method="em", cov_floor=cov_floor)
    p = res.promp
    st = demo_statistics(demos, p.basis)
    np.testing.assert_allclose(log_likelihood(st, p.mean, p.cov, p.noise_cov),
                               res.log_likelihood[-1], rtol=1e-11)  # (raw vs centred statistics)
    # demo weights: posterior means under the returned parameters (the E-step's mu_j)
    g = p.basis(t)
    psi = np.kron(np.eye(2), g)  # (2 n, 2 N_f), rows DoF-major
    noise = np.kron(p.noise_cov, np.eye(50))
    gain = p.cov @ psi.T @ np.linalg.inv(psi @ p.cov @ psi.T + noise)
    y = demos[3].T.ravel()
    np.testing.assert_allclose(res.demo_weights[3], p.mean + gain @ (y - psi @ p.mean),
                               rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("method", ["ridge", "em"])
def test_integer_weights_equal_duplicated_demos_and_scale_invariance(method: str) -> None:
    rng = np.random.default_rng(3)
    basis, _, _, demos = planted_demos(rng, 5, [15, 22], noise=0.01)
    dj = np.array([2, 1, 3, 1, 1])
    dup = [y for y, k in zip(demos, dj, strict=True) for _ in range(k)]
    kw = {"basis": basis, "method": method, "max_iter": 5, "tol": 0.0}
    a = fit_promp(demos, weights=dj, **kw).promp
    b = fit_promp(dup, **kw).promp
    c = fit_promp(demos, weights=7.5 * dj, **kw).promp
    for q in (b, c):
        np.testing.assert_allclose(a.mean, q.mean, atol=1e-9)
        np.testing.assert_allclose(a.cov, q.cov, atol=1e-9 * np.abs(a.cov).max())
        np.testing.assert_allclose(a.noise_cov, q.noise_cov, rtol=1e-7)
    # a zero weight drops the demo
    z = fit_promp(demos, weights=[1, 1, 1, 1, 0], **kw).promp
    d = fit_promp(demos[:4], **kw).promp
    np.testing.assert_allclose(z.mean, d.mean, atol=1e-9)


def test_explicit_phases_equal_default_and_rank_deficient_prior_is_floored() -> None:
    rng = np.random.default_rng(4)
    basis, _, _, demos = planted_demos(rng, 3, [25, 30], n_dofs=3, n_basis=8)
    a = fit_promp(demos, basis=basis)
    b = fit_promp(demos, basis=basis, phases=[np.linspace(0, 1, len(y)) for y in demos])
    np.testing.assert_array_equal(a.promp.mean, b.promp.mean)
    # 3 demos, 24 weights: the ML covariance has rank 2; the floor keeps it PD
    # (in per-DoF-normalised coordinates: each DoF's variance over all samples)
    root = np.repeat(np.sqrt(np.var(np.concatenate(demos), axis=0)), 8)
    normed = a.promp.cov / np.outer(root, root)
    vals = np.linalg.eigvalsh(normed)
    assert vals.min() >= 0.99e-6 * np.trace(normed) / 24
    assert a.promp.n_params == 24


def test_fit_from_3d_array_and_default_basis() -> None:
    rng = np.random.default_rng(5)
    y = rng.standard_normal((4, 30, 2))
    p = fit_promp(y, 7).promp
    assert p.basis.n_basis == 7 and p.n_dofs == 2 and p.mean.shape == (14,)


@pytest.mark.parametrize(
    ("args", "kwargs", "field"),
    [
        (([],), {}, "demos"),
        (([np.zeros((10, 2)), np.zeros((10, 3))],), {}, "demos"),
        (([np.full((10, 2), np.nan)],), {}, "demos"),
        (([np.zeros((10, 2))],), {"method": "gibbs"}, "method"),
        (([np.zeros((10, 2))] * 2,), {"weights": [1.0, -1.0]}, "weights"),
        (([np.zeros((10, 2))] * 2,), {"weights": [0.0, 0.0]}, "weights"),
        (([np.zeros((10, 2))] * 2,), {"weights": [1.0]}, "weights"),
        (([np.zeros((10, 2))],), {"phases": [np.linspace(0, 2, 10)]}, "phases"),
        (([np.zeros((10, 2))],), {"phases": [np.linspace(0, 1, 9)]}, "phases"),
        (([np.zeros((10, 2))],), {"phases": []}, "phases"),
        (([np.zeros((1, 2))],), {}, "demos"),
        (([np.zeros(10)],), {}, "demos"),
        (([np.zeros((10, 2))],), {"ridge": -1.0}, "ridge"),
        (([np.zeros((10, 2))],), {"noise_floor": 0.0}, "noise_floor"),
        (([np.zeros((10, 2))], 0), {}, "n_basis"),
        ((np.zeros((10, 2)),), {}, "demos"),
    ],
)
def test_bad_fit_input_is_rejected(args, kwargs, field: str) -> None:
    with pytest.raises(InvalidInputError, match=field):
        fit_promp(*args, **kwargs)


def test_rank_deficient_prior_conditioning_hits_or_reports() -> None:
    from promplan.solvers.promp import Observation

    rng = np.random.default_rng(6)
    t = np.linspace(0, 1, 100)
    demos = [np.stack([np.sin(2 * np.pi * t) + 0.01 * rng.standard_normal(100),
                       t + 0.01 * rng.standard_normal(100)], 1) for _ in range(3)]
    p = fit_promp(demos, 20).promp  # 3 demos, 40 weights
    far = [Observation(0.3, [5.0, -4.0]), Observation(0.6, [2.0], dofs=(1,), derivative=1),
           Observation(0.9, [-3.0, 3.0])]
    res = p.condition(far)
    q = res.promp
    np.testing.assert_allclose(q.mean_trajectory([0.3])[0], [5.0, -4.0], atol=1e-8)
    np.testing.assert_allclose(q.mean_trajectory([0.6], 1)[0, 1], 2.0, atol=1e-8)
    np.testing.assert_allclose(q.mean_trajectory([0.9])[0], [-3.0, 3.0], atol=1e-8)
    assert max(np.abs(r).max() for r in res.residuals) < 1e-8
    # contradictory exact observations cannot both hold: the miss is reported
    clash = [Observation(0.5, [1.0], dofs=(0,)), Observation(0.5, [2.0], dofs=(0,))]
    res = p.condition(clash)
    assert res.jitter > 0.0
    miss = np.concatenate(res.residuals)
    assert np.abs(miss).max() > 0.4
    m = res.promp.mean_trajectory([0.5])[0, 0]
    np.testing.assert_allclose(miss, [1.0 - m, 2.0 - m], atol=1e-12)
    np.testing.assert_allclose(m, 1.5, atol=1e-3)  # the compromise between the two


def test_information_form_e_step_equals_covariance_form() -> None:
    from promplan.solvers.promp.fit import _e_step

    rng = np.random.default_rng(7)
    basis, mu, cov, demos = planted_demos(rng, 3, [6, 9], n_dofs=2, n_basis=4, noise=0.05)
    noise = random_spd(rng, 2, 0.01)
    st = demo_statistics(demos, basis)
    means, posts, _ = _e_step(st, mu, cov, noise)
    for j, y in enumerate(demos):
        g = basis(np.linspace(0, 1, y.shape[0]))
        psi = np.einsum("ab,tf->tabf", np.eye(2), g).reshape(-1, 8)
        gamma = psi @ cov @ psi.T + np.kron(np.eye(y.shape[0]), noise)
        gain = cov @ psi.T @ np.linalg.inv(gamma)
        np.testing.assert_allclose(means[j], mu + gain @ (y.ravel() - psi @ mu), atol=1e-9)
        group = next(i for i, m in enumerate(st.members) if j in m)
        np.testing.assert_allclose(posts[group], cov - gain @ psi @ cov, atol=1e-9)


@pytest.mark.parametrize("method", ["ridge", "em"])
def test_ridge_zero_with_fewer_samples_than_basis_functions_is_least_norm(method: str) -> None:
    # ridge=0 is allowed; a singular G^T G used to raise numpy's LinAlgError
    y = np.random.default_rng(0).normal(size=(5, 2))
    res = fit_promp([y], 10, ridge=0.0, method=method)
    g = GaussianBasis(10)(np.linspace(0, 1, 5))
    if method == "ridge":  # least norm of the centred data, plus the mean on every weight
        m = y.mean(axis=0)
        np.testing.assert_allclose(res.demo_weights[0].reshape(2, 10),
                                   (np.linalg.pinv(g) @ (y - m)).T + m[:, None], atol=1e-10)
        np.testing.assert_allclose(res.demo_weights[0].reshape(2, 10) @ g.T, y.T, atol=1e-10)
    np.linalg.cholesky(res.promp.cov)
    assert np.all(np.isfinite(res.log_likelihood))


def _singular_weighted_fit_data():  # type: ignore[no-untyped-def]
    """8 weighted demos of a 2-DoF, 6-basis ProMP: the ML Sigma_w (12 x 12) is singular."""
    rng = np.random.default_rng(0)
    d, nf, nt, nd = 2, 6, 30, 8
    basis = GaussianBasis(nf)
    g = basis(np.linspace(0, 1, nt))
    psi = np.einsum("ab,tf->tabf", np.eye(d), g).reshape(nt * d, d * nf)   # rows (t, dof)
    w = rng.normal(size=(nd, d * nf)) + np.repeat([1.0, -2.0], nf)
    demos = [(psi @ wj).reshape(nt, d) + 0.05 * rng.normal(size=(nt, d)) for wj in w]
    return basis, psi, demos, rng.uniform(0.2, 3.0, nd)


def _dense_log_likelihood(psi, demos, dj, promp) -> float:  # type: ignore[no-untyped-def]
    nt = demos[0].shape[0]
    c = psi @ promp.cov @ psi.T + np.kron(np.eye(nt), promp.noise_cov)
    return float(sum(w * multivariate_normal(psi @ promp.mean, c, allow_singular=False)
                     .logpdf(y.ravel()) for y, w in zip(demos, dj, strict=True)))


@pytest.mark.parametrize("floors", [{}, {"cov_floor": 0.0, "cov_floor_abs": 1e-12},
                                    {"cov_floor": 0.0, "cov_floor_abs": 1e-300}])
def test_reported_likelihood_of_a_singular_prior_is_the_dense_one(floors: dict) -> None:
    # QA A finding 3: the information form inverted a singular Sigma_w: reported - dense
    # L was -7.3e-3 nats (cov_floor_abs 1e-12) and +9.44 nats (1e-300), L ~ 1152
    basis, psi, demos, dj = _singular_weighted_fit_data()
    res = fit_promp(demos, basis=basis, weights=dj, ridge=0.0, **floors)
    if floors:
        assert np.linalg.eigvalsh(res.promp.cov).min() < 1e-12 * np.trace(res.promp.cov)
    dense = _dense_log_likelihood(psi, demos, dj, res.promp)
    np.testing.assert_allclose(res.log_likelihood[-1], dense, rtol=1e-10)


def test_em_from_a_singular_prior_is_monotone_and_reports_the_dense_likelihood() -> None:
    # QA A finding 3: with the floors off EM showed an L decrease of -6.3e-4 at iteration
    # 4 and stopped "converged" (the E-step's L was wrong for the singular Sigma_w)
    basis, psi, demos, dj = _singular_weighted_fit_data()
    res = fit_promp(demos, basis=basis, weights=dj, ridge=0.0, method="em", max_iter=40,
                    tol=0.0, cov_floor=0.0, cov_floor_abs=1e-300)
    trace = np.array(res.log_likelihood)
    assert np.all(np.diff(trace) >= -1e-11 * np.abs(trace[1:]))
    assert trace[-1] - trace[0] > 3.0                   # EM does improve on the ridge fit
    np.testing.assert_allclose(trace[-1], _dense_log_likelihood(psi, demos, dj, res.promp),
                               rtol=1e-10)
