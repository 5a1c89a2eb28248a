"""QA round 6: the weighted EM's log-likelihood on near-noise-free data.

Sigma_y ~ 1e-8 of the data's scale against Sigma_v ~ 0.2: the uncentred statistics'
``tr(Sigma_y^-1 Q_j)`` is ~1e8 per value, and its round-off alone moved L by 2e-9 to
3e-9 relative, so converged EM steps looked like decreases. The reference here is an
independent evaluation of L in residual form (QR least squares per trajectory: a sum
of squares, no cancellation).
"""

from __future__ import annotations

import numpy as np
import pytest

from promplan.solvers.basis import GaussianBasis
from promplan.solvers.promp import ProMP
from promplan.solvers.reduction import compute_log_likelihood, fit_reduced_promp


def near_noise_free(seed: int) -> tuple[list[np.ndarray], np.ndarray]:
    rng = np.random.default_rng(seed)
    nf, d, m = 20, 7, 10
    proj = np.linalg.qr(rng.normal(size=(d * nf, m)))[0]
    gen = ProMP(GaussianBasis(nf), d, 3.0 * rng.normal(size=m),
                np.diag(rng.uniform(1e-4, 0.2, m)), 1e-12 * np.eye(d), projection=proj)
    trajs = list(gen.sample(40, np.linspace(0.0, 1.0, 100), rng))
    return trajs, rng.uniform(0.0, 1.0, 40)


def residual_form_loglik(promp: ProMP, trajs: list[np.ndarray], w: np.ndarray) -> float:
    """sum_j w_j log N(Y_j | ...) with the quadratic form as a least-squares residual:
    min_s |R^-1/2 (y - mean - H L_v s)|^2 + |s|^2 (v = mu_v + L_v s)."""
    n, d = trajs[0].shape
    x = np.linspace(0.0, 1.0, n)
    ly = np.linalg.cholesky(promp.noise_cov)
    lv = np.linalg.cholesky(promp.cov)
    ri = np.kron(np.eye(n), np.linalg.inv(ly))
    a = ri @ promp.design(x) @ lv
    top = np.vstack([a, np.eye(a.shape[1])])
    q, r = np.linalg.qr(top)
    logdet_f = 2.0 * np.sum(np.log(np.abs(np.diag(r))))
    const = n * d * np.log(2.0 * np.pi) + 2.0 * n * np.sum(np.log(np.diag(ly))) + logdet_f
    mean = promp.mean_trajectory(x).reshape(-1)
    total = 0.0
    for wj, y in zip(w, trajs, strict=True):
        rhs = np.r_[ri @ (y.reshape(-1) - mean), np.zeros(a.shape[1])]
        res = rhs - top @ np.linalg.solve(r, q.T @ rhs)
        total += wj * -0.5 * (const + res @ res)
    return float(total)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_em_never_decreases_on_near_noise_free_data(seed: int) -> None:
    trajs, w = near_noise_free(seed)
    fit = fit_reduced_promp(trajs, 10, weights=w, tol=0.0, max_iter=30)
    ll = fit.log_likelihood
    assert np.max(np.linalg.eigvalsh(fit.promp.noise_cov)) < 1e-7   # the hard regime
    assert np.min(np.diff(ll) / np.abs(ll[1:])) >= -1e-10


def test_em_loglik_matches_the_residual_form() -> None:
    trajs, w = near_noise_free(0)
    fit = fit_reduced_promp(trajs, 10, weights=w, tol=0.0, max_iter=30)
    ref = residual_form_loglik(fit.promp, trajs, w)
    assert fit.log_likelihood[-1] == pytest.approx(ref, rel=1e-11)
    per = compute_log_likelihood(fit.promp, trajs)
    assert float(w @ per) == pytest.approx(ref, rel=1e-11)
