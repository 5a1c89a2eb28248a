"""Data-relative eigenvalue floors shared by the ProMP fits (full and reduced).

Every floor of a fitted covariance is relative, and applied per DoF: to the
covariance's own mean eigenvalue in per-DoF-normalised coordinates, or to the data's
per-DoF scale ``s_a`` [units_a^2] (:func:`dof_scales`), so that the fits are
equivariant under per-DoF units: fitting ``Y D`` (``D = diag(k_a)``, DoF a re-expressed
in a unit k_a times smaller) gives the fit of ``Y`` with weights ``(D kron I) w``,
weight covariance ``(D kron I) Sigma (D kron I)`` and ``Sigma_y -> D Sigma_y D``; the
model of the other DoFs does not depend on DoF a's unit (a single scale averaged
over the DoFs let the large-unit DoF set the floors of all of them). A covariance C
over d N_f DoF-major weights is floored as ``S^1/2 floor(S^-1/2 C S^-1/2) S^1/2`` with
``S = diag(s) kron I_{N_f}`` (:func:`floor_cov_scaled`); Sigma_y likewise with
``S = diag(s)``. A DoF of round-off values (scale below 1e-20 of the largest) and a
zero DoF take the mean scale of the other DoFs; the only absolute number is the guard
``s = 1`` for all-zero data, which keeps the floors, and hence the model, positive
definite.
"""

from __future__ import annotations

import numpy as np

from promplan.solvers.linalg import floor_covariance, symmetrize
from promplan.validation import FloatArray

__all__ = ["DOF_SCALE_RANGE", "ROUNDOFF_VARIANCE", "dof_scales", "floor_cov", "floor_cov_scaled",
           "weighted_mean_square"]

#: A variance at most this fraction of the mean square (a relative std of 1e-12,
#: ~5000 eps) is round-off of the centring (used for context dimensions).
ROUNDOFF_VARIANCE = 1e-24
#: A DoF whose scale is at most this fraction of the largest DoF's (a relative std of
#: 1e-10, far beyond unit ratios: rad vs microrad is 1e6) carries round-off, not a
#: signal (a joint that IK leaves at +-6e-17): it gets the mean scale of the others.
DOF_SCALE_RANGE = 1e-20


def weighted_mean_square(weights: FloatArray, second: FloatArray, lengths: FloatArray) -> float:
    """The data's mean square averaged over DoFs [units^2]; 1.0 when the data are all zero.

    Parameters
    ----------
    weights : (N,) array
        d_j >= 0 with a positive sum.
    second : (N, d, d) array
        ``Y_j^T Y_j``.
    lengths : (N,) array
        n_j.
    """
    ms = float(weights @ np.trace(second, axis1=1, axis2=2))
    ms /= second.shape[1] * float(weights @ lengths)
    return ms if ms > 0.0 else 1.0


def dof_scales(weights: FloatArray, second: FloatArray, lengths: FloatArray,
               offset: FloatArray | None = None) -> FloatArray:
    """Per-DoF data scales ``s_a`` [units_a^2], the reference of every floor, shape (d,).

    ``s_a = sum_j d_j (Y_j^T Y_j)_aa / sum_j d_j n_j``: with ``second`` the statistics
    of data centred by ``offset`` (the per-DoF weighted mean m, shape (d,)), DoF a's
    weighted variance, so an offset changes no floor; when no DoF varies at all
    (constant demos) the mean square ``m_a^2``; without ``offset``, the mean square of
    the data as given. A DoF whose scale is at most
    ``DOF_SCALE_RANGE`` times the largest (a constant or zero DoF, or one of round-off
    values: with its own tiny scale, its spurious correlations with the other DoFs would
    give conditioning gains of 1e16) gets the mean scale of the other DoFs; all-zero data
    get 1.0 (the only absolute guard). Within that range (DoF stds within a factor
    1e10), scaling DoF a by k scales s_a by k^2 and leaves the other entries.

    Parameters
    ----------
    weights : (N,) array
        d_j >= 0 with a positive sum.
    second : (N, d, d) array
        ``Y_j^T Y_j`` (of the centred data when ``offset`` is given).
    lengths : (N,) array
        n_j.
    offset : (d,) array, optional
        The per-DoF mean the data were centred by.
    """
    diag = np.diagonal(second, axis1=1, axis2=2)  # (N, d)
    s = np.asarray(weights @ diag, dtype=float) / float(weights @ lengths)
    if offset is not None and float(s.max(initial=0.0)) <= 0.0:
        # no spread at all (constant demos): the mean square
        s = s + np.asarray(offset, dtype=float) ** 2
    top = float(s.max(initial=0.0))
    if top <= 0.0:
        return np.ones_like(s)
    small = s <= DOF_SCALE_RANGE * top
    out: FloatArray = np.where(small, float(np.mean(s[~small])), s)
    return out


def floor_cov(cov: FloatArray, floor: float, absolute: float = 0.0) -> FloatArray:
    """:func:`~promplan.solvers.linalg.floor_covariance` (eigenvalues lifted to
    ``max(absolute, floor * trace / n)``), skipping the eigendecomposition when a
    Cholesky factorisation shows that no eigenvalue is below the level."""
    cov = 0.5 * (cov + cov.T)
    n = cov.shape[0]
    level = max(absolute, floor * float(np.trace(cov)) / n)
    try:
        np.linalg.cholesky(cov - level * np.eye(n))
    except np.linalg.LinAlgError:
        return floor_covariance(cov, floor, absolute=absolute)
    return cov


def floor_cov_scaled(cov: FloatArray, scale: FloatArray, floor: float,
                     absolute: float = 0.0) -> FloatArray:
    """Floor ``cov`` in the coordinates normalised by ``scale`` (module docstring).

    ``S^1/2 floor_cov(S^-1/2 cov S^-1/2, floor, absolute) S^1/2`` with ``S = diag(scale)``:
    the eigenvalues of the normalised covariance are lifted to
    ``max(absolute, floor * trace / n)`` (both dimensionless). Returns ``cov``
    symmetrised when no eigenvalue is below the level.

    Parameters
    ----------
    cov : (n, n) array
    scale : (n,) array
        Positive per-coordinate scales [units^2] (``repeat(s, N_f)`` for weights).
    """
    outer = np.outer(np.sqrt(scale), np.sqrt(scale))
    normed = symmetrize(cov / outer)
    n = normed.shape[0]
    level = max(absolute, floor * float(np.trace(normed)) / n)
    try:
        np.linalg.cholesky(normed - level * np.eye(n))
    except np.linalg.LinAlgError:
        out: FloatArray = symmetrize(floor_covariance(normed, floor, absolute=absolute) * outer)
        return out
    return symmetrize(cov)
