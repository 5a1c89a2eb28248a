"""Cholesky-based linear algebra shared by the solvers.

Never invert: factor once, solve many. Covariances are kept symmetric positive
definite with an explicit, documented floor (``floor_covariance``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg as sla
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs
from scipy.linalg.lapack import dtrtrs as _trtrs

from promplan.errors import SolverError
from promplan.validation import FloatArray

__all__ = [
    "Cholesky",
    "cholesky",
    "floor_covariance",
    "gaussian_kl",
    "logdet_from_cholesky",
    "solve_normal_equations",
    "symmetrize",
]

#: Default relative eigenvalue floor for covariances: lambda_min >= FLOOR * trace / n.
COVARIANCE_FLOOR = 1e-10


class Cholesky(NamedTuple):
    """Lower Cholesky factor ``L`` of ``A + jitter I`` and the jitter that was added."""

    L: FloatArray
    jitter: float

    def solve(self, b: FloatArray) -> FloatArray:
        """Solve ``(A + jitter I) x = b`` for x (b: (n,) or (n, k))."""
        if self.L.size and b.size and b.dtype == np.float64:
            x, info = _potrs(self.L, b, lower=1)  # LAPACK directly: no wrapper overhead
            if info == 0:
                return np.asarray(x)
        return sla.cho_solve((self.L, True), b, check_finite=False)

    def solve_lower(self, b: FloatArray) -> FloatArray:
        """Solve ``L x = b`` (whitening)."""
        if self.L.size and b.size and b.dtype == np.float64:
            x, info = _trtrs(self.L, b, lower=1)  # LAPACK directly: no wrapper overhead
            if info == 0:
                return np.asarray(x)
        return sla.solve_triangular(
            self.L, b, lower=True, check_finite=False
        )

    def logdet(self) -> float:
        """log det of the factored matrix."""
        return logdet_from_cholesky(self.L)


def symmetrize(a: FloatArray) -> FloatArray:
    """Return ``(a + a^T) / 2``."""
    return 0.5 * (a + a.T)


def cholesky(a: FloatArray, *, max_tries: int = 8, base_jitter: float = 1e-12) -> Cholesky:
    """Cholesky factor of a symmetric matrix, adding the least jitter that works.

    Tries ``a`` as it is, then ``a + eps I`` with eps growing by 100x from
    ``base_jitter * mean(diag(a))``. The jitter used is returned so callers can
    report it.

    Raises
    ------
    SolverError
        If the matrix is not positive definite even after ``max_tries`` jitters.
    """
    a = symmetrize(np.asarray(a, dtype=float))
    n = a.shape[0]
    if n == 0:
        return Cholesky(np.zeros((0, 0)), 0.0)
    L, info = _potrf(a, lower=1, clean=1)  # LAPACK directly: no wrapper overhead
    if info == 0:
        return Cholesky(np.asarray(L), 0.0)
    if info < 0 or not np.isfinite(a).all():
        raise SolverError(f"Cholesky factorisation of a matrix of size {n} failed "
                          f"(LAPACK info {info}; finite: {bool(np.isfinite(a).all())})")
    scale = float(np.mean(np.abs(np.diag(a)))) or 1.0
    jitter = 0.0
    eye = np.eye(n)
    for k in range(max_tries):
        jitter = base_jitter * scale * (100.0**k)
        L, info = _potrf(a + jitter * eye, lower=1, clean=1)
        if info == 0:
            return Cholesky(np.asarray(L), jitter)
    raise SolverError(f"matrix of size {n} is not positive definite (jitter up to {jitter:.3g})")


def solve_normal_equations(gram: FloatArray, rhs: FloatArray) -> FloatArray:
    """Solve the normal equations ``G^T G x = G^T y`` given ``gram = G^T G`` (+ a ridge).

    Cholesky when ``gram`` is positive definite; otherwise (no ridge and fewer
    independent samples than unknowns) the minimum-norm least-squares solution
    ``x = G^+ y``, which is ``gram^+ rhs`` because ``rhs`` lies in the range of ``gram``
    (as ``numpy.linalg.pinv`` regression gives).

    Parameters
    ----------
    gram : (n, n) array, symmetric positive semi-definite
    rhs : (n,) or (n, k) array

    Returns
    -------
    x : (n,) or (n, k) array
    """
    chol, info = _potrf(gram, lower=1, clean=1)
    if info == 0:
        return Cholesky(np.asarray(chol), 0.0).solve(np.asarray(rhs, dtype=float))
    x, *_ = sla.lstsq(symmetrize(gram), rhs, check_finite=False)
    return np.asarray(x)


def logdet_from_cholesky(L: FloatArray) -> float:
    """log det(L L^T) from a lower Cholesky factor."""
    return float(2.0 * np.sum(np.log(np.diag(L))))


def floor_covariance(cov: FloatArray, floor: float = COVARIANCE_FLOOR, *,
                     absolute: float = 0.0) -> FloatArray:
    """Symmetrise and lift the eigenvalues of a covariance to a floor.

    The floor is ``max(absolute, floor * trace(cov) / n)``; eigenvalues below it are
    raised to it. Returns a new array.
    """
    cov = symmetrize(np.asarray(cov, dtype=float))
    n = cov.shape[0]
    if n == 0:
        return cov
    level = max(absolute, floor * float(np.trace(cov)) / n)
    if level <= 0.0:
        level = absolute if absolute > 0 else 1e-300
    vals, vecs = np.linalg.eigh(cov)
    if vals.min() >= level:
        return cov
    vals = np.maximum(vals, level)
    return symmetrize((vecs * vals) @ vecs.T)


def gaussian_kl(mu_p: FloatArray, cov_p: FloatArray, mu_q: FloatArray, cov_q: FloatArray) -> float:
    """KL(N(mu_p, cov_p) || N(mu_q, cov_q)) in nats, through Cholesky factors.

    KL = 0.5 [tr(Sq^-1 Sp) + (mq - mp)^T Sq^-1 (mq - mp) - n + log det Sq - log det Sp].
    """
    n = mu_p.shape[0]
    cq = cholesky(cov_q)
    cp = cholesky(cov_p)
    m = cq.solve_lower(mu_q - mu_p)
    a = cq.solve_lower(cp.L)
    return float(0.5 * (np.sum(a * a) + m @ m - n + cq.logdet() - cp.logdet()))
