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

The floors are applied in per-DoF-normalised coordinates, relative to the per-DoF
scales ``s_a = sum_j d_j (Q_j)_aa / sum_j d_j n_j`` [units_a^2]
(:func:`promplan.solvers.reduction.demos.data_scales`, 1 for all-zero data), so that
the fit is equivariant under per-DoF units (``y -> D y``: ``Omega -> (D kron I) Omega``
up to the scalar gauge below, ``Sigma_y -> D Sigma_y D``; the other DoFs' model does
not depend on one DoF's unit) and fitting ``c Y`` gives means times c and covariances
times c^2: ``Sigma_y`` has the eigenvalues of ``diag(s)^-1/2 Sigma_y diag(s)^-1/2``
lifted to ``max(noise_floor, floor * trace / d)`` (``noise_floor = 1e-8``: a noise std
of at least 1e-4 of each DoF's RMS; below that the residual scatter computed from
sufficient statistics is round-off), and ``Sigma_v`` has its eigenvalues lifted to
``max(cov_floor s_bar, cov_floor * trace / M)`` (``cov_floor = 1e-10``,
``s_bar = mean(s)``): v is in the units of ``sqrt(s_bar)`` (the PCA start sets the
gauge ``Omega = S^1/2 U / sqrt(s_bar)``, ``S = diag(s) kron I``, and every M-step
keeps it), so one DoF's unit changes v, Sigma_v and this floor by the same scalar
(``sqrt(s_bar)``, ``s_bar``), leaving the weight-space model unchanged. (A floor in
the metric of Omega would be gauge-free, but feeds back through the Omega step: an
unused latent direction's Omega column shrinks while its floored variance grows, to
singular values of 1e-12 and a failed factorisation.) The floors are inactive on data
whose noise std is above that level; when active they may lower L by round-off-sized
amounts.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from promplan.solvers.linalg import cholesky
from promplan.solvers.promp.floors import floor_cov, floor_cov_scaled
from promplan.solvers.reduction.demos import DemoStats
from promplan.solvers.reduction.estep import EStep
from promplan.validation import FloatArray

__all__ = [
    "COV_FLOOR",
    "NOISE_FLOOR",
    "PosteriorMoments",
    "floor_cov",
    "kron_trace",
    "posterior_moments",
    "update_latent_gaussian",
    "update_noise",
    "update_omega_joint",
    "update_omega_parameter",
]

#: Eigenvalue floor of Sigma_v and Sigma_y relative to their mean eigenvalue (trace / n),
#: and of Sigma_v relative to the data's mean square per DoF.
COV_FLOOR = 1e-10
#: Eigenvalue floor of Sigma_y relative to the data's mean square per DoF (noise std
#: >= 1e-4 RMS): below it the residual scatter, computed from sufficient statistics,
#: is round-off.
NOISE_FLOOR = 1e-8


def update_latent_gaussian(stats: DemoStats, es: EStep, floor: float = COV_FLOOR,
                           absolute: float = 0.0) -> tuple[FloatArray, FloatArray]:
    """A.8 and A.9: weighted mean and covariance of the posteriors, shapes (M,), (M, M).

    The covariance's eigenvalues are lifted to ``max(absolute, floor * trace / M)``.
    """
    w = stats.weights
    total = float(w.sum())
    mean = (w @ es.post_mean) / total
    dev = es.post_mean - mean
    cov = np.tensordot(stats.group_weights, es.post_cov, axes=1)
    cov += (w[:, None] * dev).T @ dev
    return mean, floor_cov(cov / total, floor, absolute)


class PosteriorMoments(NamedTuple):
    """Weighted posterior moments shared by the Omega and Sigma_y steps (one pass over demos).

    Attributes
    ----------
    b0 : (d, N_f, M) array
        ``sum_j d_j vec(C_j) mu_j^T`` (DoF-major rows).
    second : (n_groups, M, M) array
        ``S_g = sum_{j in g} d_j (Sigma_post,g + mu_j mu_j^T)``.
    """

    b0: FloatArray
    second: FloatArray


def posterior_moments(stats: DemoStats, es: EStep) -> PosteriorMoments:
    """Compute :class:`PosteriorMoments`; O(N_d d N_f M), the only per-demo work of the M-step."""
    d, nf = stats.n_dofs, stats.n_basis
    m = es.post_mean.shape[1]
    wmu = stats.weights[:, None] * es.post_mean
    b0 = (stats.C.reshape(-1, d * nf).T @ wmu).reshape(d, nf, m)
    second = np.empty((len(stats.groups), m, m))
    for gi, members in enumerate(stats.groups):
        whole = members.size == stats.n_demos
        mu = es.post_mean if whole else es.post_mean[members]
        wm = wmu if whole else wmu[members]
        second[gi] = stats.weights[members].sum() * es.post_cov[gi] + wm.T @ mu
    return PosteriorMoments(b0, second)


def update_omega_parameter(stats: DemoStats, mom: PosteriorMoments,
                           gram_pinv: FloatArray | None = None) -> FloatArray:
    """A.10 corrected: the exact Omega step in parameter space, shape (d N_f, M).

    Parameters
    ----------
    gram_pinv : (N_f, N_f) array, optional
        ``K^+`` of the single group (pass it to avoid recomputing; ignored with
        several groups).
    """
    d, nf, m = mom.b0.shape
    if len(stats.groups) == 1:
        kp = np.linalg.pinv(stats.grams[0], hermitian=True) if gram_pinv is None else gram_pinv
        x = np.matmul(kp, mom.b0).reshape(d * nf, m)
        # S^-1 through its Cholesky factor (M x M); x @ S^-1 avoids a threaded
        # many-right-hand-side triangular solve, which is slow on a busy machine.
        s_inv = cholesky(mom.second[0]).solve(np.eye(m))
        return np.asarray(x @ s_inv)
    # sum_g (S_g kron K_g) vec(Omega_a) = vec(B0_a), column-major vec of (N_f, M) blocks
    big = sum(np.kron(s, k) for s, k in zip(mom.second, stats.grams, strict=True))
    rhs = mom.b0.transpose(2, 1, 0).reshape(m * nf, d)  # [m * N_f + f, a]
    sol = cholesky(np.asarray(big)).solve(rhs)
    return np.asarray(sol.reshape(m, nf, d).transpose(2, 1, 0).reshape(d * nf, m))


def kron_trace(mix: FloatArray, second: FloatArray, gram: FloatArray, n_out: int) -> FloatArray:
    """``sum_t (I_q kron g_t^T) mix S mix^T (I_q kron g_t)`` for one phase grid, (q, q).

    Parameters
    ----------
    mix : (q N_f, M) array
        Maps v to the weights of q outputs (Omega for Sigma_y).
    second : (M, M) array
        A second moment S of v.
    gram : (N_f, N_f) array
        K = sum_t g_t g_t^T.
    """
    nf, m = gram.shape[0], mix.shape[1]
    t1 = (mix @ second).reshape(n_out, nf * m)
    t2 = np.matmul(gram, mix.reshape(n_out, nf, m)).reshape(n_out, nf * m)
    out = t1 @ t2.T
    return np.asarray(0.5 * (out + out.T))


def update_omega_joint(stats: DemoStats, mom: PosteriorMoments, n_latent: int) -> FloatArray:
    """Joint-space Omega step (math.md, joint-space variant), shape (d, r).

    ``Omega = (sum_j d_j C_j V_j^T) (sum_g sum_t Phi_t^T S_g Phi_t)^{-1}``, where
    ``C_j V_j^T = sum_f C_j[:, f] mu_j[b N_f + f]`` is read off ``b0``.
    """
    d, nf, _ = mom.b0.shape
    r = n_latent
    num = np.einsum("afbf->ab", mom.b0.reshape(d, nf, r, nf))
    den = sum(np.einsum("afbg,fg->ab", s.reshape(r, nf, r, nf), k)
              for s, k in zip(mom.second, stats.grams, strict=True))
    return np.asarray(cholesky(np.asarray(den)).solve(num.T).T)


def update_noise(stats: DemoStats, mom: PosteriorMoments, omega: FloatArray, *,
                 floor: float = COV_FLOOR, absolute: float = 0.0,
                 scales: FloatArray | None = None) -> FloatArray:
    """A.11 corrected: Sigma_y from the residuals to ``Omega mu_j`` plus the posterior spread.

    ``sum_j d_j sum_t E[(y_t - Phi_t^T Omega v)(...)^T] = sum_j d_j Q_j - X - X^T
    + sum_g sum_t Phi_t^T Omega S_g Omega^T Phi_t`` with ``X = sum_j d_j C_j M_j^T``
    (``M_j = (Omega mu_j).reshape(d, N_f)``) read off ``b0``: no per-demo work.
    Eigenvalues lifted to ``max(absolute, floor * trace / d)`` in the coordinates
    normalised by the per-DoF ``scales`` (d,) (module docstring; 1 if not given).
    """
    d, nf, m = mom.b0.shape
    cross = mom.b0.reshape(d, nf * m) @ omega.reshape(d, nf * m).T
    total = np.tensordot(stats.weights, stats.Q, axes=1) - cross - cross.T
    for s, k in zip(mom.second, stats.grams, strict=True):
        total = total + kron_trace(omega, s, k, d)
    noise = total / float(stats.weights @ stats.lengths)
    if scales is None:
        return floor_cov(noise, floor, absolute)
    return floor_cov_scaled(noise, scales, floor, absolute)
