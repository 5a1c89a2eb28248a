"""Weighted M-step of the reduction EM (math.md, ProMPs DR, M-step, A.8 to A.11 corrected).

Given the posteriors ``N(mu_j, Sigma_post,g)`` of the E-step and weights d_j
(D = sum_j d_j), each update below maximises the weighted expected complete-data
log-likelihood in its block, so that (mu_v, Sigma_v) -> Omega -> Sigma_y is a
conditional-maximisation EM whose marginal likelihood cannot decrease:

- ``mu_v = sum_j d_j mu_j / D``;
  ``Sigma_v = sum_j d_j [Sigma_post + (mu_j - mu_v)(mu_j - mu_v)^T] / D``  (A.8, A.9);
- parameter space: ``sum_g K_g Omega_a S_g = B0_a`` for every DoF block a
  (``Omega_a``: N_f x M), with ``S_g = sum_{j in g} d_j (Sigma_post + mu_j mu_j^T)`` and
  ``B0 = sum_j d_j vec(C_j) mu_j^T``; this is ``Omega = G^+ B S^{-1}`` (A.10 corrected)
  when all demos share a phase grid; Sigma_y cancels, so the step is exact;
- joint space: ``Omega_j = (sum_j d_j C_j V_j^T) (sum_j d_j E[sum_t z_t z_t^T])^{-1}``
  with ``V_j = mu_j.reshape(r, N_f)`` and ``z_t = Phi_t^T v`` (math.md, joint-space variant);
- ``Sigma_y = sum_j d_j [E_j(Omega mu_j) + sum_t Phi_t^T Omega Sigma_post Omega^T Phi_t]
  / sum_j d_j n_j`` (A.11 corrected; ``sum_j d_j n_j = D N_t`` for equal lengths).

The floors: ``Sigma_v`` and ``Sigma_y`` are symmetrised and their eigenvalues
lifted to ``max(absolute, floor * trace / n)`` (:func:`promplan.solvers.linalg.floor_covariance`);
with the defaults (``floor = 1e-10``, absolute noise floor ``1e-12`` [units^2]) the
floors are inactive on any data with noise above round-off.
"""

from __future__ import annotations

import numpy as np

from promplan.solvers.linalg import cholesky, floor_covariance
from promplan.solvers.reduction.demos import DemoStats
from promplan.solvers.reduction.estep import EStep, mean_outer, pair_sum, weighted_scatter
from promplan.validation import FloatArray

__all__ = [
    "COV_FLOOR",
    "NOISE_FLOOR",
    "floor_cov",
    "posterior_spread",
    "update_latent_gaussian",
    "update_noise",
    "update_omega_joint",
    "update_omega_parameter",
]

#: Relative eigenvalue floor of Sigma_v and Sigma_y (times trace / n).
COV_FLOOR = 1e-10
#: Absolute eigenvalue floor of Sigma_y [DoF units^2].
NOISE_FLOOR = 1e-12


def floor_cov(cov: FloatArray, floor: float = COV_FLOOR, absolute: float = 0.0) -> FloatArray:
    """:func:`~promplan.solvers.linalg.floor_covariance`, skipping the eigendecomposition
    when a Cholesky factorisation shows that no eigenvalue is below the floor."""
    cov = 0.5 * (cov + cov.T)
    n = cov.shape[0]
    level = max(absolute, floor * float(np.trace(cov)) / n)
    try:
        np.linalg.cholesky(cov - level * np.eye(n))
    except np.linalg.LinAlgError:
        return floor_covariance(cov, floor, absolute=absolute)
    return cov


def update_latent_gaussian(stats: DemoStats, es: EStep,
                           floor: float = COV_FLOOR) -> tuple[FloatArray, FloatArray]:
    """A.8 and A.9: weighted mean and covariance of the posteriors, shapes (M,), (M, M)."""
    w = stats.weights
    total = float(w.sum())
    mean = (w @ es.post_mean) / total
    dev = es.post_mean - mean
    cov = np.tensordot(stats.group_weights, es.post_cov, axes=1)
    cov += (w[:, None] * dev).T @ dev
    return mean, floor_cov(cov / total, floor)


def _second_moments(stats: DemoStats, es: EStep) -> list[FloatArray]:
    """``S_g = sum_{j in g} d_j (Sigma_post,g + mu_j mu_j^T)`` per group."""
    out = []
    for gi, members in enumerate(stats.groups):
        wg = stats.weights[members]
        mu = es.post_mean[members]
        out.append(wg.sum() * es.post_cov[gi] + (wg[:, None] * mu).T @ mu)
    return out


def update_omega_parameter(stats: DemoStats, es: EStep,
                           gram_pinv: FloatArray | None = None) -> FloatArray:
    """A.10 corrected: the exact Omega step in parameter space, shape (d N_f, M).

    Parameters
    ----------
    gram_pinv : (N_f, N_f) array, optional
        ``K^+`` of the single group (pass it to avoid recomputing; ignored with
        several groups).
    """
    d, nf = stats.n_dofs, stats.n_basis
    m = es.post_mean.shape[1]
    b0 = (stats.weighted_C.reshape(-1, d * nf).T @ es.post_mean).reshape(d, nf, m)
    s_g = _second_moments(stats, es)
    if len(stats.groups) == 1:
        kp = np.linalg.pinv(stats.grams[0], hermitian=True) if gram_pinv is None else gram_pinv
        x = np.matmul(kp, b0).reshape(d * nf, m)
        # S^-1 through its Cholesky factor (M x M); x @ S^-1 avoids a threaded
        # many-right-hand-side triangular solve, which is slow on a busy machine.
        s_inv = cholesky(s_g[0]).solve(np.eye(m))
        return np.asarray(x @ s_inv)
    # sum_g (S_g kron K_g) vec(Omega_a) = vec(B0_a), column-major vec of (N_f, M) blocks
    big = sum(np.kron(s, k) for s, k in zip(s_g, stats.grams, strict=True))
    rhs = b0.transpose(2, 1, 0).reshape(m * nf, d)  # [m * N_f + f, a]
    sol = cholesky(np.asarray(big)).solve(rhs)
    return np.asarray(sol.reshape(m, nf, d).transpose(2, 1, 0).reshape(d * nf, m))


def posterior_spread(stats: DemoStats, es: EStep, mix: FloatArray, n_out: int) -> FloatArray:
    """``sum_g D_g sum_t (I kron g_t^T) mix Sigma_post,g mix^T (I kron g_t)``, shape (q, q).

    Parameters
    ----------
    mix : (q N_f, M) array
        Maps v to the weights of q outputs (Omega for Sigma_y; I for joint space).
    n_out : int
        q.
    """
    nf, m = stats.n_basis, mix.shape[1]
    mix3 = mix.reshape(n_out, nf, m)
    out = np.zeros((n_out, n_out))
    for gi, (k, members) in enumerate(zip(stats.grams, stats.groups, strict=True)):
        t1 = (mix @ es.post_cov[gi]).reshape(n_out, nf * m)
        t2 = np.matmul(k, mix3).reshape(n_out, nf * m)
        out += stats.weights[members].sum() * (t1 @ t2.T)
    return 0.5 * (out + out.T)


def update_omega_joint(stats: DemoStats, es: EStep, n_latent: int) -> FloatArray:
    """Joint-space Omega step (math.md, joint-space variant), shape (d, r)."""
    nf = stats.n_basis
    v = es.post_mean.reshape(-1, n_latent, nf)
    num = pair_sum(stats.weighted_C, v)  # (d, r)
    den = mean_outer(stats, v, stats.weights)
    den += posterior_spread(stats, es, np.eye(n_latent * nf), n_latent)
    return np.asarray(cholesky(den).solve(num.T).T)


def update_noise(stats: DemoStats, es: EStep, omega: FloatArray, *,
                 floor: float = COV_FLOOR, absolute: float = NOISE_FLOOR) -> FloatArray:
    """A.11 corrected: Sigma_y from the residuals to ``Omega mu_j`` plus the posterior spread."""
    d, nf = stats.n_dofs, stats.n_basis
    w = stats.weights
    mj = (es.post_mean @ omega.T).reshape(-1, d, nf)
    total = weighted_scatter(stats, mj, w) + posterior_spread(stats, es, omega, d)
    return floor_cov(total / float(w @ stats.lengths), floor, absolute)
