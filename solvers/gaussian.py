"""Gaussian conditioning on linear observations (math.md, "Conditioning").

Given a prior ``x ~ N(mu, Sigma)`` and observations ``y* = H x + e``, ``e ~ N(0, Sigma*)``:

    S = H Sigma H^T + Sigma*,  K = Sigma H^T S^{-1},
    mu' = mu + K (y* - H mu),  Sigma' = Sigma - K H Sigma.

``S`` is factored by Cholesky (never inverted), and the mean gets one step of
iterative refinement (the residual of ``S a = y - H mu`` solved again with the same
factor), so that exact conditioning hits its values to round-off even when ``S`` is
ill-conditioned (many exact via-points: cond(S) ~ 1e10). With zero observation noise and a
prior whose ``H Sigma H^T`` is singular (rank-deficient prior: fewer demonstrations
than weights, or conflicting observations), the least jitter that makes ``S`` PD is
added, and the posterior residual ``y* - H mu'`` is returned so that a miss is
reported, never silent. ProMPs, reduced ProMPs (on the latent v) and contextual
ProMPs all condition through :func:`condition_gaussian`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from promplan.solvers.linalg import cholesky
from promplan.validation import FloatArray

__all__ = ["GaussianPosterior", "condition_gaussian"]

#: Relative size (of max |y|, ~2.3e-13) below which the residual of the innovation
#: system is left as it is (the refinement step is skipped).
_ROUND_OFF = 1024.0 * float(np.finfo(float).eps)


class GaussianPosterior(NamedTuple):
    """Result of :func:`condition_gaussian`.

    Attributes
    ----------
    mean : (n,) array
        Posterior mean mu'.
    cov : (n, n) array
        Posterior covariance Sigma' (symmetrised).
    residual : (m,) array
        ``y* - H mu'`` per observation row (0 up to round-off for exact conditioning
        on a prior that can explain the observations).
    jitter : float
        Jitter added to S to factor it (0.0 when S was positive definite).
    """

    mean: FloatArray
    cov: FloatArray
    residual: FloatArray
    jitter: float


def condition_gaussian(
    mean: FloatArray,
    cov: FloatArray,
    H: FloatArray,
    y: FloatArray,
    noise_cov: FloatArray,
) -> GaussianPosterior:
    """Condition ``N(mean, cov)`` on ``y = H x + e``, ``e ~ N(0, noise_cov)``.

    Parameters
    ----------
    mean : (n,) array
    cov : (n, n) array, symmetric PSD
    H : (m, n) array
    y : (m,) array
    noise_cov : (m, m) array, symmetric PSD (zeros for exact conditioning)

    Returns
    -------
    GaussianPosterior
        Arrays are new (the inputs are not modified).

    Notes
    -----
    Inputs are trusted (validated by the caller at the public boundary). Cost
    O(n^2 m + m^3).
    """
    hs = H @ cov  # (m, n) = H Sigma
    s = hs @ H.T + noise_cov
    chol = cholesky(s, max_tries=12)
    innovation = y - H @ mean
    # Whitened form: with S = L L^T and W = L^-1 H Sigma,
    # mu' = mu + W^T L^-1 (y - H mu) and Sigma' = Sigma - W^T W (numpy forms W^T W with
    # a symmetric rank-k update, so Sigma' stays exactly symmetric).
    w = chol.solve_lower(hs)
    # mu' = mu + Sigma H^T a with S a = y - H mu, and one step of iterative refinement
    # on the residual of that system (same factor, same jittered S):
    # r = y - H mu - S a = (y - H mu') - (Sigma* + jitter I) a, a += S^-1 r. With ~10+
    # exact all-DoF via-points cond(S) reaches 1e9-1e11 and the plain solve missed the
    # values by up to 8e-7; after the step the miss is round-off (<= 1e-12).
    a = chol.solve(innovation)
    new_mean = mean + hs.T @ a
    residual = y - H @ new_mean
    system = residual - noise_cov @ a
    if chol.jitter:
        system -= chol.jitter * a
    # (skipped when the system's residual is already near round-off: <= 2.3e-13 of |y|)
    if np.abs(system).max(initial=0.0) > _ROUND_OFF * np.abs(y).max(initial=0.0):
        new_mean = new_mean + hs.T @ chol.solve(system)
        residual = y - H @ new_mean
    new_cov = cov - w.T @ w
    diag = np.diagonal(new_cov)
    if diag.min(initial=0.0) < 0.0:  # round-off of an exactly observed direction
        np.fill_diagonal(new_cov, np.maximum(diag, 0.0))
    return GaussianPosterior(new_mean, new_cov, residual, chol.jitter)
