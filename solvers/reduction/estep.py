"""Information-form E-step and weighted marginal log-likelihood (math.md, ProMPs DR).

Model: ``Y^j = Psi_j (Omega v + o) + eps``, ``v ~ N(mu_v, Sigma_v)``,
``eps ~ N(0, I_{n_j} kron Sigma_y)``, with A_j = Psi_j Omega, R_j = I kron Sigma_y.

With ``Sigma_v = L L^T`` (Cholesky, no inverse of Sigma_v needed, so a singular
Sigma_v is fine) and ``H_j = A_j^T R_j^{-1} A_j = Omega^T (Sigma_y^{-1} kron K_j) Omega``:

    F_j = I + L^T H_j L                       (M x M, >= I)
    b_j = A_j^T R_j^{-1} (Y^j - Psi_j m_w) = Omega^T vec(Sigma_y^{-1} (C_j - M_w K_j))
    Sigma_post,j = L F_j^{-1} L^T,  mu_j = mu_v + L F_j^{-1} L^T b_j

which is ``(Sigma_v^{-1} + H_j)^{-1}`` and ``Sigma_post (Sigma_v^{-1} mu_v + A^T R^{-1} Y)``
of math.md written without ``Sigma_v^{-1}``. The marginal log-likelihood uses the
Woodbury identity and the matrix determinant lemma:

    log N(Y^j | A mu_v, A Sigma_v A^T + R)
      = -1/2 [ n_j (d log 2 pi + log|Sigma_y|) + log|F_j|
               + tr(Sigma_y^{-1} E_j) - c_j^T F_j^{-1} c_j ],   c_j = L^T b_j,

with ``E_j = sum_t e_t e_t^T = Q_j - C_j M_w^T - M_w C_j^T + M_w K_j M_w^T`` the
scatter of the residual to the mean weights ``m_w = Omega mu_v + o``
(``M_w = m_w.reshape(d, N_f)``). No (d n_j x d n_j) matrix is ever formed.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg as sla
from scipy.linalg.lapack import dtrtrs as _trtrs

from promplan.solvers.linalg import cholesky
from promplan.solvers.reduction.demos import DemoStats
from promplan.validation import FloatArray

__all__ = ["EStep", "LatentModel", "e_step", "mean_outer", "weighted_scatter"]

LOG_2PI = float(np.log(2.0 * np.pi))


class LatentModel(NamedTuple):
    """Parameters theta = (Omega, mu_v, Sigma_v, Sigma_y) (+ optional offset o).

    Attributes
    ----------
    omega : (d N_f, M) array
    mean : (M,) array
    cov : (M, M) array
    noise_cov : (d, d) array
    offset : (d N_f,) array or None
    """

    omega: FloatArray
    mean: FloatArray
    cov: FloatArray
    noise_cov: FloatArray
    offset: FloatArray | None = None


class EStep(NamedTuple):
    """Posteriors p(v | Y^j) and the per-demo marginal log-likelihoods.

    Attributes
    ----------
    post_mean : (N_d, M) array
        mu_j.
    post_cov : (n_groups, M, M) array
        Sigma_post of every group (shared by demos on the same phase grid).
    loglik : (N_d,) array
        log N(Y^j | A_j mu_v, A_j Sigma_v A_j^T + R_j) [nats].
    """

    post_mean: FloatArray
    post_cov: FloatArray
    loglik: FloatArray

    def weighted_loglik(self, weights: FloatArray) -> float:
        """L = sum_j d_j log p(Y^j) [nats]."""
        return float(weights @ self.loglik)


def _kron_gram(omega3: FloatArray, omega_s: FloatArray, gram: FloatArray) -> FloatArray:
    """``Omega^T (Sy^-1 kron K) Omega`` from ``omega_s = (Sy^-1 kron I) Omega``, (M, M)."""
    d, nf, m = omega3.shape
    return omega_s.T @ np.matmul(gram, omega3).reshape(d * nf, m)


def pair_sum(x: FloatArray, y: FloatArray) -> FloatArray:
    """``sum_j x_j y_j^T`` for stacks x (n, p, f), y (n, q, f): shape (p, q)."""
    n, p, f = x.shape
    return x.transpose(1, 0, 2).reshape(p, n * f) @ y.transpose(1, 0, 2).reshape(-1, n * f).T


def mean_outer(stats: DemoStats, mw: FloatArray, weights: FloatArray) -> FloatArray:
    """``sum_j d_j M_j K_j M_j^T`` for weight matrices ``mw`` (N_d, q, N_f), shape (q, q)."""
    q = mw.shape[1]
    out = np.zeros((q, q))
    for k, members in zip(stats.grams, stats.groups, strict=True):
        mk = mw[members]
        out += pair_sum(weights[members, None, None] * mk, mk @ k)
    return 0.5 * (out + out.T)


def weighted_scatter(stats: DemoStats, mw: FloatArray, weights: FloatArray) -> FloatArray:
    """``sum_j d_j E_j`` with ``E_j = sum_t (y_t - M_j g_t)(y_t - M_j g_t)^T``.

    Parameters
    ----------
    mw : (N_d, d, N_f) array
        Weight matrices M_j.
    weights : (N_d,) array

    Returns
    -------
    (d, d) array
    """
    c_stat, q_stat = stats.C, stats.Q
    if stats.ref is not None and stats.C_ref is not None and stats.Q_ref is not None:
        # around W_ref (as in e_step): the residual scatter without the cancellation
        # of the uncentred Q_j (~1e-10 of it for near-noise-free data)
        mw = mw - stats.ref
        c_stat, q_stat = stats.C_ref, stats.Q_ref
    cm = pair_sum(weights[:, None, None] * c_stat, mw)
    out = np.tensordot(weights, q_stat, axes=1) - cm - cm.T + mean_outer(stats, mw, weights)
    return 0.5 * (out + out.T)


def _whitened_solve(lower: FloatArray, rhs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``z = L^-1 rhs`` and ``F^-1 rhs = L^-T z`` for ``F = L L^T`` (``lower`` holds L in
    its lower triangle), by LAPACK's trtrs directly (scipy's wrapper costs more than the
    solves at these sizes); solve_triangular when it reports a problem."""
    z, info = _trtrs(lower, rhs, lower=1)
    if info == 0:
        x, info = _trtrs(lower, z, lower=1, trans=1)
        if info == 0:
            return np.asarray(z), np.asarray(x)
    z = sla.solve_triangular(lower, rhs, lower=True, check_finite=False)
    return z, sla.solve_triangular(lower, z, lower=True, trans="T", check_finite=False)


def e_step(stats: DemoStats, model: LatentModel) -> EStep:
    """Posterior of v for every demo and the marginal log-likelihoods (module docstring).

    Cost per call: O(n_groups (d N_f)^2 M + N_d (d^2 N_f + d N_f M + M^2)),
    independent of the number of steps.
    """
    d, nf = stats.n_dofs, stats.n_basis
    n_d = stats.n_demos
    omega = model.omega
    m = omega.shape[1]
    sy = cholesky(model.noise_cov)
    sy_inv = sy.solve(np.eye(d))
    sy_logdet = sy.logdet()
    lv = cholesky(model.cov).L
    mean_w = omega @ model.mean
    if model.offset is not None:
        mean_w = mean_w + model.offset
    mw = mean_w.reshape(d, nf)
    omega3 = omega.reshape(d, nf, m)
    # quadratic forms around the reference W_ref when the statistics carry it (they are
    # the same, with C_j - M_w K = C_ref,j - (M_w - W_ref) K and Q_j - 2 C_j M_w^T +
    # M_w K M_w^T = Q_ref,j - 2 C_ref,j D^T + D K D^T, D = M_w - W_ref), without the
    # cancellation of the uncentred Q_j
    c_stat, q_stat = stats.C, stats.Q
    if stats.ref is not None and stats.C_ref is not None and stats.Q_ref is not None:
        mw = mw - stats.ref
        mean_w = mw.reshape(-1)
        c_stat, q_stat = stats.C_ref, stats.Q_ref

    post_mean = np.empty((n_d, m))
    post_cov = np.empty((len(stats.groups), m, m))
    loglik = np.empty(n_d)
    c_flat = c_stat.reshape(n_d, d * nf)
    sy_mw = sy_inv @ mw
    tr_q = q_stat.reshape(n_d, d * d) @ sy_inv.reshape(-1)  # tr(Sy^-1 Q_j)
    tr_c = c_flat @ sy_mw.reshape(-1)  # tr(Sy^-1 C_j M_w^T)
    eye = np.eye(m)
    omega_s = (sy_inv @ omega3.reshape(d, nf * m)).reshape(d * nf, m)  # (Sy^-1 kron I) Omega
    for gi, (k, members) in enumerate(zip(stats.grams, stats.groups, strict=True)):
        h = _kron_gram(omega3, omega_s, k)
        f = eye + lv.T @ h @ lv
        cf = sla.cho_factor(0.5 * (f + f.T), lower=True, check_finite=False)
        logdet_f = 2.0 * float(np.sum(np.log(np.diag(cf[0]))))
        sy_mwk = (sy_mw @ k).reshape(-1)
        # b_j = Omega^T vec(Sy^-1 (C_j - M_w K)) = vec(C_j)^T (Sy^-1 kron I) Omega - ...
        rows = c_flat if members.size == n_d else c_flat[members]
        b = rows @ omega_s - sy_mwk @ omega
        c = b @ lv
        # c^T F^-1 c as |L_F^-1 c|^2 (a sum of squares: its round-off grows with
        # sqrt(cond F), not cond F as c . (F^-1 c) did: on near-noise-free data, Sigma_y
        # 5e-9 against Sigma_v 0.2, that was 3e-9 of L and made EM steps look like drops)
        z, u = _whitened_solve(cf[0], c.T)
        u = u.T
        post_mean[members] = model.mean + u @ lv.T
        lf = sla.cho_solve(cf, lv.T, check_finite=False)  # F^-1 L^T
        pc = lv @ lf
        post_cov[gi] = 0.5 * (pc + pc.T)
        whole = members.size == n_d
        tr_e = (tr_q - 2.0 * tr_c if whole else tr_q[members] - 2.0 * tr_c[members]) + float(
            sy_mwk @ mean_w)
        n_j = stats.lengths if whole else stats.lengths[members]
        loglik[members] = -0.5 * (
            n_j * (d * LOG_2PI + sy_logdet) + logdet_f + tr_e - np.sum(z * z, axis=0)
        )
    return EStep(post_mean, post_cov, loglik)
