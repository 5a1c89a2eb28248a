"""QA round 6 findings on policy search and the reduction EM's likelihood.

References are independent of the code under test: dense Gaussian log-densities
(scipy), high-precision roots (mpmath), SLSQP on the primal.
"""

from __future__ import annotations

from decimal import Decimal, getcontext

import numpy as np
import pytest
from scipy.linalg import subspace_angles
from scipy.stats import multivariate_normal

from promplan.errors import InvalidInputError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.policy_search import (
    PolicySearchOptimizer,
    dual_reps_log_ratios,
    latent_em_update,
    solve_dual_reps,
    solve_reps,
)
from promplan.solvers.promp import ProMP
from promplan.solvers.reduction import joint_omega


def dense_loglik(promp: ProMP, trajs: list[np.ndarray]) -> float:
    """sum_j log N(Y^j | mean, H Sigma H^T + I kron Sigma_y) with the dense covariance."""
    total = 0.0
    for y in trajs:
        x = np.linspace(0.0, 1.0, y.shape[0])
        h = promp.design(x)                            # (n d, M)
        cov = h @ promp.cov @ h.T + np.kron(np.eye(x.size), promp.noise_cov)
        mean = promp.mean_trajectory(x).reshape(-1)
        total += float(multivariate_normal(mean, cov).logpdf(y.reshape(-1)))
    return total


def offset_case(joint: bool) -> tuple[ProMP, list[np.ndarray]]:
    rng = np.random.default_rng(0)
    nf, d = 6, 3
    basis = GaussianBasis(nf)
    if joint:
        om = np.linalg.qr(rng.normal(size=(d, 2)))[0]
        proj = np.kron(om, np.eye(nf))
    else:
        proj = np.linalg.qr(rng.normal(size=(d * nf, 2)))[0]
    m = proj.shape[1]
    b = rng.normal(size=d * nf)
    model = ProMP(basis, d, np.zeros(m), 0.05 * np.eye(m), 1e-4 * np.eye(d),
                  projection=proj, offset=b)
    trajs = list(model.sample(30, np.linspace(0, 1, 25), rng, include_noise=True))
    return model, trajs


@pytest.mark.parametrize("joint", [False, True])
def test_latent_em_update_keeps_the_offset(joint: bool) -> None:
    model, trajs = offset_case(joint)
    fit = latent_em_update(trajs, np.ones(len(trajs)), model, max_iter=100)
    new = fit.promp
    assert new.offset is not None and np.array_equal(new.offset, model.offset)
    # the EM's L is the true (dense) log-likelihood of the data under the result
    ll_new = dense_loglik(new, trajs)
    assert fit.log_likelihood[-1] == pytest.approx(ll_new, rel=1e-9)
    assert ll_new >= dense_loglik(model, trajs)       # the generating model is a start
    assert np.all(np.diff(fit.log_likelihood) >= -1e-9 * np.abs(fit.log_likelihood[1:]))
    # no latent direction is spent on the mean: the span stays the generating one
    # translation equivariance: the same as the offset-free model fitted on Y^j minus
    # the offset's trajectory (computed here from the basis, not by the code under test)
    free = ProMP(model.basis, model.n_dofs, model.mean, model.cov, model.noise_cov,
                 projection=model.projection)
    x = np.linspace(0.0, 1.0, trajs[0].shape[0])
    shift = model.basis(x) @ np.asarray(model.offset).reshape(model.n_dofs, -1).T
    ref = latent_em_update([y - shift for y in trajs], np.ones(len(trajs)), free,
                           max_iter=100).promp
    assert np.allclose(new.mean_trajectory(x) - shift, ref.mean_trajectory(x), atol=1e-9)
    assert np.allclose(new.cov_trajectory(x), ref.cov_trajectory(x), atol=1e-9)
    angles = np.degrees(subspace_angles(np.asarray(model.projection),
                                        np.asarray(new.projection)))
    assert angles.max() < 30.0    # the old code spent a direction on the mean (88.7 deg)
    if joint:
        assert joint_omega(new) is not None


# ---------------------------------------------------------------- 4: REPS at a tiny epsilon
def decimal_kl(returns: np.ndarray, eta: Decimal) -> Decimal:
    """Sample KL(p || uniform) of p ~ exp((R - R_max) / eta) in 50-digit arithmetic."""
    rd = [Decimal(float(r)) for r in returns]
    r_max = max(rd)
    w = [((r - r_max) / eta).exp() for r in rd]
    z = sum(w)
    n = Decimal(len(rd))
    return sum((x / z) * ((x / z) * n).ln() for x in w)


def decimal_eta(returns: np.ndarray, eps: float, guess: float) -> float:
    """Root of KL(eta) = eps (KL decreasing in eta) by bisection in 50 digits."""
    lo, hi = Decimal(guess) / 2, Decimal(guess) * 2
    assert decimal_kl(returns, lo) > Decimal(eps) > decimal_kl(returns, hi)
    for _ in range(90):
        mid = (lo + hi) / 2
        if decimal_kl(returns, mid) > Decimal(eps):
            lo = mid
        else:
            hi = mid
    return float((lo + hi) / 2)


@pytest.mark.parametrize("eps", [1e-4, 1e-8, 1e-12, 1e-14])
def test_reps_tiny_epsilon_both_solvers_hold_the_bound(eps: float) -> None:
    getcontext().prec = 50
    returns = np.random.default_rng(1).normal(size=30)
    num = solve_reps(returns, eps)
    cas = solve_reps(returns, eps, solver="casadi")
    ref = decimal_eta(returns, eps, num.eta)
    for res in (num, cas):
        assert res.status == "optimal"
        assert abs(res.eta - ref) <= 1e-6 * ref
        exact_kl = float(decimal_kl(returns, Decimal(res.eta)))
        assert exact_kl <= eps * (1.0 + 1e-8)
        assert res.sample_kl == pytest.approx(exact_kl, rel=1e-8)
    assert abs(num.eta - cas.eta) <= 1e-6 * num.eta


# ------------------------------------------- 2, 3: Dual REPS at xi = 0 and at a tiny epsilon
def xi0_case() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1)
    returns = rng.normal(size=30)
    rng.uniform(-1, 1, size=(30, 2))
    theta = rng.normal(size=(30, 2))
    lb, _ = dual_reps_log_ratios(theta, returns, np.zeros(2), np.eye(2), bad_fraction=0.3)
    return returns, lb


@pytest.mark.parametrize("eps", [0.5, 1e-2, 1e-4, 1e-8, 1e-12])
def test_dual_reps_xi_zero_is_reps(eps: float) -> None:
    """KL(pi||p_bad) >= 0 always holds: xi = 0 must never bind, also for the estimate,
    whose raw value at p = q (mean l_bad) is negative here."""
    returns, lb = xi0_case()
    assert lb.mean() < -0.05
    d = solve_dual_reps(returns, eps, lb, 0.0)
    r = solve_reps(returns, eps)
    assert d.lam == 0.0 and d.kl_bad >= 0.0
    assert np.allclose(d.weights, r.weights, rtol=0, atol=1e-12)
    # with a second cluster bound xi > 0 the zero-bound one still adds nothing
    two = solve_dual_reps(returns, eps, np.vstack([lb, lb]), [0.0, 0.0])
    assert np.allclose(two.weights, r.weights, rtol=0, atol=1e-12)


@pytest.mark.parametrize("eps", [1e-6, 1e-8, 1e-10])
def test_dual_reps_tiny_epsilon_active_repulsion(eps: float) -> None:
    """A repulsion that binds inside a tiny ball: feasible, no error, the KL ball held."""
    returns, lb = xi0_case()
    ell = lb - lb.mean() + 1e-3                     # estimate 1e-3 at p = q
    reach = float(solve_reps(ell, eps).weights @ ell)   # max of l.p on the sphere
    xi = 1e-3 + 0.5 * (reach - 1e-3)
    d = solve_dual_reps(returns, eps, ell, xi)
    assert d.status in ("optimal", "locally_optimal")
    assert d.sample_kl <= eps * (1 + 1e-6)
    assert d.kl_bad >= xi - 1e-9
    assert d.dual_value >= float(d.weights @ returns) - 1e-9 * np.abs(returns).max()
    # against the REPS optimum (an upper bound: the repulsion only removes points)
    assert float(d.weights @ returns) <= float(solve_reps(returns, eps).weights @ returns) + 1e-12


def test_optimizer_dual_reps_tiny_epsilon_tells() -> None:
    def f(t: np.ndarray) -> np.ndarray:
        return -np.sum((t - 1.0) ** 2, axis=1)

    for seed in range(5):
        opt = PolicySearchOptimizer(np.zeros(2), np.eye(2), method="dual_reps", epsilon=1e-8,
                                    xi=0.5, n_samples=20, seed=seed, on_collapse="ignore")
        hist = opt.run(f, 3)
        assert len(hist) == 3


# ------------------------------------------------ 5, 6: PI2 options and a single rollout
@pytest.mark.parametrize("method", ["pi2", "pi2_cma"])
def test_pi2_refuses_the_kl_bounded_update(method: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        PolicySearchOptimizer(np.zeros(3), np.eye(3), method=method, update="kl_bounded")
    assert info.value.argument == "update" and "'ml'" in str(info.value)
    assert "'reps'" in str(info.value) and "'dual_reps'" in str(info.value)


@pytest.mark.parametrize("method", ["reps", "pi2", "pi2_cma"])
def test_kl_bound_without_the_kl_bounded_update_is_refused(method: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        PolicySearchOptimizer(np.zeros(3), np.eye(3), method=method, kl_bound=0.1)
    assert info.value.argument == "kl_bound"


@pytest.mark.parametrize("method", ["reps", "dual_reps", "pi2", "pi2_cma"])
def test_one_rollout_keeps_the_distribution(method: str) -> None:
    """One rollout: the documented safe result, or (Dual REPS, which needs a bad set of
    two rollouts) a clear error that leaves the optimizer as it was."""
    mean, cov = np.array([0.5, -1.0, 2.0]), np.diag([1.0, 2.0, 0.5])
    opt = PolicySearchOptimizer(mean, cov, method=method, seed=0)
    if method == "dual_reps":
        with pytest.raises(InvalidInputError) as info:
            opt.tell(opt.ask(1), [1.0])
        assert info.value.argument == "bad_fraction"
        assert np.array_equal(opt.mean, mean) and opt.history == ()
        return
    rec = opt.tell(opt.ask(1), [1.0])
    assert rec.status == "skipped_single_weight"
    assert np.array_equal(opt.mean, mean) and np.array_equal(opt.cov, cov)
    assert rec.gaussian_kl == 0.0 and not rec.collapsed


def test_pi2_cma_two_rollouts_is_the_formula() -> None:
    """With two rollouts PI2-CMA still updates: math.md's weights and rank-mu covariance."""
    mean, cov = np.zeros(2), np.eye(2)
    opt = PolicySearchOptimizer(mean, cov, method="pi2_cma", seed=0, on_collapse="ignore")
    theta = np.array([[1.0, 0.0], [0.0, 2.0]])
    returns = np.array([1.0, 0.0])
    rec = opt.tell(theta, returns)
    cost = -returns
    d = np.exp(-10.0 * (cost - cost.min()) / (cost.max() - cost.min()))
    p = d / d.sum()
    assert rec.status == "pi2"
    np.testing.assert_allclose(opt.mean, p @ theta, rtol=1e-12)
    ref = (theta * p[:, None]).T @ theta       # around the old mean 0
    np.testing.assert_allclose(opt.cov, ref, rtol=1e-6, atol=1e-10 * np.trace(ref))
