"""Contextual REPS: the convex dual in (eta, theta) over context features, and weights.

math.md, "Policy search by re-weighting": with context features ``phi(s_i) (k,)``,

    g(eta, theta) = eta epsilon + theta^T phi_bar
                    + eta log sum_i q_i exp((R_i - theta^T phi_i) / eta),

``phi_bar = sum_i q_i phi_i`` (the empirical feature mean), weights
``p_i ~ q_i exp((R_i - theta^T phi_i) / eta)``. Derivatives (derived here; math.md lists
only the eta part, written with A_i = R_i - R_max, which is the episodic special case):

    dg/deta   = epsilon - KL(p || q)
    dg/dtheta = phi_bar - sum_i p_i phi_i
    Hessian   = Cov_p([u_i, phi_i]) / eta,   u_i = (R_i - theta^T phi_i) / eta,

so at the solution the weighted feature mean matches the empirical one and the sample KL
equals epsilon. The solver works on features scaled by powers of two (built-in maps:
evaluated on scaled contexts, so nothing overflows for any finite context), centres
them (which removes the ``theta^T phi_bar`` term), drops every direction whose spread
is not well above its round-off level (the constant feature, a context constant over
the batch, collinear or round-off-collinear columns) and whitens the rest
(:mod:`.contextual_features`; theta is returned as the minimum-norm solution), so the
weights do not depend on the units of the contexts. It standardises the returns and
runs Newton's method with Armijo backtracking on the convex dual in ``(eta, theta)``,
keeping eta > 0. Reported ``theta`` and feature means are in the features' units
(beyond the float range, e.g. quadratic features of ``|s| > 1e154``: inf or 0 there).

Near eta = 0 (see :mod:`.contextual_limit`): when the iteration heads to eta -> 0 (or
stalls) the eta -> 0 limit is computed, the linear program ``max sum p R`` subject to
the feature constraint and p in the simplex (HiGHS). If its minimum-KL optimum has
``KL <= epsilon`` the KL bound is inactive and that optimum is the solution (status
``"greedy"``, eta = 0, sample KL <= epsilon, theta an LP dual solution); otherwise
eta > 0 and the dual is solved by Brent's method in ``log eta`` with an inner Newton
solve for theta (status ``"optimal"``). If that temperature is too small to resolve
(< 1e-12 of the return spread) the LP optimum is mixed with q until the KL equals
epsilon (status ``"bound_mixed"``: feasible, within ``t (V_LP - E_q[R])`` of the
optimum, t the mixing weight). Every result satisfies ``KL <= epsilon`` (the
optimal one after :func:`_temper_to_bound`: KL within tol below epsilon) and the feature
match (to tol, in whitened units).

Degenerate input: NaN returns/contexts and epsilon <= 0 raise
:class:`~promplan.errors.InvalidInputError`; one rollout or equal returns give uniform
weights (status ``"single_rollout"`` / ``"returns_equal"``); no varying feature makes
the feature constraint trivial: the result is :func:`solve_reps`' (theta = 0), an
``"optimal"`` one tempered to the bound like the others (solve_reps stops at
``|epsilon - KL| <= tol`` and may end above epsilon).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from promplan.errors import ConvergenceError, NoSolutionFound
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
)
from promplan.solvers.policy_search.contextual_features import (
    Features,
    linear_features,
    quadratic_features,
    to_reported_units,
    whiten_features,
    work_features,
)
from promplan.solvers.policy_search.contextual_limit import (
    greedy_limit,
    mix_to_bound,
    solve_nested,
)
from promplan.solvers.policy_search.reps import solve_reps
from promplan.validation import FloatArray, as_array, check_choice, freeze

__all__ = [
    "ContextualRepsResult",
    "contextual_reps_dual",
    "linear_features",
    "quadratic_features",
    "solve_contextual_reps",
]

X_SMALL = 1e-6   # standardised temperature below which the eta -> 0 limit is checked
NEWTON_CAP = 50  # joint-Newton iterations before the robust path (LP limit, nested)


class ContextualRepsResult(NamedTuple):
    """Solution of the contextual REPS dual.

    Attributes
    ----------
    eta : float
        Temperature [units of return].
    theta : (k,) array
        Value-function weights on the features [return per feature unit]
        (minimum-norm; its component on a constant feature is arbitrary, set to 0).
    weights : (N,) array
        Normalised weights p_i.
    features : (N, k) array
        The features phi(s_i) used.
    sample_kl : float
        ``KL(p || q)`` [nats].
    feature_mean : (k,) array
        Empirical mean ``phi_bar``.
    weighted_feature_mean : (k,) array
        ``sum_i p_i phi_i`` (equals ``feature_mean`` at the solution).
    dual_value : float
    gradient_norm : float
        Max-norm of the gradient of the standardised dual at the solution (for eta = 0:
        of its feature part, the whitened feature-mean error).
    iterations : int
    status : str
        ``"optimal"`` (KL = epsilon), ``"greedy"`` (eta = 0: the minimum-KL optimum of
        the feature-constrained LP, KL <= epsilon), ``"bound_mixed"`` (see the module
        docstring), ``"returns_equal"`` or ``"single_rollout"``.
    solver : str
    effective_sample_size : float
    """

    eta: float
    theta: FloatArray
    weights: FloatArray
    features: FloatArray
    sample_kl: float
    feature_mean: FloatArray
    weighted_feature_mean: FloatArray
    dual_value: float
    gradient_norm: float
    iterations: int
    status: str
    solver: str
    effective_sample_size: float


def _terms(x: float, th: FloatArray, r: FloatArray, z: FloatArray, lb: FloatArray,
           eps: float) -> tuple[float, FloatArray, FloatArray, FloatArray]:
    """Standardised dual value, gradient, Hessian and weights at (x, theta_z)."""
    adv = r - z @ th
    u = adv / x
    log_z, p = log_normalise(lb + u)
    feats = np.hstack([u[:, None], z])
    mean = p @ feats
    cen = feats - mean
    hess = (cen * p[:, None]).T @ cen / x
    grad = np.concatenate([[eps + log_z - mean[0]], -mean[1:]])
    return x * eps + x * log_z, grad, hess, p


def _newton(r: FloatArray, z: FloatArray, lb: FloatArray, eps: float, tol: float,
            max_iter: int) -> tuple[float, FloatArray, int, bool]:
    """Joint damped Newton on the standardised dual; ``(x, theta_z, its, converged)``.

    Not converged: the iteration cap, or x below ``X_SMALL`` (the optimum may be at
    eta = 0, where the dual is not differentiable: the caller checks the LP limit).
    """
    x = 1.0 / np.sqrt(2.0 * eps)
    th = np.zeros(z.shape[1])
    g, grad, hess, _ = _terms(x, th, r, z, lb, eps)
    for it in range(1, max_iter + 1):
        if np.max(np.abs(grad)) <= tol:
            return x, th, it, True
        k = hess.shape[0]
        try:
            step = -np.linalg.solve(hess + 1e-14 * np.eye(k), grad)
        except np.linalg.LinAlgError:
            step = -grad
        if grad @ step >= 0:          # not a descent direction (numerically singular)
            step = -grad
        t = 1.0
        if x + step[0] <= 0:
            t = 0.9 * x / -step[0]
        # near the optimum the decrease is below round-off of g: take the Newton step
        tiny = -(grad @ step) < 1e-13 * max(1.0, abs(g))
        while True:
            x_new, th_new = x + t * step[0], th + t * step[1:]
            g_new, grad_new, hess_new, _ = _terms(x_new, th_new, r, z, lb, eps)
            if tiny or g_new <= g + 1e-4 * t * (grad @ step):
                break
            if t < 1e-12:                 # round-off floor: no decrease is measurable
                if np.max(np.abs(grad)) <= np.sqrt(tol):
                    return x, th, it, True
                break
            t *= 0.5
        x, th, g, grad, hess = x_new, th_new, g_new, grad_new, hess_new
        if x < X_SMALL or (t < 1e-6 and not tiny) or it >= NEWTON_CAP:
            return x, th, it, False     # near eta = 0, or a poor Newton model: robust path
    return x, th, max_iter, False


def _temper_to_bound(x: float, th: FloatArray, r: FloatArray, z: FloatArray,
                     lb: FloatArray, eps: float) -> float:
    """Smallest standardised temperature ``x' >= x`` with ``KL(p(x', theta) || q) <= eps``.

    The solve stops at ``|epsilon - KL| <= tol``, so the KL may exceed epsilon by up to
    tol. With theta fixed, ``dKL / dlog x = -Var_p(u)`` (u = advantage / x) < 0: Newton
    steps in ``log x`` (each 0.1% longer) raise x until the bound holds. The change of x
    is of the order of the excess, and so is the change of the feature match.
    """
    adv = r - z @ th
    for _ in range(8):
        u = adv / x
        _, p = log_normalise(lb + u)
        excess = sample_kl(p, lb) - eps
        var = float(p @ (u - p @ u) ** 2)
        if excess <= 0.0 or not var > 0.0:
            break
        x *= float(np.exp(1.001 * excess / var)) * (1.0 + 4.0 * np.finfo(float).eps)
    return x


def contextual_reps_dual(
    eta: float, theta: Any, returns: Any, features: Any, epsilon: float,
    importance_weights: Any = None,
) -> tuple[float, FloatArray, FloatArray]:
    """Contextual REPS dual, gradient ``(1 + k,)`` and Hessian ``(1 + k, 1 + k)``.

    In the original (unstandardised) variables ``(eta, theta)`` with precomputed
    features ``(N, k)``; see the module docstring for the formulas.
    """
    r = check_returns("returns", returns)
    n = r.shape[0]
    phi = as_array("features", features, (n, None))
    th = as_array("theta", theta, (phi.shape[1],))
    eps = check_epsilon("epsilon", epsilon)
    lb = check_log_base(importance_weights, n)
    used = np.isfinite(lb)
    phi_bar = np.exp(lb[used]) @ phi[used]
    adv = r[used] - phi[used] @ th
    u = adv / eta
    log_z, p = log_normalise(lb[used] + u)
    feats = np.hstack([u[:, None], phi[used]])
    mean = p @ feats
    cen = feats - mean
    grad = np.concatenate([[eps + log_z - mean[0]], phi_bar - mean[1:]])
    return (float(eta * eps + th @ phi_bar + eta * log_z), grad,
            (cen * p[:, None]).T @ cen / eta)


def solve_contextual_reps(
    returns: Any,
    contexts: Any,
    epsilon: float,
    *,
    features: Features = "linear",
    importance_weights: Any = None,
    solver: str = "numeric",
    tol: float = 1e-9,
    max_iter: int = 100,
) -> ContextualRepsResult:
    """Solve the contextual REPS dual and return the weights.

    Parameters
    ----------
    returns : (N,) array
        Returns R_i.
    contexts : (N, n_s) array
        Contexts s_i (or the features themselves with ``features="precomputed"``).
    epsilon : float
        KL bound > 0 [nats].
    features : {"linear", "quadratic", "precomputed"} or callable
        Feature map; a callable maps contexts ``(N, n_s)`` to ``(N, k)``.
    importance_weights : (N,) array, optional
        Importance weights of reused rollouts.
    solver : {"numeric", "casadi"}
        Damped Newton (default, faster) or IPOPT.
    tol : float
        Tolerance on the max-norm of the standardised gradient, finite and > 0.
    max_iter : int
        Iteration cap (>= 1) of each Newton solve.

    Returns
    -------
    ContextualRepsResult
    """
    r = check_returns("returns", returns)
    n = r.shape[0]
    feats = work_features(contexts, features, n)
    phi_w = feats.work                  # the solver's units: phi = phi_w * feats.unit
    eps = check_epsilon("epsilon", epsilon)
    solver = check_choice("solver", solver, ("numeric", "casadi"))
    tol, max_iter = check_solver_options(tol, max_iter)
    lb = check_log_base(importance_weights, n)
    used = np.isfinite(lb)
    scale = return_scale(r, lb)
    phi_bar_w = np.exp(lb[used]) @ phi_w[used]
    k = phi_w.shape[1]

    def result(eta: float, theta_w: FloatArray, p: FloatArray, g: float, gnorm: float,
               its: int, status: str) -> ContextualRepsResult:
        return _result(eta, theta_w, p, feats.phi, phi_w, feats.unit, lb, eps, g, gnorm,
                       its, status, solver, phi_bar_w)

    if int(used.sum()) == 1 or scale == 0.0:
        p = softmax_from_log(lb)
        status = "single_rollout" if int(used.sum()) == 1 else "returns_equal"
        return result(np.inf, np.zeros(k), p, float(np.max(r[used])), 0.0, 0, status)
    r_std = scaled_difference(r[used], float(np.max(r[used])), scale)
    z, tmap, _ = whiten_features(phi_w[used], lb[used])
    if z.shape[1] == 0:
        # no feature varies over the used samples: the feature constraint is trivial
        ep = solve_reps(r, eps, importance_weights=importance_weights, solver=solver, tol=tol,
                        max_iter=max_iter)
        if ep.status != "optimal" or ep.sample_kl <= eps:
            return result(ep.eta, np.zeros(k), ep.weights, ep.dual_value, abs(ep.gradient),
                          ep.iterations, ep.status)
        # its KL may exceed epsilon by up to tol: temper to the bound as below
        lbu = lb[used]
        x = _temper_to_bound(ep.eta / scale, np.zeros(0), r_std, z, lbu, eps)
        log_z, p_used = log_normalise(lbu + r_std / x)
        p = np.zeros(n)
        p[used] = p_used
        eta = x * scale
        g = eta * eps + float(np.max(r[used])) + eta * log_z
        return result(eta, np.zeros(k), p, g, abs(eps - sample_kl(p, lb)), ep.iterations,
                      ep.status)
    lbu = lb[used]
    x0 = 1.0 / np.sqrt(2.0 * eps)
    if solver == "casadi":
        from promplan.solvers.policy_search.casadi_duals import casadi_contextual_dual

        ipopt_error: NoSolutionFound | None = None
        try:
            x, th_z, its = casadi_contextual_dual(r_std, z, lbu, eps, x0,
                                                  np.zeros(z.shape[1]))
        except NoSolutionFound as exc:         # typically an optimum at eta = 0
            ipopt_error, x, th_z, its = exc, 0.0, np.zeros(z.shape[1]), 0
        converged = ipopt_error is None and x >= 1e-7    # IPOPT's bound is x >= 1e-8
    else:
        ipopt_error = None
        x, th_z, its, converged = _newton(r_std, z, lbu, eps, tol, max_iter)
    if not converged:
        lim = greedy_limit(r_std, z, lbu, tol, max_iter)
        if lim.kl <= eps:                      # the KL bound is inactive: eta* = 0
            p = np.zeros(n)
            p[used] = lim.weights
            return result(0.0, (tmap @ lim.theta) * scale, p, float(p[used] @ r[used]),
                          lim.feature_error, its, "greedy")
        if solver == "casadi" and ipopt_error is not None:
            raise ipopt_error
        try:
            x, th_z, evals = solve_nested(r_std, z, lbu, eps, tol, max_iter)
        except ConvergenceError:
            # eta* > 0 but too small to resolve: the LP limit mixed with q to KL = epsilon
            p = np.zeros(n)
            p[used], _t = mix_to_bound(lim.weights, lbu, eps)
            return result(0.0, (tmap @ lim.theta) * scale, p, float(p[used] @ r[used]),
                          float(np.max(np.abs(p[used] @ z))), its, "bound_mixed")
        its += evals
    _g_std, grad, _, p_used = _terms(x, th_z, r_std, z, lbu, eps)
    if sample_kl(p_used, lbu) > eps:
        x = _temper_to_bound(x, th_z, r_std, z, lbu, eps)
        _g_std, grad, _, p_used = _terms(x, th_z, r_std, z, lbu, eps)
    gnorm = float(np.max(np.abs(grad)))
    if not gnorm <= np.sqrt(tol):
        raise ConvergenceError(f"contextual REPS dual: gradient {gnorm:.3g} > {tol:g} after "
                               f"{its} iterations", its, gnorm)
    p = np.zeros(n)
    p[used] = p_used
    theta_w = (tmap @ th_z) * scale
    eta = x * scale
    adv = r[used] - phi_w[used] @ theta_w
    g = eta * eps + float(theta_w @ phi_bar_w) + eta * log_normalise(lbu + adv / eta)[0]
    return result(eta, theta_w, p, g, gnorm, its, "optimal")


def _result(eta: float, theta_w: FloatArray, p: FloatArray, phi: FloatArray,
            phi_w: FloatArray, unit: FloatArray, lb: FloatArray, eps: float, g: float,
            gnorm: float, its: int, status: str, solver: str, phi_bar_w: FloatArray
            ) -> ContextualRepsResult:
    """The result in reported units: ``theta = theta_w / unit``, means ``* unit``
    (beyond the float range where the reported features are: inf or 0)."""
    with np.errstate(divide="ignore", over="ignore", under="ignore"):
        theta = np.where(theta_w == 0.0, 0.0, theta_w / unit)
    wmean = to_reported_units(p @ phi_w, unit)
    phi_bar = to_reported_units(phi_bar_w, unit)
    phi = np.array(phi)
    freeze(theta, p, phi, phi_bar, wmean)
    return ContextualRepsResult(
        eta=float(eta), theta=theta, weights=p, features=phi, sample_kl=sample_kl(p, lb),
        feature_mean=phi_bar, weighted_feature_mean=wmean, dual_value=float(g),
        gradient_norm=gnorm, iterations=its, status=status, solver=solver,
        effective_sample_size=effective_sample_size(p),
    )
