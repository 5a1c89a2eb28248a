"""Episodic REPS: the dual in eta, solved robustly, and its weights.

math.md, "Policy search by re-weighting": maximise ``E_pi[R]`` subject to
``KL(pi || q) <= epsilon`` over the rollouts. The dual, convex in ``eta > 0``, is

    g(eta) = eta epsilon + R_max + eta log sum_i q_i exp((R_i - R_max) / eta)

(``q_i = 1/N``, or normalised importance weights ``W_i / sum W`` for reused rollouts),
with weights ``p_i = q_i exp((R_i - R_max)/eta) / sum_k q_k exp(...)``. Its derivatives
(checked here, math.md's are right) are

    g'(eta)  = epsilon + log sum q w - sum p A / eta  = epsilon - KL(p || q)
    g''(eta) = Var_p(A) / eta^3,      A_i = R_i - R_max, w_i = exp(A_i / eta),

so the stationary point is exactly where the realised sample KL equals epsilon. Since
g' is monotone, the solver finds its root by Newton steps in ``s = log eta``
(``dg'/ds = Var_p(A / eta)``) safeguarded by a bracket that every iterate shrinks
(bisection in s when Newton leaves it). Returns are standardised first, so the
iteration is scale free.

Degenerate input (documented safe results, never silent NaN):
- one rollout or all (used) returns equal: uniform weights over the used samples,
  ``eta = inf``, sample KL 0, status ``"single_rollout"`` / ``"returns_equal"``;
- ``epsilon >= -log q(argmax R)`` (the bound cannot be reached: even the greedy
  weights are within it): ``eta = 0``, weights uniform over the best rollouts,
  sample KL ``-log q(argmax)`` < epsilon, status ``"greedy"``;
- NaN/inf returns, epsilon <= 0: :class:`~promplan.errors.InvalidInputError`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from promplan.errors import ConvergenceError
from promplan.solvers.policy_search._common import (
    check_epsilon,
    check_log_base,
    check_returns,
    check_solver_options,
    effective_sample_size,
    log_normalise,
    return_scale,
    sample_kl,
    scaled_difference,
    softmax_from_log,
    tilted_kl,
)
from promplan.validation import FloatArray, check_choice, check_range, freeze

__all__ = ["RepsResult", "reps_dual", "reps_weights", "solve_reps"]

SOLVERS = ("numeric", "casadi")


class RepsResult(NamedTuple):
    """Solution of the episodic REPS dual.

    Attributes
    ----------
    eta : float
        Temperature [units of return]; ``inf`` for flat returns, ``0`` when greedy.
    weights : (N,) array
        Normalised weights ``p_i`` (sum 1), read-only.
    sample_kl : float
        Realised ``KL(p || q)`` [nats] (= epsilon at an interior solution).
    dual_value : float
        ``g(eta)`` [units of return].
    gradient : float
        ``g'(eta) = epsilon - sample_kl`` at the solution.
    iterations : int
        Newton/bisection iterations (0 for the closed-form cases).
    status : str
        ``"optimal"``, ``"greedy"``, ``"returns_equal"`` or ``"single_rollout"``.
    solver : str
        ``"numeric"`` or ``"casadi"``.
    effective_sample_size : float
        ``1 / sum p_i^2``.
    """

    eta: float
    weights: FloatArray
    sample_kl: float
    dual_value: float
    gradient: float
    iterations: int
    status: str
    solver: str
    effective_sample_size: float


def _dual_terms(
    x: float, a: FloatArray, log_base: FloatArray
) -> tuple[float, FloatArray, float, float, float]:
    """At standardised temperature x: (log sum q exp(a/x), p, E_p[a/x], Var_p[a/x],
    KL(p || q)), the KL to relative round-off (:func:`._common.tilted_kl`)."""
    u = a / x
    log_z, p = log_normalise(log_base + u)
    mean_u = float(p @ u)
    du = u - mean_u
    log_z, kl = tilted_kl(u, log_base, p, log_z)
    return log_z, p, mean_u, float(p @ (du * du)), kl


def reps_dual(
    eta: float, returns: Any, epsilon: float, importance_weights: Any = None
) -> tuple[float, float, float]:
    """The episodic REPS dual and its derivatives at ``eta``.

    Parameters
    ----------
    eta : float
        Temperature > 0, finite [units of return].
    returns : (N,) array
        Returns R_i (higher is better).
    epsilon : float
        KL bound > 0 [nats].
    importance_weights : (N,) array, optional
        W_i >= 0 of reused rollouts (math.md: multiply w_i by W_i, N = sum W).

    Returns
    -------
    (g, g', g'') : floats
        ``g(eta)``, ``dg/deta`` and ``d2g/deta2`` (see the module docstring).
    """
    r = check_returns("returns", returns)
    eta = check_range("eta", eta, 0.0, None, low_open=True)
    eps = check_epsilon("epsilon", epsilon)
    lb = check_log_base(importance_weights, r.shape[0])
    r_max = float(np.max(r[np.isfinite(lb)]))
    a = r - r_max
    log_z, _p, _mean_u, var_u, kl = _dual_terms(eta, a, lb)
    g = eta * eps + r_max + eta * log_z
    return float(g), eps - kl, var_u / eta


#: Relative tolerance on ``|epsilon - KL|`` held on top of the absolute ``tol``, so that
#: a tiny epsilon is met relative to itself (an absolute 1e-10 allowed KL = 100 eps at
#: eps = 1e-12); eta's relative error is about half of it (KL ~ 1 / (2 eta^2)).
KL_RTOL = 1e-9


def _solve_standardised(
    a: FloatArray, log_base: FloatArray, eps: float, tol: float, max_iter: int,
    start: float | None = None,
) -> tuple[float, int]:
    """Root of ``eps - KL(p(x) || q)`` in x > 0 by safeguarded Newton in log x, to
    ``|eps - KL| <= min(tol, KL_RTOL eps)``, from ``start`` (default the small-eps
    asymptote ``x = 1 / sqrt(2 eps)``)."""
    s = -0.5 * np.log(2.0 * eps) if start is None else float(np.log(start))
    tol = min(tol, KL_RTOL * eps)
    lo, hi = -np.inf, np.inf
    for it in range(1, max_iter + 1):
        x = float(np.exp(s))
        _, _, _, var_u, kl = _dual_terms(x, a, log_base)
        f = eps - kl
        if abs(f) <= tol:
            return x, it
        if f > 0:
            hi = s
        else:
            lo = s
        s_new = s - f / var_u if var_u > 1e-300 else np.nan
        if abs(s_new - s) > 4.0:                 # trust region in log eta
            s_new = s + np.copysign(4.0, s_new - s)
        if not (lo < s_new < hi):
            if np.isfinite(lo) and np.isfinite(hi):
                s_new = 0.5 * (lo + hi)
            else:
                s_new = s - 2.0 if f > 0 else s + 2.0
        if np.isfinite(lo) and np.isfinite(hi) and hi - lo < 1e-15:
            return float(np.exp(0.5 * (lo + hi))), it
        s = s_new
    raise ConvergenceError(
        f"REPS dual: |g'| > {tol:g} after {max_iter} iterations", max_iter, abs(f)
    )


def solve_reps(
    returns: Any,
    epsilon: float,
    *,
    importance_weights: Any = None,
    solver: str = "numeric",
    tol: float = 1e-10,
    max_iter: int = 200,
) -> RepsResult:
    """Solve the episodic REPS dual and return the weights.

    Parameters
    ----------
    returns : (N,) array
        Returns R_i (higher is better), finite.
    epsilon : float
        KL bound > 0 [nats].
    importance_weights : (N,) array, optional
        Importance weights W_i >= 0 of the rollouts (reuse; see
        :mod:`promplan.solvers.policy_search.importance`); uniform when omitted.
    solver : {"numeric", "casadi"}
        ``"numeric"`` (default; safeguarded Newton, the faster one, agreeing with
        IPOPT to 1e-6, see docs/policy_search.md) or ``"casadi"`` (IPOPT).
    tol : float
        Tolerance on ``|g'(eta)| = |epsilon - KL|`` [nats], finite and > 0.
    max_iter : int
        Iteration cap, >= 1.

    Returns
    -------
    RepsResult
        See :class:`RepsResult`; degenerate cases are described in the module docstring.
    """
    r = check_returns("returns", returns)
    eps = check_epsilon("epsilon", epsilon)
    solver = check_choice("solver", solver, SOLVERS)
    tol, max_iter = check_solver_options(tol, max_iter)
    lb = check_log_base(importance_weights, r.shape[0])
    used = np.isfinite(lb)
    scale = return_scale(r, lb)
    if int(used.sum()) == 1 or scale == 0.0:
        status = "single_rollout" if int(used.sum()) == 1 else "returns_equal"
        p = softmax_from_log(lb)
        return _result(np.inf, p, eps, lb, float(np.max(r[used])), 0, status, solver)
    r_max = float(np.max(r[used]))
    a = scaled_difference(r, r_max, scale)
    a[~used] = 0.0
    best = used & (a == 0.0)
    log_q_best = float(np.log(np.sum(np.exp(lb[best]))))
    if eps + log_q_best >= 0.0:
        p = np.where(best, np.exp(lb - log_q_best), 0.0)
        return _result(0.0, p, eps, lb, r_max, 0, "greedy", solver)
    if solver == "casadi":
        from promplan.solvers.policy_search.casadi_duals import casadi_reps_eta

        x, its = casadi_reps_eta(a, lb, eps)
        # IPOPT's tolerances are absolute: at a small epsilon its eta can break the
        # bound (KL 1.9 eps at eps = 1e-12, 82 eps at 1e-14); check the KL at its eta
        # and polish the root to the same relative tolerance as "numeric"
        x, more = _solve_standardised(a, lb, eps, tol, max_iter, start=x)
        its += more - 1
    else:
        x, its = _solve_standardised(a, lb, eps, tol, max_iter)
    _, p, _, _, kl = _dual_terms(x, a, lb)
    p = np.where(used, p, 0.0)
    return _result(x * scale, p, eps, lb, r_max, its, "optimal", solver, r, kl)


def _result(
    eta: float,
    p: FloatArray,
    eps: float,
    lb: FloatArray,
    r_max: float,
    its: int,
    status: str,
    solver: str,
    returns: FloatArray | None = None,
    kl: float | None = None,
) -> RepsResult:
    kl = sample_kl(p, lb) if kl is None else kl
    if returns is not None and 0.0 < eta < np.inf:
        used = np.isfinite(lb)
        a = scaled_difference(returns[used], r_max, eta)
        g = eta * eps + r_max + eta * log_normalise(lb[used] + a)[0]
    else:
        g = r_max  # the primal optimum E_p[R] of the closed-form cases
    p = np.asarray(p, dtype=float)
    freeze(p)
    return RepsResult(
        eta=float(eta), weights=p, sample_kl=kl, dual_value=float(g),
        gradient=float(eps - kl), iterations=its, status=status, solver=solver,
        effective_sample_size=effective_sample_size(p),
    )


def reps_weights(returns: Any, eta: float, importance_weights: Any = None) -> FloatArray:
    """Weights ``p_i ~ q_i exp((R_i - R_max) / eta)`` ``(N,)`` (sum 1) at a given eta.

    ``eta`` [units of return] must be > 0 (a negative eta would favour the worst
    rollouts, 0 is the greedy limit: use :func:`solve_reps`); ``eta = inf`` (the
    ``RepsResult.eta`` of equal returns) gives the base distribution q.
    """
    r = check_returns("returns", returns)
    lb = check_log_base(importance_weights, r.shape[0])
    try:
        flat = float(eta) == np.inf
    except (TypeError, ValueError):
        flat = False                       # (check_range names the bad value)
    if flat:
        return softmax_from_log(lb)
    x = check_range("eta", eta, 0.0, None, low_open=True)
    used = np.isfinite(lb)
    a = np.where(used, scaled_difference(r, float(np.max(r[used])), x), 0.0)
    return softmax_from_log(lb + a)
