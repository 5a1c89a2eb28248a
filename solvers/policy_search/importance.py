"""Importance-weighted reuse of past rollouts.

Rollouts drawn from earlier search distributions q_1..q_K are reused for the current
one q by importance weights (math.md: multiply the REPS weights by W_i and use
N = sum W). The weights use the *mixture* of the sampling distributions as proposal
(multiple importance sampling, balance heuristic), which has lower variance than the
per-batch ratio:

    W_i = q(theta_i) / sum_k (n_k / N) q_k(theta_i),

computed in log space, then optionally truncated at ``mean(W) sqrt(N)`` (Ionides 2008)
to bound the variance. :class:`RolloutBuffer` is an immutable buffer of the last K
batches with their sampling distributions.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.policy_search._common import check_returns, gaussian_logpdf
from promplan.validation import FloatArray, as_array, check_int, freeze

__all__ = ["ImportanceWeights", "RolloutBatch", "RolloutBuffer", "mixture_importance_weights"]


class ImportanceWeights(NamedTuple):
    """Importance weights of pooled rollouts for a target distribution.

    Attributes
    ----------
    weights : (N,) array
        W_i >= 0, scaled to mean 1.
    effective_sample_size : float
        ``(sum W)^2 / sum W^2``.
    truncated : int
        Number of weights clipped by the truncation.
    """

    weights: FloatArray
    effective_sample_size: float
    truncated: int


class RolloutBatch(NamedTuple):
    """One batch: parameters ``(n, M)``, returns ``(n,)``, sampling ``mean (M,)``, ``cov``."""

    params: FloatArray
    returns: FloatArray
    mean: FloatArray
    cov: FloatArray


def mixture_importance_weights(
    params: Any, log_target: Any, log_proposals: Any, counts: Any, *, truncate: bool = True,
) -> ImportanceWeights:
    """Balance-heuristic importance weights.

    Parameters
    ----------
    params : (N, M) array
        Only its row count is used (kept for shape checks).
    log_target : (N,) array
        log q(theta_i) under the target.
    log_proposals : (K, N) array
        log q_k(theta_i) under each sampling distribution.
    counts : (K,) array
        n_k rollouts drawn from each q_k (sum N).
    truncate : bool
        Clip at ``mean(W) sqrt(N)``.
    """
    theta = as_array("params", params, (None, None))
    n = theta.shape[0]
    lt = as_array("log_target", log_target, (n,))
    lp = as_array("log_proposals", log_proposals, (None, n))
    nk = as_array("counts", counts, (lp.shape[0],))
    if np.any(nk < 0) or abs(float(nk.sum()) - n) > 0.5:
        raise InvalidInputError("counts", f"non-negative counts summing to {n}",
                                f"sum {float(nk.sum())}")
    with np.errstate(divide="ignore"):
        log_mix = lp + np.log(nk / n)[:, None]
    m = np.max(log_mix, axis=0)
    log_mix = m + np.log(np.sum(np.exp(log_mix - m), axis=0))
    log_w = lt - log_mix
    w = np.exp(log_w - np.max(log_w))
    w *= n / w.sum()
    clipped = 0
    if truncate:
        cap = float(np.mean(w)) * np.sqrt(n)
        clipped = int(np.sum(w > cap))
        w = np.minimum(w, cap)
        w *= n / w.sum()
    freeze(w)
    return ImportanceWeights(w, float(w.sum() ** 2 / np.sum(w * w)), clipped)


class RolloutBuffer(NamedTuple):
    """Immutable buffer of the last ``capacity`` rollout batches.

    ``buffer = buffer.add(params, returns, mean, cov)`` returns a new buffer.
    """

    capacity: int = 3
    batches: tuple[RolloutBatch, ...] = ()

    def add(self, params: Any, returns: Any, mean: Any, cov: Any) -> RolloutBuffer:
        """New buffer with this batch appended (the oldest dropped beyond capacity)."""
        check_int("capacity", self.capacity, 1)
        sizes: dict[str, int] = {}
        theta = as_array("params", params, ("n", "M"), sizes=sizes, copy=True)
        r = check_returns("returns", returns, theta.shape[0])
        mu = as_array("mean", mean, ("M",), sizes=sizes, copy=True)
        sig = as_array("cov", cov, ("M", "M"), sizes=sizes, copy=True)
        freeze(theta, r, mu, sig)
        batches = (*self.batches, RolloutBatch(theta, r, mu, sig))[-self.capacity:]
        return RolloutBuffer(self.capacity, batches)

    @property
    def params(self) -> FloatArray:
        """All parameters ``(N, M)``, oldest batch first."""
        return np.vstack([b.params for b in self.batches])

    @property
    def returns(self) -> FloatArray:
        """All returns ``(N,)``."""
        return np.concatenate([b.returns for b in self.batches])

    def importance_weights(self, mean: Any, cov: Any, *, truncate: bool = True
                           ) -> ImportanceWeights:
        """Balance-heuristic weights of all buffered rollouts for ``N(mean, cov)``."""
        if not self.batches:
            raise InvalidInputError("buffer", "at least one batch", "an empty buffer")
        theta = self.params
        m = theta.shape[1]
        mu = as_array("mean", mean, (m,))
        sig = as_array("cov", cov, (m, m))
        lp = np.stack([gaussian_logpdf(theta, b.mean, b.cov) for b in self.batches])
        counts = np.array([b.params.shape[0] for b in self.batches], dtype=float)
        return mixture_importance_weights(theta, gaussian_logpdf(theta, mu, sig), lp, counts,
                                          truncate=truncate)
