"""Properties of the weighted reduction EM (math.md, "Dimensionality reduction", ProMPs).

Dense references below form the (d n_j x d n_j) matrices on purpose (small sizes):
they are the seed's covariance (gain) form, independent of the library's
information-form code.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

from promplan.errors import InvalidInputError, PromplanError
from promplan.solvers.basis import GaussianBasis, block_basis
from promplan.solvers.promp import Observation, ProMP, fit_promp
from promplan.solvers.reduction import (
    LatentSizeError,
    compute_log_likelihood,
    fit_joint_space_promp,
    fit_reduced_promp,
    projection_from_joint,
)
from promplan.solvers.reduction.demos import compute_demo_stats
from promplan.solvers.reduction.em import EMOptions, run_em
from promplan.solvers.reduction.estep import LatentModel, e_step
from promplan.solvers.reduction.mstep import update_omega_joint, update_omega_parameter

# ----------------------------------------------------------------------------- helpers


def random_model(rng: np.random.Generator, d: int, nf: int, m: int) -> LatentModel:
    omega = rng.standard_normal((d * nf, m))
    a = rng.standard_normal((m, m))
    b = rng.standard_normal((d, d))
    return LatentModel(omega, rng.standard_normal(m), a @ a.T + 0.5 * np.eye(m),
                       0.01 * (b @ b.T) + 0.01 * np.eye(d))


def sample_demos(rng: np.random.Generator, basis: GaussianBasis, model: LatentModel,
                 lengths: list[int]) -> list[np.ndarray]:
    d = model.noise_cov.shape[0]
    nf = basis.n_basis
    demos = []
    lv = np.linalg.cholesky(model.cov)
    ly = np.linalg.cholesky(model.noise_cov)
    for n in lengths:
        v = model.mean + lv @ rng.standard_normal(lv.shape[0])
        w = (model.omega @ v).reshape(d, nf)
        g = basis(np.linspace(0.0, 1.0, n))
        demos.append(g @ w.T + rng.standard_normal((n, d)) @ ly.T)
    return demos


def dense_design(basis: GaussianBasis, n: int, d: int) -> np.ndarray:
    return block_basis(basis(np.linspace(0.0, 1.0, n)), d)  # (n d, d N_f)


def dense_posteriors(demos: list[np.ndarray], basis: GaussianBasis, model: LatentModel):
    """Seed's gain form: Gamma = R + A Sigma_v A^T, mu_j, Sigma_j and log N(Y^j)."""
    d = model.noise_cov.shape[0]
    out = []
    for y in demos:
        n = y.shape[0]
        a = dense_design(basis, n, d) @ model.omega
        gamma = np.kron(np.eye(n), model.noise_cov) + a @ model.cov @ a.T
        gain = np.linalg.solve(gamma, a @ model.cov).T  # Sigma_v A^T Gamma^-1
        yv = y.reshape(-1)
        mu = model.mean + gain @ (yv - a @ model.mean)
        cov = model.cov - gain @ a @ model.cov
        ll = multivariate_normal(a @ model.mean, gamma).logpdf(yv)
        out.append((mu, 0.5 * (cov + cov.T), float(ll), a))
    return out


def dense_em_step(demos, basis, model, weights, kind="parameter", n_latent=None):
    """One EM step with dense matrices (A.8 to A.11 as corrected in math.md)."""
    d = model.noise_cov.shape[0]
    nf = basis.n_basis
    post = dense_posteriors(demos, basis, model)
    w = np.asarray(weights, float)
    total = w.sum()
    mus = np.array([p[0] for p in post])
    mean = w @ mus / total
    cov = sum(wj * (p[1] + np.outer(p[0] - mean, p[0] - mean))
              for wj, p in zip(w, post, strict=True)) / total
    r_inv = np.linalg.inv(model.noise_cov)
    if kind == "fixed":
        omega = model.omega
    elif kind == "parameter":
        m = model.omega.shape[1]
        lhs = np.zeros((d * nf * m, d * nf * m))
        rhs = np.zeros((d * nf, m))
        for wj, y, p in zip(w, demos, post, strict=True):
            psi = dense_design(basis, y.shape[0], d)
            rinv = np.kron(np.eye(y.shape[0]), r_inv)
            g = psi.T @ rinv @ psi
            s = p[1] + np.outer(p[0], p[0])
            lhs += wj * np.kron(s.T, g)
            rhs += wj * psi.T @ rinv @ y.reshape(-1)[:, None] @ p[0][None]
        omega = np.linalg.solve(lhs, rhs.reshape(-1, order="F")).reshape(d * nf, m, order="F")
    else:
        r = n_latent
        num = np.zeros((d, r))
        den = np.zeros((r, r))
        for wj, y, p in zip(w, demos, post, strict=True):
            g = basis(np.linspace(0.0, 1.0, y.shape[0]))
            e_vv = p[1] + np.outer(p[0], p[0])
            for t in range(y.shape[0]):
                phi_t = np.kron(np.eye(r), g[t][None])  # (r, r N_f)
                num += wj * np.outer(y[t], phi_t @ p[0])
                den += wj * phi_t @ e_vv @ phi_t.T
        omega = projection_from_joint(num @ np.linalg.inv(den), nf)
    scatter = np.zeros((d, d))
    for wj, y, p in zip(w, demos, post, strict=True):
        psi = dense_design(basis, y.shape[0], d)
        n = y.shape[0]
        res = (y.reshape(-1) - psi @ omega @ p[0]).reshape(n, d)
        big = psi @ omega @ p[1] @ omega.T @ psi.T
        blocks = sum(big[t * d:(t + 1) * d, t * d:(t + 1) * d] for t in range(n))
        scatter += wj * (res.T @ res + blocks)
    noise = scatter / float(w @ np.array([y.shape[0] for y in demos]))
    return LatentModel(omega, mean, cov, noise)


def trajectory_moments(promp: ProMP, n: int = 40):
    x = np.linspace(0.0, 1.0, n)
    return promp.mean_trajectory(x), promp.cov_trajectory(x)


def as_promp(basis: GaussianBasis, model: LatentModel) -> ProMP:
    return ProMP(basis, model.noise_cov.shape[0], model.mean, model.cov, model.noise_cov,
                 projection=model.omega)


def assert_moments_close(fit: ProMP, true: ProMP, n_samples: int) -> None:
    """Trajectory mean and covariance agree within sampling error (5-6 standard errors)."""
    (m_fit, c_fit), (m_true, c_true) = trajectory_moments(fit), trajectory_moments(true)
    sd = np.sqrt(np.einsum("tii->ti", c_true))
    assert np.all(np.abs(m_fit - m_true) <= 5.0 * sd / np.sqrt(n_samples))
    bound = 6.0 * np.sqrt(2.0 / n_samples) * sd[:, :, None] * sd[:, None, :]
    assert np.all(np.abs(c_fit - c_true) <= bound)


def principal_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    qa, _ = np.linalg.qr(a)
    qb, _ = np.linalg.qr(b)
    s = np.clip(np.linalg.svd(qa.T @ qb, compute_uv=False), -1.0, 1.0)
    return np.arccos(s)


@pytest.fixture(scope="module")
def small():
    rng = np.random.default_rng(3)
    basis = GaussianBasis(5)
    model = random_model(rng, 2, 5, 3)
    demos = sample_demos(rng, basis, model, [9, 13, 9, 11, 13, 9])
    return basis, model, demos


# ---------------------------------------------------------------------------- E-step


def test_information_form_e_step_equals_covariance_form(small) -> None:
    basis, model, demos = small
    stats = compute_demo_stats(demos, basis)
    es = e_step(stats, model)
    ref = dense_posteriors(demos, basis, model)
    assert len(stats.groups) == 3  # three different lengths
    group_of = {int(j): g for g, members in enumerate(stats.groups) for j in members}
    for j, (mu, cov, ll, _) in enumerate(ref):
        np.testing.assert_allclose(es.post_mean[j], mu, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(es.post_cov[group_of[j]], cov, rtol=1e-8, atol=1e-11)
        np.testing.assert_allclose(es.loglik[j], ll, rtol=1e-10)


def test_log_likelihood_of_any_promp_matches_dense_and_primitives() -> None:
    rng = np.random.default_rng(5)
    basis = GaussianBasis(4)
    model = random_model(rng, 2, 4, 2)
    offset = rng.standard_normal(8)
    demos = sample_demos(rng, basis, model, [7, 10])
    promp = ProMP(basis, 2, model.mean, model.cov, model.noise_cov, model.omega, offset)
    ours = compute_log_likelihood(promp, demos)
    for j, y in enumerate(demos):
        psi = dense_design(basis, y.shape[0], 2)
        mean = psi @ (model.omega @ model.mean + offset)
        cov = np.kron(np.eye(y.shape[0]), model.noise_cov) + psi @ promp.weight_cov() @ psi.T
        assert ours[j] == pytest.approx(multivariate_normal(mean, cov).logpdf(y.reshape(-1)),
                                        rel=1e-10)
    # full ProMP fitted by the primitives team: its reported L equals ours
    full = fit_promp(demos * 3, 4, method="ridge", basis=basis)
    assert full.log_likelihood[-1] == pytest.approx(
        float(compute_log_likelihood(full.promp, demos * 3).sum()), rel=1e-8)


# ---------------------------------------------------------------------------- M-step


@pytest.mark.parametrize("kind", ["parameter", "joint"])
def test_em_step_equals_dense_reference(small, kind: str) -> None:
    basis, model, demos = small
    rng = np.random.default_rng(11)
    weights = rng.uniform(0.2, 2.0, len(demos))
    if kind == "joint":
        oj = rng.standard_normal((2, 1))
        model = LatentModel(projection_from_joint(oj, 5), 0.3 * np.ones(5),
                            np.eye(5) * 0.7, model.noise_cov)
        step = lambda s, es: projection_from_joint(update_omega_joint(s, es, 1), 5)  # noqa: E731
    else:
        step = update_omega_parameter
    stats = compute_demo_stats(demos, basis, weights=weights)
    out = run_em(stats, model, step, EMOptions(max_iter=1, tol=0.0))
    ref = dense_em_step(demos, basis, model, weights, kind, n_latent=1)
    got = out.model
    np.testing.assert_allclose(got.mean, ref.mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(got.cov, ref.cov, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(got.omega, ref.omega, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(got.noise_cov, ref.noise_cov, rtol=1e-7, atol=1e-12)
    # the trace: L(theta_0) then L(theta_1), both equal to the dense marginal
    l0, l1 = (sum(wj * p[2] for wj, p in zip(weights, dense_posteriors(demos, basis, mod),
                                              strict=True)) for mod in (model, ref))
    np.testing.assert_allclose(out.log_likelihood, [l0, l1], rtol=1e-10)


# ----------------------------------------------------------------------- monotonicity


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.integers(1, 4), weighted=st.booleans())
def test_weighted_log_likelihood_never_decreases(seed: int, m: int, weighted: bool) -> None:
    rng = np.random.default_rng(seed)
    basis = GaussianBasis(6)
    truth = random_model(rng, 3, 6, 3)
    demos = sample_demos(rng, basis, truth, list(rng.integers(8, 30, 12)))
    weights = rng.exponential(size=12) if weighted else None
    for fit in (fit_reduced_promp(demos, m, basis=basis, weights=weights, tol=0, max_iter=40),
                fit_joint_space_promp(demos, min(m, 3), basis=basis, weights=weights, tol=0,
                                      max_iter=40)):
        ll = fit.log_likelihood
        assert ll.size == fit.n_iter + 1 and (fit.n_iter == 40 or fit.converged)
        assert np.all(np.diff(ll) >= -1e-9 * np.abs(ll[1:])), np.diff(ll).min()


def test_fit_converges_and_reports_trace() -> None:
    rng = np.random.default_rng(0)
    basis = GaussianBasis(6)
    truth = random_model(rng, 3, 6, 2)
    demos = sample_demos(rng, basis, truth, [25] * 30)
    fit = fit_reduced_promp(demos, 2, basis=basis, tol=1e-9, max_iter=2000)
    assert fit.converged and fit.n_iter == fit.log_likelihood.size - 1
    ll = fit.log_likelihood
    assert abs(ll[-1] - ll[-2]) <= 1e-9 * abs(ll[-2])
    assert ll[-1] == pytest.approx(float(compute_log_likelihood(fit.promp, demos).sum()),
                                   rel=1e-12)
    assert not fit.log_likelihood.flags.writeable


# ------------------------------------------------------------------------- invariance


def test_likelihood_and_trajectory_invariant_under_omega_t(small) -> None:
    basis, model, demos = small
    rng = np.random.default_rng(2)
    t = rng.standard_normal((3, 3)) + 2 * np.eye(3)
    t_inv = np.linalg.inv(t)
    moved = LatentModel(model.omega @ t, t_inv @ model.mean, t_inv @ model.cov @ t_inv.T,
                        model.noise_cov)
    p0, p1 = as_promp(basis, model), as_promp(basis, moved)
    np.testing.assert_allclose(compute_log_likelihood(p1, demos),
                               compute_log_likelihood(p0, demos), rtol=1e-10)
    for a, b in zip(trajectory_moments(p0), trajectory_moments(p1), strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    # EM is equivariant: a few iterations from either start give the same trajectories
    stats = compute_demo_stats(demos, basis)
    r0 = run_em(stats, model, update_omega_parameter, EMOptions(max_iter=5, tol=0.0))
    r1 = run_em(stats, moved, update_omega_parameter, EMOptions(max_iter=5, tol=0.0))
    np.testing.assert_allclose(r1.log_likelihood, r0.log_likelihood, rtol=1e-9)
    for a, b in zip(trajectory_moments(as_promp(basis, r0.model)),
                    trajectory_moments(as_promp(basis, r1.model)), strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-7, atol=1e-10)


# ----------------------------------------------------------------------------- weights


@pytest.mark.parametrize("scale", [1e-3, 7.0])
def test_scaling_every_weight_changes_no_update(small, scale: float) -> None:
    basis, _, demos = small
    w = np.array([0.5, 1.0, 2.0, 0.1, 1.5, 0.7])
    a = fit_reduced_promp(demos, 2, basis=basis, weights=w, tol=0, max_iter=15)
    b = fit_reduced_promp(demos, 2, basis=basis, weights=scale * w, tol=0, max_iter=15)
    np.testing.assert_allclose(b.log_likelihood, scale * a.log_likelihood, rtol=1e-9)
    for name in ("mean", "cov", "noise_cov", "projection"):
        np.testing.assert_allclose(getattr(b.promp, name), getattr(a.promp, name),
                                   rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("kind", ["parameter", "joint"])
def test_integer_weights_equal_duplicated_trajectories(small, kind: str) -> None:
    basis, _, demos = small
    counts = [2, 1, 3, 0, 1, 2]
    dup = [y for y, c in zip(demos, counts, strict=True) for _ in range(c)]
    fit = fit_reduced_promp if kind == "parameter" else fit_joint_space_promp
    a = fit(demos, 2, basis=basis, weights=counts, tol=0, max_iter=20)
    b = fit(dup, 2, basis=basis, tol=0, max_iter=20)
    np.testing.assert_allclose(a.log_likelihood, b.log_likelihood, rtol=1e-10)
    for name in ("mean", "cov", "noise_cov", "projection"):
        np.testing.assert_allclose(getattr(a.promp, name), getattr(b.promp, name),
                                   rtol=1e-8, atol=1e-12)


# ------------------------------------------------------------------- full-space limit


def test_identity_omega_is_the_full_space_promp_em() -> None:
    rng = np.random.default_rng(4)
    basis = GaussianBasis(4)
    truth = random_model(rng, 2, 4, 8)
    demos = sample_demos(rng, basis, truth, [15] * 40)
    eye = np.eye(8)
    # Same start as fit_promp's EM (ridge weights with lambda = 1e-8, their ML moments:
    # the initial floors are inactive here), then 30 identical EM iterations.
    ours = fit_reduced_promp(demos, 8, basis=basis, omega_init=eye, update_omega=False,
                             ridge=1e-8, tol=0.0, max_iter=30)
    np.testing.assert_array_equal(ours.promp.projection, eye)
    theirs = fit_promp(demos, 4, method="em", basis=basis, ridge=1e-8, tol=0.0, max_iter=30,
                       cov_floor=0.0, cov_floor_abs=0.0)
    assert ours.n_iter == theirs.n_iter == 30
    np.testing.assert_allclose(ours.log_likelihood, theirs.log_likelihood, rtol=1e-11)
    np.testing.assert_allclose(ours.promp.mean, theirs.promp.mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.promp.cov, theirs.promp.cov, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(ours.promp.noise_cov, theirs.promp.noise_cov, rtol=1e-9)
    # one step from the same start equals the dense reference with Omega = I
    start = LatentModel(eye, truth.omega @ truth.mean, truth.omega @ truth.cov @ truth.omega.T
                        + 0.1 * eye, truth.noise_cov)
    stats = compute_demo_stats(demos[:5], basis)
    step = run_em(stats, start, None, EMOptions(max_iter=1, tol=0.0)).model
    ref = dense_em_step(demos[:5], basis, start, np.ones(5), "fixed")
    np.testing.assert_allclose(step.cov, ref.cov, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(step.noise_cov, ref.noise_cov, rtol=1e-8)


# ----------------------------------------------------------------------- planted model


def test_planted_parameter_space_model_is_recovered() -> None:
    rng = np.random.default_rng(7)
    basis = GaussianBasis(8)
    d, nf, m = 3, 8, 2
    truth = random_model(rng, d, nf, m)
    truth = truth._replace(noise_cov=0.05 * truth.noise_cov)
    train = sample_demos(rng, basis, truth, [40] * 300)
    test = sample_demos(rng, basis, truth, [40] * 200)
    fit = fit_reduced_promp(train, m, basis=basis, tol=1e-10, max_iter=3000)
    angles = principal_angles(fit.omega, truth.omega)
    assert angles.max() < 0.05, angles
    true_promp = as_promp(basis, truth)
    assert_moments_close(fit.promp, true_promp, len(train))
    ll_fit = compute_log_likelihood(fit.promp, test).mean()
    ll_true = compute_log_likelihood(true_promp, test).mean()
    assert abs(ll_fit - ll_true) < 0.5, (ll_fit, ll_true)  # nats per 120-value demo


def test_planted_joint_space_model_is_recovered() -> None:
    rng = np.random.default_rng(8)
    basis = GaussianBasis(6)
    d, r, nf = 4, 2, 6
    oj = rng.standard_normal((d, r))
    a = rng.standard_normal((r * nf, r * nf))
    truth = LatentModel(projection_from_joint(oj, nf), rng.standard_normal(r * nf),
                        0.3 * a @ a.T / (r * nf) + 0.2 * np.eye(r * nf), 1e-3 * np.eye(d))
    train = sample_demos(rng, basis, truth, [30] * 300)
    test = sample_demos(rng, basis, truth, [30] * 100)
    fit = fit_joint_space_promp(train, r, basis=basis, tol=1e-10, max_iter=3000)
    assert fit.omega.shape == (d, r)
    np.testing.assert_allclose(fit.promp.projection, np.kron(fit.omega, np.eye(nf)))
    assert principal_angles(fit.omega, oj).max() < 0.05
    true_promp = as_promp(basis, truth)
    assert_moments_close(fit.promp, true_promp, len(train))
    ll_fit = compute_log_likelihood(fit.promp, test).mean()
    ll_true = compute_log_likelihood(true_promp, test).mean()
    assert abs(ll_fit - ll_true) < 1.0, (ll_fit, ll_true)


# ---------------------------------------------------------------- a reduced ProMP is a ProMP


def test_reduced_promp_conditions_samples_and_maps_to_weights(small) -> None:
    basis, _, demos = small
    fit = fit_reduced_promp(demos, 3, basis=basis)
    promp = fit.promp
    assert promp.n_params == 3 and promp.n_weights == 10
    np.testing.assert_allclose(promp.weight_mean(), fit.omega @ promp.mean)
    np.testing.assert_allclose(promp.weight_cov(), fit.omega @ promp.cov @ fit.omega.T,
                               atol=1e-12)
    target = promp.mean_trajectory(np.array([0.5]))[0] + np.array([0.1, -0.1])
    cond = promp.condition([Observation(0.5, target)])
    assert cond.promp.n_params == 3
    np.testing.assert_allclose(cond.promp.mean_trajectory(np.array([0.5]))[0], target,
                               atol=1e-6)
    assert np.trace(cond.promp.cov) < np.trace(promp.cov)
    samples = promp.sample(4, np.linspace(0, 1, 7), np.random.default_rng(0))
    assert samples.shape == (4, 7, 2)


# ----------------------------------------------------------------------------- bad input


def test_bad_input_raises_promplan_errors(small) -> None:
    basis, _, demos = small
    with pytest.raises(LatentSizeError, match="n_latent") as info:
        fit_reduced_promp(demos, 11, basis=basis)
    assert isinstance(info.value, PromplanError) and info.value.limit == 10
    with pytest.raises(LatentSizeError, match="n_latent"):
        fit_joint_space_promp(demos, 3, basis=basis)
    with pytest.raises(InvalidInputError, match="n_latent"):
        fit_reduced_promp(demos, 0, basis=basis)
    with pytest.raises(InvalidInputError, match="weights"):
        fit_reduced_promp(demos, 2, basis=basis, weights=np.zeros(len(demos)))
    with pytest.raises(InvalidInputError, match="weights"):
        fit_reduced_promp(demos, 2, basis=basis, weights=[1, 1, -1, 1, 1, 1])
    with pytest.raises(InvalidInputError, match="weights"):
        fit_reduced_promp(demos, 2, basis=basis, weights=[1, 1])
    bad = [y.copy() for y in demos]
    bad[2][3, 1] = np.nan
    with pytest.raises(InvalidInputError, match=r"demos\[2\]"):
        fit_reduced_promp(bad, 2, basis=basis)
    with pytest.raises(InvalidInputError, match=r"demos\[1\]"):
        fit_reduced_promp([demos[0], demos[1][:, :1]], 1, basis=basis)
    with pytest.raises(InvalidInputError, match="demos"):
        fit_reduced_promp([], 1, basis=basis)
    with pytest.raises(InvalidInputError, match="omega_init"):
        fit_reduced_promp(demos, 2, basis=basis, omega_init=np.ones((10, 3)))
    with pytest.raises(InvalidInputError, match="tol"):
        fit_reduced_promp(demos, 2, basis=basis, tol=-1.0)
    phases = [np.linspace(0.0, 1.0, y.shape[0]) for y in demos]
    phases[4] = phases[4] * 2.0
    with pytest.raises(InvalidInputError, match=r"phases\[4\]"):
        fit_reduced_promp(demos, 2, basis=basis, phases=phases)
    with pytest.raises(InvalidInputError, match="phases"):
        fit_reduced_promp(demos, 2, basis=basis, phases=phases[:2])


# ------------------------------------------------------------- warm start and latents


def test_warm_start_continues_the_em_and_latents_are_posterior_means(small) -> None:
    basis, _, demos = small
    first = fit_reduced_promp(demos, 2, basis=basis, tol=0, max_iter=10)
    again = fit_reduced_promp(demos, 2, basis=basis, init=first.promp, tol=0, max_iter=10)
    assert again.log_likelihood[0] == pytest.approx(first.log_likelihood[-1], rel=1e-12)
    longer = fit_reduced_promp(demos, 2, basis=basis, tol=0, max_iter=20)
    np.testing.assert_allclose(again.log_likelihood, longer.log_likelihood[10:], rtol=1e-10)
    model = LatentModel(first.promp.projection, first.promp.mean, first.promp.cov,
                        first.promp.noise_cov)
    for j, (mu, _, _, _) in enumerate(dense_posteriors(demos, basis, model)):
        np.testing.assert_allclose(first.latents[j], mu, rtol=1e-8, atol=1e-10)
    # the reduced ProMP survives the plain-dict round trip
    back = ProMP.from_dict(first.promp.to_dict())
    np.testing.assert_allclose(back.projection, first.promp.projection)
    with pytest.raises(InvalidInputError, match="init"):
        fit_reduced_promp(demos, 3, basis=basis, init=first.promp)
    with pytest.raises(InvalidInputError, match="omega_init"):
        fit_reduced_promp(demos, 2, basis=basis, init=first.promp,
                          omega_init=first.promp.projection)
    with pytest.raises(InvalidInputError, match="init"):
        fit_reduced_promp(demos, 2, basis=GaussianBasis(4), init=first.promp)


def test_covariances_stay_positive_definite_on_degenerate_data() -> None:
    """Noise-free demos in a 1-D family, fewer demos than latent dimensions: the floors."""
    rng = np.random.default_rng(0)
    basis = GaussianBasis(5)
    g = basis(np.linspace(0.0, 1.0, 30))
    w = rng.standard_normal((2, 5))
    demos = [g @ (w * (1 + 0.1 * rng.standard_normal())).T for _ in range(3)]
    # the floors act per DoF: relative to each DoF's mean square
    root = np.sqrt(np.mean(np.concatenate(demos) ** 2, axis=0))
    for m in (1, 5, 10):
        fit = fit_reduced_promp(demos, m, basis=basis, max_iter=200)
        assert np.all(np.isfinite(fit.log_likelihood))
        noise = np.linalg.eigvalsh(fit.promp.noise_cov / np.outer(root, root))
        assert noise.min() >= 1e-8 * (1 - 1e-9)
        assert np.linalg.eigvalsh(fit.promp.cov).min() > 0.0
        np.linalg.cholesky(fit.promp.cov)
        ll = fit.log_likelihood
        assert np.all(np.diff(ll) >= -1e-9 * np.abs(ll[1:]))


def exact_span_demos() -> tuple[GaussianBasis, list[np.ndarray]]:
    """Noise-free demos exactly in the span of a 5-function basis (QA C t29)."""
    rng = np.random.default_rng(0)
    basis = GaussianBasis(5)
    g = basis(np.linspace(0, 1, 25))
    return basis, [g @ rng.standard_normal((5, 2)) for _ in range(6)]


@pytest.mark.parametrize("kind, m", [("parameter", 3), ("parameter", 8), ("joint", 2)])
def test_zero_noise_floor_is_refused_at_the_boundary(kind: str, m: int) -> None:
    """noise_floor = 0 let Sigma_y collapse on exact-span data: a raw LinAlgError from the
    E-step (M = 8) or a trace falling by 2.7e13 reported as converged (joint, r = 2)."""
    basis, demos = exact_span_demos()
    fit = fit_reduced_promp if kind == "parameter" else fit_joint_space_promp
    for floor in (0.0, -1e-8):
        with pytest.raises(InvalidInputError, match="noise_floor") as info:
            fit(demos, m, basis=basis, noise_floor=floor, cov_floor=0.0, max_iter=300)
        assert info.value.argument == "noise_floor"
    with pytest.raises(InvalidInputError, match="noise_floor"):
        EMOptions(noise_floor=0.0).checked()
    ok = fit(demos, m, basis=basis, cov_floor=0.0, max_iter=300)   # the default floor
    ll = ok.log_likelihood
    assert np.all(np.diff(ll) >= -1e-9 * np.abs(ll[1:]))


def test_no_raw_linalg_error_leaves_the_fits() -> None:
    """A positive but absurd floor (1e-300) still breaks the E-step's factorisation on
    exact-span data: it surfaces as a promplan SolverError, not numpy's LinAlgError."""
    basis, demos = exact_span_demos()
    with pytest.raises(PromplanError, match="noise_floor") as info:
        fit_reduced_promp(demos, 8, basis=basis, noise_floor=1e-300, max_iter=300)
    assert not isinstance(info.value, np.linalg.LinAlgError)
    assert isinstance(info.value.__cause__, np.linalg.LinAlgError)


def test_warm_start_uses_the_init_basis_and_duration() -> None:
    """QA C t08: init= on a margin/width basis and T = 2.5 s, refitted with basis=8 (an
    int), started from L = -141632.99 instead of the init's own 1104.42 and returned
    margin 0 and duration 1 s."""
    rng = np.random.default_rng(2)
    t = np.linspace(0, 1, 40)
    demos = [np.stack([np.sin(2 * np.pi * t + 0.3 * rng.normal()) * (1 + 0.2 * rng.normal()),
                       np.cos(np.pi * t) + 0.1 * rng.normal()], 1)
             + 0.02 * rng.standard_normal((40, 2)) for _ in range(10)]
    b = GaussianBasis(8, margin=0.2, width_factor=0.7)
    p = fit_reduced_promp(demos, 3, basis=b, duration=2.5, max_iter=30).promp
    weights = np.linspace(1.0, 2.0, 10)
    own = float(weights @ compute_log_likelihood(p, demos))
    for kw in ({}, {"basis": 8}, {"basis": b}, {"basis": p.basis, "duration": 2.5}):
        warm = fit_reduced_promp(demos, 3, init=p, weights=weights, max_iter=1, tol=0.0, **kw)
        assert warm.log_likelihood[0] == pytest.approx(own, rel=1e-12)
        assert warm.log_likelihood[1] >= warm.log_likelihood[0]
        assert same_functions(warm.promp.basis, b) and warm.promp.duration == 2.5
    for kw, name, hint in (({"basis": GaussianBasis(8)}, "basis", "centres -0.2 to 1.2"),
                           ({"basis": 7}, "basis", "its size 8"),
                           ({"duration": 1.0}, "duration", "2.5 s")):
        with pytest.raises(InvalidInputError, match=hint) as info:
            fit_reduced_promp(demos, 3, init=p, **kw)
        assert info.value.argument == name


def same_functions(a: GaussianBasis, b: GaussianBasis) -> bool:
    return (np.array_equal(a.center_values, b.center_values)
            and np.array_equal(a.widths, b.widths))


def test_joint_space_warm_start_continues_from_all_parameters() -> None:
    """fit_joint_space_promp(init=...) (it had only omega_init): L[0] is the init's own
    weighted log-likelihood on its basis and duration, the trace continues the EM."""
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, 30)
    demos = [np.stack([np.sin(2 * np.pi * t + 0.2 * rng.normal()), np.cos(np.pi * t),
                       0.5 * np.sin(2 * np.pi * t) + 0.1 * rng.normal()], 1)
             + 0.02 * rng.standard_normal((30, 3)) for _ in range(8)]
    b = GaussianBasis(6, margin=0.1, width_factor=0.8)
    first = fit_joint_space_promp(demos, 2, basis=b, duration=3.0, tol=0, max_iter=10)
    longer = fit_joint_space_promp(demos, 2, basis=b, duration=3.0, tol=0, max_iter=20)
    for kw in ({}, {"basis": 6}, {"duration": 3.0}):
        again = fit_joint_space_promp(demos, 2, init=first.promp, tol=0, max_iter=10, **kw)
        np.testing.assert_allclose(again.log_likelihood, longer.log_likelihood[10:],
                                   rtol=1e-10)
        assert again.promp.duration == 3.0 and same_functions(again.promp.basis, b)
    w = np.linspace(0.5, 1.5, 8)
    warm = fit_joint_space_promp(demos, 2, init=first.promp, weights=w, max_iter=1)
    assert warm.log_likelihood[0] == pytest.approx(
        float(w @ compute_log_likelihood(first.promp, demos)), rel=1e-12)
    for bad, kw in ((first.promp, {"basis": GaussianBasis(6)}),
                    (first.promp, {"omega_init": first.omega}),
                    (fit_reduced_promp(demos, 3, basis=b, max_iter=5).promp, {})):
        with pytest.raises(InvalidInputError):
            fit_joint_space_promp(demos, 2, init=bad, **kw)
    with pytest.raises(InvalidInputError, match="init"):   # r must match the init's
        fit_joint_space_promp(demos, 1, init=first.promp)
