"""PI2 / PI-BB weights and the PI2-CMA covariance update.

math.md, "Policy search by re-weighting": for costs S_i (lower is better),

    d_i ~ exp(-h (S_i - min S) / (max S - min S)),     h = 10 by default,

the cost normalisation making h a scale-free temperature. PI-BB uses these weights
with the weighted-ML update of the mean (and a fixed exploration); PI2-CMA (Stulp &
Sigaud 2012) also re-estimates the covariance *around the old mean*:

    mu_new    = sum_i p_i theta_i
    Sigma_new = sum_i p_i (theta_i - mu_old)(theta_i - mu_old)^T,

(the CMA-ES "rank-mu" form: exploration that found the improvement is kept).
Equal costs give uniform weights (documented safe result).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.linalg import floor_covariance, symmetrize
from promplan.solvers.policy_search._common import (
    check_floor,
    check_returns,
    effective_sample_size,
    scaled_difference,
)
from promplan.validation import FloatArray, as_array, check_range, freeze

__all__ = ["Pi2Result", "pi2_cma_update", "pi2_weights"]


class Pi2Result(NamedTuple):
    """PI2 weights.

    Attributes
    ----------
    weights : (N,) array
        Normalised weights p_i (sum 1).
    h : float
        Temperature used.
    sample_kl : float
        ``KL(p || uniform)`` [nats] realised by the weights.
    effective_sample_size : float
    """

    weights: FloatArray
    h: float
    sample_kl: float
    effective_sample_size: float


def pi2_weights(costs: Any, h: float = 10.0) -> Pi2Result:
    """PI2 / PI-BB weights of costs ``S (N,)`` (lower is better) at temperature h > 0.

    Pass ``-returns`` for rewards. Equal costs give uniform weights. The weights
    depend only on the differences ``S_i - min S``, which are formed before any
    scaling, so a large common offset costs no precision (costs ``1e12 + [0, 1, 2, 3]``
    give the weights of ``[0, 1, 2, 3]`` to round-off), and costs up to the float max
    (+-1e308) do not overflow.
    """
    s = check_returns("costs", costs)
    h = check_range("h", h, 0.0, None, low_open=True)
    c = float(np.max(np.abs(s)))
    # subtract first, then scale: (S - min S) is exact for costs sharing a large
    # offset (dividing by max|S| first rounded it away: relative weight errors of
    # 2.4e-4 at an offset of 1e12); scaled_difference keeps it overflow-free up to
    # the float max (costs of +-1e308)
    u = scaled_difference(s, float(np.min(s)), c) if c > 0 else np.zeros_like(s)
    spread = float(np.max(u))
    logits = -h * u / spread if spread > 0 else np.zeros_like(s)
    e = np.exp(logits)
    p = e / e.sum()
    freeze(p)
    n = s.shape[0]
    kl = float(np.sum(p[p > 0] * np.log(p[p > 0] * n)))
    return Pi2Result(p, h, kl, effective_sample_size(p))


def pi2_cma_update(
    params: Any, weights: Any, old_mean: Any, *, floor: float = 1e-10,
) -> tuple[FloatArray, FloatArray]:
    """PI2-CMA update: ``(mean (M,), cov (M, M))`` from weighted rollouts.

    Parameters
    ----------
    params : (N, M) array
        Rollout parameters theta_i.
    weights : (N,) array
        Weights d_i >= 0 (e.g. ``pi2_weights(costs).weights``), normalised here.
    old_mean : (M,) array
        Mean the rollouts were sampled around (the covariance is taken around it).
    floor : float
        Relative eigenvalue floor in (0, 1] keeping the covariance positive definite.
    """
    sizes: dict[str, int] = {}
    theta = as_array("params", params, ("N", "M"), sizes=sizes)
    d = as_array("weights", weights, ("N",), sizes=sizes)
    mu0 = as_array("old_mean", old_mean, ("M",), sizes=sizes)
    floor = check_floor(floor)
    if np.any(d < 0) or not np.any(d > 0):
        raise InvalidInputError("weights", "non-negative weights, at least one positive",
                                f"min {d.min():.3g}, max {d.max():.3g}")
    p = d / d.sum()
    mean = p @ theta
    c = theta - mu0
    cov = floor_covariance(symmetrize((c * p[:, None]).T @ c), floor)
    freeze(mean, cov)
    return mean, cov
