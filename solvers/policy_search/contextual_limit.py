"""Contextual REPS near eta = 0: the linear-programming limit and a nested root-finder.

The primal of contextual REPS (math.md, "Policy search by re-weighting") over the used
samples, in standardised returns ``r (N,)`` and centred, whitened features ``Z (N, k)``
(``sum_i q_i z_i = 0``, see ``contextual_features.whiten_features``) is

    max_p  sum_i p_i r_i   s.t.  KL(p || q) <= epsilon,  sum_i p_i z_i = 0,  p in the simplex.

As eta -> 0 its dual ``g(eta, theta)`` tends to ``max_i (r_i - theta^T z_i)``, the dual
of the linear program (LP) without the KL constraint. Let F be the LP's optimal face and
``kappa = min_{p in F} KL(p || q)``. Then

- ``kappa <= epsilon``: the KL bound is inactive (eta* = 0) and every p in F with
  ``KL <= epsilon`` is optimal. :func:`greedy_limit` returns the one of least KL, which
  is the limit of the REPS weights as eta -> 0+ (entropic regularisation of an LP
  converges to its minimum-KL optimum; Cominetti & San Martin 1994) and, without
  features, the episodic "greedy" answer (uniform over the best rollouts);
- ``kappa > epsilon``: eta* > 0 and ``KL(p(eta) || q) = epsilon`` has a root; since
  ``h(eta) = min_theta g(eta, theta)`` is convex with ``h' = epsilon - KL``,
  ``KL(p(eta))`` falls monotonically from kappa (eta -> 0) to 0, and
  :func:`solve_nested` finds the root by Brent's method in ``log eta`` with an inner
  Newton solve for theta (slower than the joint Newton of ``contextual_reps``, used
  when that one ends near eta = 0).

F is found from one LP solve (HiGHS): with a dual optimum ``(v, theta)`` every index of
zero reduced cost ``v + theta^T z_i - r_i`` may carry weight, and every p >= 0 on those
indices meeting the feature constraint is LP-optimal (complementary slackness), so the
minimum-KL point of F is the I-projection of q onto ``{p on that set, sum p z = 0}``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from scipy.optimize import brentq, linprog

from promplan.errors import ConvergenceError, SolverError
from promplan.solvers.policy_search._common import log_normalise, sample_kl
from promplan.validation import FloatArray

__all__ = ["GreedyLimit", "greedy_limit", "mix_to_bound", "solve_nested"]

FACE_TOL = 1e-9        # reduced cost [standardised return] counted as zero
X_FLOOR = 1e-12        # smallest standardised temperature solve_nested resolves
ROUNDOFF = 1e3 * float(np.finfo(float).eps)   # relative round-off of a computed sum


class GreedyLimit(NamedTuple):
    """The eta -> 0 limit: weights ``p (N,)``, LP dual ``theta (k,)``, LP value, KL."""

    weights: FloatArray
    theta: FloatArray
    value: float
    kl: float
    feature_error: float


def _newton_logsumexp(w: FloatArray, lq: FloatArray, lam: FloatArray, tol: float,
                      max_iter: int, rcond: float) -> tuple[FloatArray, FloatArray, float]:
    """Minimise the convex ``f(lam) = log sum exp(lq + w lam)`` by damped Newton.

    ``w (n, k)``, ``lq (n,)``, start ``lam (k,)``. Gradient ``p^T w``, Hessian
    ``Cov_p(w)`` (p the softmax). Returns ``(lam, p, max|p^T w|)`` at the first point with
    gradient <= tol, after ``max_iter`` steps, or when no step is accepted.

    Near the solution the decrease a step promises (the Newton decrement
    ``-grad^T step``) falls below the round-off of ``f`` and the Armijo test can no
    longer measure it: a step is then accepted when it reduces the gradient (the
    feature residual, computed without cancellation against ``f``), so Newton's
    quadratic convergence carries the residual to ``tol``.
    """
    f, p = log_normalise(lq + w @ lam)
    grad = p @ w
    gmax = float(np.max(np.abs(grad), initial=0.0))
    for _ in range(max_iter):
        if gmax <= tol:
            break
        cen = w - grad
        hess = (cen * p[:, None]).T @ cen
        step = -np.linalg.lstsq(hess, grad, rcond=rcond)[0]
        if not grad @ step < 0:
            step = -grad
        unmeasurable = -float(grad @ step) <= ROUNDOFF * max(1.0, abs(f))
        t = 1.0
        while True:
            f_new, p_new = log_normalise(lq + w @ (lam + t * step))
            grad_new = p_new @ w
            g_new = float(np.max(np.abs(grad_new), initial=0.0))
            if f_new <= f + 1e-4 * t * float(grad @ step) or (unmeasurable and g_new < gmax):
                break
            if t < 1e-12:
                return lam, p, gmax
            t *= 0.5
        lam, f, p, grad, gmax = lam + t * step, f_new, p_new, grad_new, g_new
    return lam, p, gmax


def _i_projection(w: FloatArray, lq: FloatArray, tol: float, max_iter: int
                  ) -> FloatArray | None:
    """``argmin KL(p || q)`` s.t. ``sum p w = 0`` by Newton on ``log sum q exp(w lam)``.

    ``w (n, k)``, ``lq (n,)`` unnormalised log q. None if it does not converge (0 on the
    boundary of the hull of w: the minimiser escapes to infinity); a residual at most
    ``sqrt(tol)`` is accepted when no step reduces it further (as ``contextual_reps``).
    """
    _, p, gmax = _newton_logsumexp(w, lq, np.zeros(w.shape[1]), tol, max_iter, 1e-12)
    return p if gmax <= np.sqrt(tol) else None


def _polish_vertex(x: FloatArray, z: FloatArray) -> FloatArray:
    """The LP vertex re-solved on its support: ``sum p z = 0``, ``sum p = 1`` to round-off."""
    sup = x > 0
    a = np.vstack([z[sup].T, np.ones((1, int(sup.sum())))])
    b = np.r_[np.zeros(z.shape[1]), 1.0]
    p = np.zeros_like(x)
    p[sup] = np.maximum(np.linalg.lstsq(a, b, rcond=None)[0], 0.0)
    return p / p.sum()


def greedy_limit(r: FloatArray, z: FloatArray, lb: FloatArray, tol: float,
                 max_iter: int) -> GreedyLimit:
    """Minimum-KL optimum of the LP ``max p.r, p >= 0, sum p = 1, Z^T p = 0``.

    Parameters
    ----------
    r : (N,) array
        Standardised returns of the used samples.
    z : (N, k) array
        Centred, whitened features (``q @ z = 0``).
    lb : (N,) array
        log q (finite).
    tol, max_iter
        Of the I-projection (feature residual in whitened units).

    HiGHS reporting the LP (feasible by construction) infeasible or failing is a
    numerical symptom: the last, worst-conditioned feature directions are dropped one
    at a time until it solves (``theta`` is 0 on them, ``feature_error`` measured on
    all of them).
    """
    n, k = z.shape
    res = _feature_lp(r, z)
    while res.status != 0 and k > 0:
        # always feasible (p = q) and bounded (simplex): a failure is numerical, caused
        # by the worst-conditioned feature directions (whiten_features orders them last)
        k -= 1
        res = _feature_lp(r, z[:, :k])
    if res.status != 0:
        raise SolverError(f"contextual REPS: the eta -> 0 linear program failed: "
                          f"{res.message}")
    theta_full = np.zeros(z.shape[1])
    z_all, z = z, z[:, :k]
    y = np.asarray(res.eqlin.marginals, dtype=float)
    theta, v = -y[:k], -float(y[k])
    face = v + z @ theta - r <= FACE_TOL
    candidates = [_polish_vertex(np.maximum(np.asarray(res.x, dtype=float), 0.0), z)]
    p_face = _i_projection(z[face], lb[face], tol, max_iter)
    if p_face is not None:
        p = np.zeros(n)
        p[face] = p_face
        candidates.append(p)
    best = min(candidates, key=lambda c: sample_kl(c, lb))
    theta_full[:k] = theta
    return GreedyLimit(best, theta_full, float(best @ r), sample_kl(best, lb),
                       float(np.max(np.abs(best @ z_all), initial=0.0)))


def _feature_lp(r: FloatArray, z: FloatArray) -> Any:
    """HiGHS on ``max p.r, p >= 0, sum p = 1, Z^T p = 0`` (scipy's OptimizeResult)."""
    n, k = z.shape
    return linprog(-r, A_eq=np.vstack([z.T, np.ones((1, n))]), b_eq=np.r_[np.zeros(k), 1.0],
                   bounds=(0, None), method="highs")


def _inner_theta(x: float, th: FloatArray, r: FloatArray, z: FloatArray, lb: FloatArray,
                 tol: float, max_iter: int) -> tuple[FloatArray, FloatArray]:
    """``argmin_theta x log sum q exp((r - Z theta) / x)`` (strictly convex) by Newton.

    In ``lam = -theta / x`` this is :func:`_newton_logsumexp` on ``lq = lb + r / x``,
    ``w = Z`` (the same iterates: Newton's method is affine invariant).
    """
    lam, p, gmax = _newton_logsumexp(z, lb + r / x, -th / x, tol, max_iter, 1e-14)
    if gmax <= np.sqrt(tol):
        return -x * lam, p
    raise ConvergenceError(f"contextual REPS: feature constraint {gmax:.3g} > {tol:g} at "
                           f"eta = {x:.3g}", max_iter, gmax)


def solve_nested(r: FloatArray, z: FloatArray, lb: FloatArray, eps: float, tol: float,
                 max_iter: int) -> tuple[float, FloatArray, int]:
    """Root of ``epsilon - KL(p(x) || q)`` in the standardised temperature x > 0.

    Only valid when the LP limit's KL exceeds epsilon (then the root exists). The
    bracket is found by continuation in ``log x`` (steps of 1 from ``1 / sqrt(2 eps)``,
    each inner solve warm-started from the last), then Brent's method. Returns
    ``(x, theta_z, inner solves)``; raises :class:`ConvergenceError` when the root lies
    below ``X_FLOOR`` (too close to eta = 0 to resolve in floating point).
    """
    th_last: FloatArray = np.zeros(z.shape[1])
    evals = 0

    def f(s: float) -> float:
        nonlocal th_last, evals
        th_last, p = _inner_theta(float(np.exp(s)), th_last, r, z, lb, tol, max_iter)
        evals += 1
        return eps - sample_kl(p, lb)

    s = -0.5 * float(np.log(2.0 * eps))
    direction = 1.0 if f(s) < 0.0 else -1.0     # f increases with s
    while True:
        s_next = s + direction
        if s_next < np.log(X_FLOOR):
            raise ConvergenceError(f"contextual REPS: the temperature realising epsilon is "
                                   f"below {X_FLOOR:g} (return units)", evals)
        if (f(s_next) < 0.0) != (direction > 0):
            break
        s = s_next
    lo, hi = sorted((s, s_next))
    root = brentq(f, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps,
                  maxiter=max_iter)
    x = float(np.exp(root))
    th, _ = _inner_theta(x, th_last, r, z, lb, tol, max_iter)
    return x, th, evals


def mix_to_bound(p0: FloatArray, lb: FloatArray, eps: float) -> tuple[FloatArray, float]:
    """``p = (1 - t) p0 + t q`` with ``KL(p || q) = epsilon`` (t in (0, 1]), and t.

    Feature-feasible when p0 is (q is): the feasible fallback when ``KL(p0) > epsilon``
    and the dual's temperature cannot be resolved.
    """
    q = np.exp(lb)
    t = brentq(lambda t: sample_kl((1.0 - t) * p0 + t * q, lb) - eps, 0.0, 1.0,
               xtol=1e-15, maxiter=200)
    p = (1.0 - t) * p0 + t * q
    step = 1e-15
    while sample_kl(p, lb) > eps and t < 1.0:        # on the feasible side of the root
        t, step = min(1.0, t + step), 2.0 * step
        p = (1.0 - t) * p0 + t * q
    return p, t
