"""Context features of contextual REPS, and their unit-free whitening.

math.md, "Policy search by re-weighting": the dual constrains the weighted feature mean
``sum_i p_i phi(s_i)`` to the empirical one. Only the span of the centred feature
columns matters, so the weights must not depend on the units of the contexts or
features. This module

- builds the built-in feature maps ``[1, s]`` and ``[1, s, s_a s_b]``;
- gives the solver *work features*: every column divided by a power of two near its
  largest magnitude (exact in floating point), so no square or product of the solver
  overflows or underflows; the built-in maps are evaluated on contexts scaled so,
  because ``[1, s / c, (s_a / c_a)(s_b / c_b)]`` spans the same space as the unscaled
  features (whose quadratic part overflows for ``|s| > 1e154``);
- whitens the work features (:func:`whiten_features`), dropping every direction whose
  centred spread is not well above its round-off level.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from promplan.validation import FloatArray, as_array, check_choice

__all__ = ["Features", "WorkFeatures", "linear_features", "quadratic_features",
           "whiten_features", "work_features"]

Features = str | Callable[[FloatArray], Any]
FEATURES = ("linear", "quadratic")
ROUNDOFF = float(np.finfo(float).eps)
NOISE_RATIO = 1e3    # a direction counts if its spread exceeds this multiple of its round-off
RANK_FLOOR = 1e-10   # relative singular-value floor (exactly collinear columns)


class WorkFeatures(NamedTuple):
    """Features in reported units ``phi (N, k)`` and in work units ``phi / unit``.

    ``unit (k,)`` are powers of two (``inf`` where a reported feature overflows);
    every work column has largest magnitude in (0.5, 1] (or is zero).
    """

    phi: FloatArray
    work: FloatArray
    unit: FloatArray


def linear_features(contexts: Any) -> FloatArray:
    """``[1, s]`` features ``(N, 1 + n_s)`` of contexts ``(N, n_s)``."""
    s = as_array("contexts", contexts, (None, None))
    return np.hstack([np.ones((s.shape[0], 1)), s])


def quadratic_features(contexts: Any) -> FloatArray:
    """``[1, s, s_a s_b (a <= b)]`` features ``(N, 1 + n_s + n_s (n_s + 1) / 2)``.

    Products beyond the float range are ``inf`` (no warning).
    """
    s = as_array("contexts", contexts, (None, None))
    iu = np.triu_indices(s.shape[1])
    with np.errstate(over="ignore", under="ignore"):
        quad = (s[:, :, None] * s[:, None, :])[:, iu[0], iu[1]]
    return np.hstack([np.ones((s.shape[0], 1)), s, quad])


def power_of_two_scale(x: FloatArray) -> FloatArray:
    """Per-column power of two ``2^e >= max|x_j|`` (within a factor 2), 1 for zero columns."""
    size = np.max(np.abs(x), axis=0) if x.shape[0] else np.zeros(x.shape[1])
    exp = np.frexp(np.where(size > 0, size, 1.0))[1]
    return np.ldexp(1.0, exp)


def to_reported_units(value_work: FloatArray, unit: FloatArray) -> FloatArray:
    """``value_work * unit`` (k,), with 0 staying 0 where the unit overflowed."""
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        out = np.where(value_work == 0.0, 0.0, value_work * unit)
    return np.asarray(out, dtype=float)


def work_features(contexts: Any, features: Features, n: int) -> WorkFeatures:
    """Features of ``n`` contexts in reported and work units (see the module docstring).

    ``features``: ``"linear"``, ``"quadratic"``, ``"precomputed"`` (contexts are the
    features ``(n, k)``) or a callable ``(n, n_s) -> (n, k)`` (finite values).
    """
    if callable(features):
        s = as_array("contexts", contexts, (n, None))
        phi = as_array("features(contexts)", features(s), (n, None))
        unit = np.ones(phi.shape[1])
        work = phi
    else:
        kind = check_choice("features", features, (*FEATURES, "precomputed"))
        if kind == "precomputed":
            phi = as_array("contexts", contexts, (n, None))
            unit = np.ones(phi.shape[1])
            work = phi
        else:
            fmap = linear_features if kind == "linear" else quadratic_features
            s = as_array("contexts", contexts, (n, None))
            c = power_of_two_scale(s)
            both = fmap(np.vstack([s / c, c]))     # exact: c are powers of two
            work, unit = both[:-1], both[-1]
            with np.errstate(over="ignore", under="ignore"):
                phi = work * unit                  # = fmap(s), inf beyond the float range
    d = power_of_two_scale(work)
    with np.errstate(over="ignore", under="ignore"):
        unit = unit * d
    return WorkFeatures(phi, work / d, unit)


def whiten_features(phi: FloatArray, log_base: FloatArray
                    ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Centred, q-orthonormal features Z (N, k') and the map ``theta = T theta_z`` (k, k').

    ``phi (N, k)`` work features (column magnitudes <= 1, see :func:`work_features`),
    ``log_base (N,)`` finite log q. Returns ``(Z, T, phi_bar)``.

    Unit free (the span of ``[1, a + b s]`` does not depend on a, b). A column's
    round-off level is ``eps max|phi_j|`` (before centring), so relative to its centred
    q-spread ``sd_j`` it is ``rho_j = eps max|phi_j| / sd_j``. A column with
    ``rho_j >= 1 / NOISE_RATIO`` does not vary (the constant feature, a constant
    context) and is dropped; the others are standardised and whitened by an SVD, whose
    direction ``v`` (singular value ``sv``) is kept only if ``sv > NOISE_RATIO
    sum_j |v_j| rho_j`` (its spread well above the round-off it carries, e.g. the
    products ``s_a s_b`` of contexts ``5 + 1e-7 s`` after the linear part: a few ulp)
    and ``sv > RANK_FLOOR sv_max``.
    """
    q = np.exp(log_base)
    phi_bar = q @ phi
    c = phi - phi_bar
    spread = np.sqrt(q @ (c * c))
    size = np.max(np.abs(phi), axis=0) if phi.shape[0] else np.zeros(phi.shape[1])
    varies = spread > NOISE_RATIO * ROUNDOFF * size
    t = np.zeros((phi.shape[1], 0))
    if np.any(varies):
        rho = ROUNDOFF * size[varies] / spread[varies]
        cs = c[:, varies] / spread[varies]
        _, sv, vt = np.linalg.svd(cs * np.sqrt(q)[:, None], full_matrices=False)
        keep = (sv > RANK_FLOOR * float(sv[0])) & (sv > NOISE_RATIO * (np.abs(vt) @ rho))
        t = np.zeros((phi.shape[1], int(keep.sum())))
        t[varies] = (vt[keep].T / sv[keep]) / spread[varies][:, None]
    return c @ t, t, phi_bar
