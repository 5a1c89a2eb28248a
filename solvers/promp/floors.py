"""Data-relative eigenvalue floors shared by the ProMP fits (full and reduced).

Every floor of a fitted covariance is relative: to the covariance's own mean
eigenvalue, or to the data's scale, the weighted mean square per DoF

    s = sum_j d_j tr(Y_j^T Y_j) / (d sum_j d_j n_j)   [units^2],

so that fitting ``c Y`` gives the fit of ``Y`` with means times c and covariances
times c^2 (and, with a scale-free stopping rule, the same iterations). The only
absolute number is the guard ``s = 1`` for all-zero demonstrations, which keeps the
floors, and hence the model, positive definite.
"""

from __future__ import annotations

import numpy as np

from promplan.solvers.linalg import floor_covariance
from promplan.validation import FloatArray

__all__ = ["floor_cov", "weighted_mean_square"]


def weighted_mean_square(weights: FloatArray, second: FloatArray, lengths: FloatArray) -> float:
    """The data scale s [units^2] (module docstring); 1.0 when the data are all zero.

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
