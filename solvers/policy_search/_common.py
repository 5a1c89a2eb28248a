"""Shared pieces of the re-weighting duals: input checks, stabilised sums, sample KL.

Every dual of this package works on *advantages* ``A_i`` shifted so that the largest
is 0 and divided by a positive scale (returns standardised), so that
``exp(A_i / eta)`` never overflows (the log-sum-exp trick of math.md, "Policy search by
re-weighting"). Samples may carry importance weights ``W_i >= 0``; the base
distribution of the sample KL is then ``q_i = W_i / sum W`` instead of ``1 / N``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.linalg import cholesky
from promplan.validation import FloatArray, as_array, check_int, check_range

__all__ = [
    "carries_one_rollout",
    "check_epsilon",
    "check_floor",
    "check_log_base",
    "check_returns",
    "check_solver_options",
    "effective_sample_size",
    "gaussian_logpdf",
    "log_normalise",
    "return_scale",
    "sample_kl",
    "softmax_from_log",
]


def check_returns(name: str, returns: Any, n: int | None = None) -> FloatArray:
    """Validate returns ``(N,)``: finite (NaN returns are an error, not a silent drop)."""
    arr = as_array(name, returns, (n,) if n is not None else (None,), copy=True)
    if arr.shape[0] < 1:
        raise InvalidInputError(name, "at least one rollout", "an empty array")
    return arr


def check_epsilon(name: str, value: Any) -> float:
    """Validate a KL bound: a finite number > 0 [nats]."""
    return check_range(name, value, 0.0, None, low_open=True)


def check_solver_options(tol: Any, max_iter: Any) -> tuple[float, int]:
    """Validate an iterative solver's tolerance (finite, > 0) and iteration cap (>= 1)."""
    return (check_range("tol", tol, 0.0, None, low_open=True),
            check_int("max_iter", max_iter, 1))


def check_floor(floor: Any) -> float:
    """Validate the relative eigenvalue floor of a covariance update: in (0, 1] (every
    update's result must be positive definite, so 0 is rejected)."""
    return check_range("floor", floor, 0.0, 1.0, low_open=True)


def check_log_base(importance_weights: Any, n: int) -> FloatArray:
    """Log of the normalised base distribution ``q_i = W_i / sum W`` ``(N,)``.

    ``None`` gives the uniform ``log(1/N)``. Zero importance weights give ``-inf``
    (the sample is ignored); at least one weight must be positive.
    """
    if importance_weights is None:
        return np.full(n, -np.log(n))
    w = as_array("importance_weights", importance_weights, (n,))
    if np.any(w < 0) or not np.any(w > 0):
        raise InvalidInputError(
            "importance_weights", "non-negative weights, at least one positive",
            f"min {w.min():.3g}, max {w.max():.3g}",
        )
    with np.errstate(divide="ignore"):
        return np.log(w / w.sum())


def return_scale(returns: FloatArray, log_base: FloatArray) -> float:
    """Scale used to standardise returns: their spread over the samples in use (> 0).

    The weights are invariant to it (eta scales with it); it only conditions the
    solver. 0.0 when every used return is equal. Computed on the returns divided by
    their largest magnitude, so it neither overflows (squares of 1e160) nor underflows.
    """
    used = returns[np.isfinite(log_base)]
    c = float(np.max(np.abs(used)))
    if c == 0.0:
        return 0.0
    u = used / c
    spread = float(np.max(u) - np.min(u))
    if spread <= 0.0:
        return 0.0
    std = float(np.std(u))
    return c * (std if std > 1e-12 * spread else spread)


def scaled_difference(values: FloatArray, ref: float, scale: float) -> FloatArray:
    """``(values - ref) / scale`` (N,), also when the difference itself overflows
    (values and ref near the float range's ends, e.g. costs of +-1e308)."""
    with np.errstate(over="ignore", invalid="ignore"):
        diff = values - ref
    if np.all(np.isfinite(diff)):
        out: FloatArray = diff / scale
        return out
    c = max(float(np.max(np.abs(values))), abs(ref))
    out = (values / c - ref / c) / (scale / c)
    return out


def log_normalise(logits: FloatArray) -> tuple[float, FloatArray]:
    """``(log sum exp(logits), softmax(logits))``, max-shifted (never overflows)."""
    m = float(np.max(logits))
    e = np.exp(logits - m)
    s0 = float(e.sum())
    return m + float(np.log(s0)), e / s0


def softmax_from_log(logits: FloatArray) -> FloatArray:
    """Normalised ``exp(logits)`` ``(N,)``, max-shifted; ``-inf`` logits give 0."""
    z = np.exp(logits - np.max(logits))
    return z / z.sum()


def sample_kl(p: FloatArray, log_base: FloatArray) -> float:
    """Sample KL ``sum_i p_i log(p_i / q_i)`` [nats] of weights ``p`` to the base ``q``."""
    mask = p > 0
    return max(0.0, float(np.sum(p[mask] * (np.log(p[mask]) - log_base[mask]))))


def carries_one_rollout(p: FloatArray) -> bool:
    """Whether normalised weights ``p`` put (to round-off) all mass on one rollout:
    ``1 - sum p_i^2 <= 1e-12``, where the unbiased weighted covariance (normaliser
    ``Z = 1 - sum p^2``) and any fitted Gaussian's covariance are undefined."""
    return 1.0 - float(p @ p) <= 1e-12


def effective_sample_size(p: FloatArray) -> float:
    """Kish's effective sample size ``1 / sum p_i^2`` of normalised weights."""
    return float(1.0 / np.sum(p * p))


def gaussian_logpdf(x: FloatArray, mean: FloatArray, cov: FloatArray) -> FloatArray:
    """log N(x_i | mean, cov) ``(N,)`` for x ``(N, M)`` through a Cholesky factor."""
    ch = cholesky(cov)
    z = ch.solve_lower((x - mean).T)
    m = x.shape[1]
    return -0.5 * (np.sum(z * z, axis=0) + m * np.log(2.0 * np.pi) + ch.logdet())


_E2_COEF = np.array([1.0 / float(np.prod(np.arange(1, k + 3))) for k in range(20)])


def _expm1_minus_x(x: FloatArray) -> FloatArray:
    """``expm1(x) - x = x^2 sum_k x^k / (k + 2)!`` for ``|x| <= 1``, to relative round-off
    (the difference ``expm1(x) - x`` itself cancels for small x)."""
    acc = np.full_like(x, _E2_COEF[-1])
    for coef in _E2_COEF[-2::-1]:
        acc = acc * x + coef
    out: FloatArray = x * x * acc
    return out


def tilted_kl(u: FloatArray, log_base: FloatArray, p: FloatArray,
              log_z: float) -> tuple[float, float]:
    """``(log sum q e^u, KL(p || q))`` for the tilted weights ``p ~ q e^u`` [nats].

    ``p`` and ``log_z`` are those of ``log_normalise(log_base + u)``. The plain
    ``KL = E_p[u] - log sum q e^u`` is a difference of O(|u|) terms and loses everything
    below ~1e-16 nats (relative 1e-8 at KL = 1e-8, 1e-4 at 1e-12). Near q (``|u - c|
    <= 1``, ``c = E_q[u]``) it is evaluated centred instead: with ``u' = u - c``,
    ``e2(x) = expm1(x) - x`` (by its series), ``S = E_q[e2(u')]`` and ``T = E_q[u' (u' +
    e2(u'))]``: ``log sum q e^u = c + log1p(S)``, ``KL = T / (1 + S) - log1p(S)``, every
    term O(KL), exact to relative round-off. (``E_q[u']`` is 0 and dropped: its float
    value is the rounding of c, O(1e-16 |u|); its first-order effects on the two terms
    cancel.) Above 1e-6 nats the plain form is used (its round-off is then below 1e-10
    relative). Unused samples have ``log_base = -inf`` (q = 0).
    """
    q = np.exp(log_base)
    plain = float(p @ np.where(q > 0, u, 0.0)) - log_z
    if plain > 1e-6:            # its ~1e-16 nats of round-off are < 1e-10 relative
        return log_z, plain
    c = float(q @ np.where(q > 0, u, 0.0))
    uc = np.where(q > 0, u - c, 0.0)
    if float(np.max(np.abs(uc))) > 1.0:
        return log_z, max(0.0, plain)
    e2 = _expm1_minus_x(uc)
    s_q = float(q @ e2)
    kl = float(q @ (uc * (uc + e2))) / (1.0 + s_q) - float(np.log1p(s_q))
    return c + float(np.log1p(s_q)), max(kl, 0.0)
