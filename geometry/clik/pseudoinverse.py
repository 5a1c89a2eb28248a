"""Pseudoinverses for closed-loop inverse kinematics (math.md, "Closed-loop inverse kinematics").

All three inverses share the SVD ``J = U diag(sigma) V^T`` and differ in the gain applied to
each singular direction, ``J^# = V diag(g(sigma)) U^T``:

- ``"pinv"``: Moore-Penrose, ``g = 1 / sigma`` (directions with ``sigma <= rcond sigma_max``
  dropped). Unbounded near a singularity.
- ``"dls"``: damped least squares, ``g = sigma / (sigma^2 + lambda^2)``.
- ``"filtered"``: the authors' singular-value filter, ``g = 1 / sigma_hat`` with

      sigma_hat = sigma + 2 sigma_0 / (sigma^2 + nu sigma + 2)
                = (sigma^3 + nu sigma^2 + 2 sigma + 2 sigma_0) / (sigma^2 + nu sigma + 2).

  Checked (tests/geometry/test_clik.py): sigma_hat(0) = sigma_0; sigma_hat >= sigma for
  sigma >= 0 whenever the denominator is positive (nu > -2 sqrt 2); sigma_hat - sigma -> 0
  as sigma grows (no distortion away from singularities); sigma_hat > 0 so the condition
  number sigma_hat_max / sigma_hat_min stays bounded. sigma_hat is increasing (so
  sigma_0 is the smallest effective singular value) iff
  2 sigma_0 <= min over sigma >= 0 with 2 sigma + nu > 0 of (sigma^2 + nu sigma + 2)^2 /
  (2 sigma + nu), the sign condition of d sigma_hat / d sigma = 1 - 2 sigma_0 (2 sigma +
  nu) / (sigma^2 + nu sigma + 2)^2. For nu >= sqrt 2 the minimum is at sigma = 0 and the
  condition is nu sigma_0 <= 2 (true for the defaults sigma_0 = 0.005, nu = 10); for
  smaller nu it is at sigma* = (sqrt(24 - 3 nu^2) - 3 nu) / 6 (nu = 0, sigma_0 = 3:
  sigma_hat dips to 2.91 < sigma_0). The formula in math.md is correct as stated.

The *effective* singular values ``1 / g(sigma)`` define the condition number reported by
:func:`compute_pseudoinverse`: ``sigma`` (pinv) and ``sigma + lambda^2 / sigma`` (dls) both
make it blow up as ``sigma -> 0``; the filter keeps it below ``sigma_hat(sigma_max) /
min sigma_hat``.

The null-space projector is always the exact ``I - V_r V_r^T`` (``V_r``: right singular
vectors with ``sigma > rcond sigma_max``), so secondary tasks never leak into the task.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from promplan.validation import FloatArray, as_array, check_choice, check_range

__all__ = [
    "METHODS",
    "PseudoInverse",
    "compute_pseudoinverse",
    "damped_gains",
    "effective_singular_values",
    "filter_singular_values",
    "gains_and_rank",
    "inverse_condition",
]

METHODS = ("pinv", "dls", "filtered")
RCOND = 1e-12


class PseudoInverse(NamedTuple):
    """A pseudoinverse with its null-space projector.

    Attributes
    ----------
    matrix : (n, m)
        ``J^#``.
    null_projector : (n, n)
        Exact projector ``I - J^+ J`` onto the null space of ``J``.
    condition : float
        Condition number of the effective singular values ``1 / g(sigma)`` (inf when
        the inverse drops a direction or has a zero effective gain).
    sigma : (min(m, n),)
        Singular values of ``J``, descending.
    """

    matrix: FloatArray
    null_projector: FloatArray
    condition: float
    sigma: FloatArray


def filter_singular_values(sigma: FloatArray, sigma0: float = 0.005,
                           nu: float = 10.0) -> FloatArray:
    """The authors' filter ``sigma_hat = sigma + 2 sigma_0 / (sigma^2 + nu sigma + 2)``.

    Parameters
    ----------
    sigma : (k,) >= 0
        Singular values.
    sigma0 : float > 0
        Value at ``sigma = 0``, in the Jacobian's units (m/rad for a position task): the
        smallest effective singular value when the filter is increasing (module
        docstring: ``nu sigma0 <= 2`` for ``nu >= sqrt 2``, as the defaults).
    nu : float > -2 sqrt(2)
        Shape parameter (larger: the filter fades faster away from 0).
    """
    out: FloatArray = sigma + 2.0 * sigma0 / (sigma * sigma + nu * sigma + 2.0)
    return out


def damped_gains(sigma: FloatArray, damping: float) -> FloatArray:
    """Damped least-squares gains ``sigma / (sigma^2 + lambda^2)``."""
    out: FloatArray = sigma / (sigma * sigma + damping * damping)
    return out


def condition_of(effective: FloatArray) -> float:
    """max / min of effective singular values (inf if one is inf or the min is 0)."""
    lo = float(np.min(effective)) if effective.size else 0.0
    if not np.isfinite(lo) or lo <= 0.0:
        return float("inf")
    return float(np.max(effective) / lo)


def _rank(sigma: FloatArray) -> int:
    if not sigma.size:
        return 0
    return int(np.count_nonzero(sigma > RCOND * max(float(sigma[0]), 1e-300)))


def gains_and_rank(sigma: FloatArray, method: str, damping: float, sigma0: float,
                   nu: float) -> tuple[FloatArray, FloatArray, int]:
    """(gains ``g(sigma)``, effective singular values ``1 / g`` (inf where ``g = 0``), rank)."""
    k = sigma.size
    rank = _rank(sigma)
    if method == "filtered":
        effective = filter_singular_values(sigma, sigma0, nu)
        return 1.0 / effective, effective, rank
    if method == "dls":
        gains = damped_gains(sigma, damping)
        effective = np.full(k, np.inf)
        positive = gains > 0
        effective[positive] = 1.0 / gains[positive]
        return gains, effective, rank
    gains = np.zeros(k)
    gains[:rank] = 1.0 / sigma[:rank]
    effective = np.full(k, np.inf)
    effective[:rank] = sigma[:rank]
    return gains, effective, rank


def effective_singular_values(sigma: FloatArray, method: str, damping: float, sigma0: float,
                              nu: float) -> tuple[FloatArray, FloatArray]:
    """(gains ``g(sigma)``, effective singular values ``1 / g``; inf where ``g = 0``)."""
    gains, effective, _ = gains_and_rank(sigma, method, damping, sigma0, nu)
    return gains, effective


def inverse_condition(sigma: FloatArray, method: str, damping: float, sigma0: float,
                      nu: float) -> float:
    """Condition number of the effective singular values of method's inverse (inf if unbounded)."""
    return condition_of(effective_singular_values(sigma, method, damping, sigma0, nu)[1])


def pseudoinverse_from_svd(u: FloatArray, sigma: FloatArray, vt: FloatArray, method: str,
                           damping: float, sigma0: float, nu: float) -> PseudoInverse:
    """:class:`PseudoInverse` from a full SVD ``J = u diag(sigma) vt`` (no validation)."""
    k = sigma.size
    gains, effective = effective_singular_values(sigma, method, damping, sigma0, nu)
    matrix: FloatArray = (vt[:k].T * gains) @ u[:, :k].T
    v_range = vt[:_rank(sigma)]
    null: FloatArray = np.eye(vt.shape[0]) - v_range.T @ v_range
    return PseudoInverse(matrix, null, condition_of(effective), sigma)


def compute_pseudoinverse(J: FloatArray, method: str = "filtered", *, damping: float = 0.01,
                          sigma0: float = 0.005, nu: float = 10.0) -> PseudoInverse:
    """Pseudoinverse of a task Jacobian by one of :data:`METHODS`.

    Parameters
    ----------
    J : (m, n)
        Task Jacobian (m task rows, n joints).
    method : {"pinv", "dls", "filtered"}
    damping : float > 0
        lambda of damped least squares (``"dls"`` only).
    sigma0, nu : float
        Parameters of the singular-value filter (``"filtered"`` only).

    Returns
    -------
    PseudoInverse
    """
    J = as_array("J", J, (None, None))
    check_choice("method", method, METHODS)
    check_range("damping", damping, 0.0, low_open=True)
    check_range("sigma0", sigma0, 0.0, low_open=True)
    check_range("nu", nu, -2.0 * np.sqrt(2.0), low_open=True)
    u, sigma, vt = np.linalg.svd(J, full_matrices=True)
    return pseudoinverse_from_svd(u, sigma, vt, method, damping, sigma0, nu)
