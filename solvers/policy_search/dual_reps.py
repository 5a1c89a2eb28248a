"""Dual REPS: bad rollouts as a repulsive KL constraint, good ones as an attractor.

What is implemented (math.md's self-consistent form; derived there and re-derived here,
not checked against the T-RO 2017 paper). Over weights p on the N rollouts drawn from
the current search distribution q (base ``q_i = 1/N`` or importance weights):

    max_p  sum_i p_i R_i
    s.t.   KL(p || q)       <= epsilon        (multiplier eta    >= 0)
           KL(pi || p_bad)  >= xi             (multiplier lambda >= 0)
           KL(pi || p_good) <= epsilon_good   (multiplier kappa  >= 0, optional)

where ``p_bad`` / ``p_good`` are Gaussians fitted to the worst / best rollouts
(:func:`dual_reps_log_ratios`) and the KLs of pi to them are the sample estimates

    KL(pi || p_x) ~ KL(p || q) + sum_i p_i l_x,i,     l_x,i = log q(theta_i) - log p_x(theta_i).

The Lagrangian gives ``p_i ~ q_i exp(B_i / c)`` with ``B = R + lambda l_bad -
kappa l_good`` and ``c = eta - lambda + kappa > 0``, and the dual (convex in the
multipliers: a supremum of affine functions)

    g = eta epsilon - lambda xi + kappa epsilon_good + c log sum_i q_i exp(B_i / c),
    dg/deta    = epsilon - KL(p || q)
    dg/dlambda = KL(p || q) + sum p l_bad - xi        = KL(pi || p_bad) - xi
    dg/dkappa  = epsilon_good - KL(p || q) - sum p l_good = epsilon_good - KL(pi || p_good)
    Hessian    = Cov_p(Z) / c,  Z_i = [-u_i, l_bad,i + u_i, -l_good,i - u_i], u = B / c.

The repulsive constraint is not convex in p, so strong duality is not guaranteed; but a
KKT point of the bound-constrained dual (eta > 0, lambda, kappa >= 0, c > 0) is primal
feasible with complementary slackness, hence optimal (Lagrangian sufficiency). The
solver enumerates the four active sets of (lambda, kappa), runs damped Newton on the
free multipliers of each, and returns the first that satisfies the KKT conditions (the
plain REPS solution first). If none does (xi cannot be reached within epsilon, the
dual runs to c -> 0) it raises :class:`~promplan.errors.NoSolutionFound`.
"""

from __future__ import annotations

from itertools import product
from typing import Any, NamedTuple

import numpy as np

from promplan.errors import InvalidInputError, NoSolutionFound
from promplan.solvers.linalg import floor_covariance
from promplan.solvers.policy_search._common import (
    check_epsilon,
    check_log_base,
    check_returns,
    effective_sample_size,
    gaussian_logpdf,
    log_normalise,
    return_scale,
    sample_kl,
)
from promplan.solvers.policy_search.reps import solve_reps
from promplan.validation import FloatArray, as_array, check_choice, check_range, freeze

__all__ = ["DualRepsResult", "dual_reps_dual", "dual_reps_log_ratios", "gaussian_logpdf",
           "solve_dual_reps"]


class DualRepsResult(NamedTuple):
    """Solution of the Dual REPS dual.

    Attributes
    ----------
    eta, lam, kappa : float
        Multipliers of the KL-to-q, KL-to-bad and KL-to-good constraints
        [units of return].
    weights : (N,) array
        Normalised weights p_i.
    sample_kl : float
        ``KL(p || q)`` [nats] (<= epsilon).
    kl_bad : float
        Sample estimate of ``KL(pi || p_bad)`` [nats] (>= xi); nan without p_bad.
    kl_good : float
        Sample estimate of ``KL(pi || p_good)`` [nats] (<= epsilon_good); nan without.
    dual_value : float
    gradient : (3,) array
        ``(dg/deta, dg/dlambda, dg/dkappa)`` at the solution.
    active : tuple of str
        Which multipliers are free (> 0 allowed): subset of ("lambda", "kappa").
    iterations : int
        Newton iterations over all tried active sets.
    status : str
        ``"optimal"`` (a multiplier active), or the episodic REPS status when
        lambda = kappa = 0 solves it (``"optimal"``, ``"greedy"``, ``"returns_equal"``).
    solver : str
    effective_sample_size : float
    """

    eta: float
    lam: float
    kappa: float
    weights: FloatArray
    sample_kl: float
    kl_bad: float
    kl_good: float
    dual_value: float
    gradient: FloatArray
    active: tuple[str, ...]
    iterations: int
    status: str
    solver: str
    effective_sample_size: float


def dual_reps_log_ratios(
    params: Any, returns: Any, mean: Any, cov: Any, *, bad_fraction: float = 0.2,
    good_fraction: float | None = None, prior_strength: float | None = None,
) -> tuple[FloatArray, FloatArray | None]:
    """Log-ratios ``l = log q(theta_i) - log p_x(theta_i)`` to fitted bad/good Gaussians.

    ``p_bad`` (``p_good``) is the Gaussian of the ``bad_fraction`` worst
    (``good_fraction`` best) rollouts: their mean, and their scatter shrunk towards the
    sampling covariance with ``m0 = prior_strength`` pseudo-observations (default M),
    ``Sigma_x = (sum_k (theta_k - m)(theta_k - m)^T + m0 Sigma_q) / (k - 1 + m0)``
    (a conjugate-prior estimate). Without it, a few rollouts in many dimensions give a
    singular Gaussian whose log-ratios are huge and the dual is ill-conditioned.

    Parameters
    ----------
    params : (N, M) array
    returns : (N,) array
    mean, cov : (M,), (M, M) arrays
        The search distribution q the rollouts were drawn from.
    bad_fraction, good_fraction : float in (0, 1)
        Fractions of rollouts forming each cluster (at least 2 rollouts).
    prior_strength : float, optional
        m0 >= 0 pseudo-observations of the covariance shrinkage (default M).

    Returns
    -------
    (l_bad (N,), l_good (N,) or None)
    """
    sizes: dict[str, int] = {}
    theta = as_array("params", params, ("N", "M"), sizes=sizes)
    r = check_returns("returns", returns, theta.shape[0])
    mu = as_array("mean", mean, ("M",), sizes=sizes)
    sig = as_array("cov", cov, ("M", "M"), sizes=sizes)
    log_q = gaussian_logpdf(theta, mu, sig)
    order = np.argsort(r)

    m0 = float(theta.shape[1]) if prior_strength is None else check_range(
        "prior_strength", prior_strength, 0.0, None)

    def ratio(idx: np.ndarray) -> FloatArray:
        sel = theta[idx]
        c = sel - sel.mean(axis=0)
        s = floor_covariance((c.T @ c + m0 * sig) / (len(idx) - 1 + m0))
        return log_q - gaussian_logpdf(theta, sel.mean(axis=0), s)

    def count(name: str, frac: float) -> int:
        frac = check_range(name, frac, 0.0, 1.0, low_open=True, high_open=True)
        k = round(frac * theta.shape[0])
        if k < 2:
            raise InvalidInputError(name, "a fraction selecting at least 2 rollouts",
                                    f"{frac} of {theta.shape[0]}")
        return k

    l_bad = ratio(order[:count("bad_fraction", bad_fraction)])
    l_good = None
    if good_fraction is not None:
        l_good = ratio(order[-count("good_fraction", good_fraction):])
    return l_bad, l_good


def _terms(y: FloatArray, r: FloatArray, lb_: FloatArray, lg: FloatArray, lbase: FloatArray,
           eps: float, xi: float, eg: float
           ) -> tuple[float, FloatArray, FloatArray, FloatArray, float]:
    """Dual value, gradient (3,), Hessian (3, 3), weights, KL(p||q) at y = (eta, lam, kap)."""
    eta, lam, kap = y
    c = eta - lam + kap
    b = r + lam * lb_ - kap * lg
    u = b / c
    log_z, p = log_normalise(lbase + u)
    klq = float(p @ u) - log_z
    g = eta * eps - lam * xi + kap * eg + c * log_z
    grad = np.array([eps - klq, klq + float(p @ lb_) - xi, eg - klq - float(p @ lg)])
    zmat = np.stack([-u, lb_ + u, -lg - u], axis=1)
    cen = zmat - p @ zmat
    return g, grad, (cen * p[:, None]).T @ cen / c, p, klq


def _newton_free(y0: FloatArray, free: np.ndarray, args: tuple[Any, ...], tol: float,
                 max_iter: int) -> tuple[FloatArray, int, bool]:
    """Damped Newton on the free multipliers, keeping eta > 0 and c > 0.

    The free lambda/kappa may go negative on the way (the dual is defined there as
    long as c > 0); the caller rejects a stationary point with a negative multiplier.
    """
    y = y0.copy()
    g, grad, hess, _, _ = _terms(y, *args)
    for it in range(1, max_iter + 1):
        gf = grad[free]
        if np.max(np.abs(gf)) <= tol:
            return y, it, True
        hf = hess[np.ix_(free, free)]
        try:
            step_f = -np.linalg.solve(hf + 1e-14 * np.eye(hf.shape[0]), gf)
        except np.linalg.LinAlgError:
            step_f = -gf
        if gf @ step_f >= 0:
            step_f = -gf
        step = np.zeros(3)
        step[free] = step_f
        t = 1.0
        dc = step[0] - step[1] + step[2]
        c = y[0] - y[1] + y[2]
        if c + dc <= 0:
            t = min(t, 0.9 * c / -dc)
        if y[0] + step[0] <= 0:
            t = min(t, 0.9 * y[0] / -step[0])
        tiny = -float(gf @ step_f) < 1e-13 * max(1.0, abs(g))   # below round-off of g
        while True:
            y_new = y + t * step
            if y_new[0] - y_new[1] + y_new[2] <= 1e-12 * max(1.0, abs(y_new[0])):
                return y, it, False            # ran into c -> 0: no KKT point here
            g_new, grad_new, hess_new, _, _ = _terms(y_new, *args)
            if tiny or g_new <= g + 1e-4 * t * float(gf @ step_f):
                break
            if t < 1e-14:                  # round-off floor: accept a near-stationary point
                return y, it, bool(np.max(np.abs(gf)) <= np.sqrt(tol))
            t *= 0.5
        y, g, grad, hess = y_new, g_new, grad_new, hess_new
        if y[0] - y[1] + y[2] < 1e-10 or y[0] < 1e-10:
            return y, it, False
    return y, max_iter, False


def dual_reps_dual(
    multipliers: Any, returns: Any, log_ratio_bad: Any, epsilon: float, xi: float,
    log_ratio_good: Any = None, epsilon_good: float = 0.0, importance_weights: Any = None,
) -> tuple[float, FloatArray, FloatArray]:
    """Dual REPS dual value, gradient (3,) and Hessian (3, 3) at (eta, lambda, kappa)."""
    r = check_returns("returns", returns)
    n = r.shape[0]
    y = as_array("multipliers", multipliers, (3,))
    lb_ = as_array("log_ratio_bad", log_ratio_bad, (n,))
    lg = np.zeros(n) if log_ratio_good is None else as_array("log_ratio_good",
                                                                log_ratio_good, (n,))
    lbase = check_log_base(importance_weights, n)
    g, grad, hess, _, _ = _terms(y, r, lb_, lg, lbase, float(epsilon), float(xi),
                                 float(epsilon_good))
    return g, grad, hess


def solve_dual_reps(
    returns: Any,
    epsilon: float,
    log_ratio_bad: Any,
    xi: float,
    *,
    log_ratio_good: Any = None,
    epsilon_good: float | None = None,
    importance_weights: Any = None,
    solver: str = "numeric",
    tol: float = 1e-9,
    max_iter: int = 100,
) -> DualRepsResult:
    """Solve the Dual REPS dual (see the module docstring for the exact problem).

    Parameters
    ----------
    returns : (N,) array
    epsilon : float
        Bound on KL(p || q) > 0 [nats].
    log_ratio_bad : (N,) array or None
        ``log q(theta_i) - log p_bad(theta_i)`` (:func:`dual_reps_log_ratios`); None
        drops the repulsive constraint.
    xi : float
        Lower bound on KL(pi || p_bad) >= 0 [nats].
    log_ratio_good : (N,) array, optional
        ``log q - log p_good`` for the attractive constraint.
    epsilon_good : float, optional
        Upper bound on KL(pi || p_good) > 0 [nats] (required with ``log_ratio_good``).
    importance_weights : (N,) array, optional
    solver : {"numeric", "casadi"}
    tol : float
        Tolerance on the standardised gradient of the free multipliers.
    max_iter : int
        Newton iterations per active set.

    Returns
    -------
    DualRepsResult

    Raises
    ------
    NoSolutionFound
        If no active set gives a KKT point (the constraints cannot hold together).
    """
    r = check_returns("returns", returns)
    n = r.shape[0]
    eps = check_epsilon("epsilon", epsilon)
    xi = check_range("xi", xi, 0.0, None)
    solver = check_choice("solver", solver, ("numeric", "casadi"))
    have_bad = log_ratio_bad is not None
    have_good = log_ratio_good is not None
    lb_ = as_array("log_ratio_bad", log_ratio_bad, (n,)) if have_bad else np.zeros(n)
    lg = as_array("log_ratio_good", log_ratio_good, (n,)) if have_good else np.zeros(n)
    if have_good:
        if epsilon_good is None:
            raise InvalidInputError("epsilon_good", "a bound > 0 with log_ratio_good", "None")
        eg = check_epsilon("epsilon_good", epsilon_good)
    else:
        eg = 0.0
    lbase = check_log_base(importance_weights, n)
    used = np.isfinite(lbase)
    if int(used.sum()) < 2:
        raise InvalidInputError("returns", "at least 2 rollouts with positive weight",
                                f"{int(used.sum())}")
    scale = return_scale(r, lbase) or 1.0
    rs = (r[used] - np.max(r[used])) / scale
    args = (rs, lb_[used], lg[used], lbase[used], eps, xi, eg)
    problem = {"epsilon": eps, "xi": xi, "epsilon_good": eg}
    bounds = (have_bad, have_good, xi, eg, tol)
    # active set {} (lambda = kappa = 0) is episodic REPS: its robust solver also covers
    # the greedy and flat cases (eta = 0 / inf)
    reps = solve_reps(r[used], eps, importance_weights=np.exp(lbase[used]), solver=solver)
    p_reps = np.array(reps.weights)
    if _feasible(p_reps, reps.sample_kl, lb_[used], lg[used], bounds):
        return _result(n, used, p_reps, (reps.eta, 0.0, 0.0), (), reps.iterations,
                       reps.status, solver, lb_, lg, lbase, have_bad, have_good, eps, xi, eg,
                       float(np.max(r[used])), scale, args)
    y0 = np.array([1.0 / np.sqrt(2.0 * eps), 0.0, 0.0])
    total = reps.iterations
    found: tuple[FloatArray, tuple[str, ...]] | None = None
    if solver == "casadi":
        from promplan.solvers.policy_search.casadi_duals import casadi_dual_reps_dual

        try:
            y, its = casadi_dual_reps_dual(rs, lb_[used] if have_bad else None,
                                           lg[used] if have_good else None, lbase[used],
                                           eps, xi, eg)
        except NoSolutionFound as exc:
            raise NoSolutionFound(problem, exc.result, str(exc)) from exc
        total += its
        act = tuple(nm for nm, v in (("lambda", y[1]), ("kappa", y[2])) if v > 1e-9)
        _, _, _, p_c, klq_c = _terms(y, *args)
        if _feasible(p_c, klq_c, lb_[used], lg[used], bounds, tol_kl=1e-6):
            found = (y, act)
    else:
        for lam_free, kap_free in product((False, True), repeat=2):
            if (not lam_free and not kap_free) or (lam_free and not have_bad) or (
                    kap_free and not have_good):
                continue
            free = np.array([True, lam_free, kap_free])
            y, its, ok = _newton_free(y0, free, args, tol, max_iter)
            total += its
            if not ok or y[1] < -tol or y[2] < -tol:   # free multipliers must be >= 0
                continue
            _, grad, _, _, _ = _terms(y, *args)
            kkt = ((not have_bad or lam_free or grad[1] >= -tol)
                   and (not have_good or kap_free or grad[2] >= -tol))
            if kkt:
                act = tuple(nm for nm, f in (("lambda", lam_free), ("kappa", kap_free)) if f)
                found = (y, act)
                break
    if found is None:
        raise NoSolutionFound(
            problem, {"iterations": total},
            "Dual REPS: no KKT point; KL(pi||p_bad) >= xi (and KL(pi||p_good) <= "
            "epsilon_good) cannot hold within KL(p||q) <= epsilon on these rollouts")
    y, act = found
    _, _, _, p_used, _ = _terms(y, *args)
    return _result(n, used, p_used, (y[0] * scale, y[1] * scale, y[2] * scale), act, total,
                   "optimal", solver, lb_, lg, lbase, have_bad, have_good, eps, xi, eg,
                   float(np.max(r[used])), scale, args, y)


def _feasible(p: FloatArray, klq: float, lb_: FloatArray, lg: FloatArray,
              bounds: tuple[bool, bool, float, float, float], tol_kl: float = 1e-8) -> bool:
    """Primal feasibility of weights p (on the used samples) for the two KL bounds."""
    have_bad, have_good, xi, eg, _ = bounds
    ok_bad = not have_bad or klq + float(p @ lb_) >= xi - tol_kl
    ok_good = not have_good or klq + float(p @ lg) <= eg + tol_kl
    return bool(ok_bad and ok_good)


def _result(n: int, used: np.ndarray, p_used: FloatArray, mult: tuple[float, float, float],
            act: tuple[str, ...], its: int, status: str, solver: str, lb_: FloatArray,
            lg: FloatArray, lbase: FloatArray, have_bad: bool, have_good: bool, eps: float,
            xi: float, eg: float, r_max: float, scale: float, args: tuple[Any, ...],
            y_std: FloatArray | None = None) -> DualRepsResult:
    p = np.zeros(n)
    p[used] = p_used
    freeze(p)
    klq = sample_kl(p, lbase)
    klb = klq + float(p_used @ lb_[used]) if have_bad else float("nan")
    klg = klq + float(p_used @ lg[used]) if have_good else float("nan")
    if y_std is not None:
        g = _terms(y_std, *args)[0] * scale + r_max
    else:   # lambda = kappa = 0: g = E_p[R] + eta (eps - KL), the REPS dual (and primal) value
        e_r = float(p_used @ (args[0] * scale + r_max))
        g = e_r + mult[0] * (eps - klq) if np.isfinite(mult[0]) else e_r
    grad = np.array([eps - klq, klb - xi if have_bad else 0.0, eg - klg if have_good else 0.0])
    freeze(grad)
    return DualRepsResult(
        eta=float(mult[0]), lam=float(mult[1]), kappa=float(mult[2]), weights=p,
        sample_kl=klq, kl_bad=klb, kl_good=klg, dual_value=float(g), gradient=grad,
        active=act, iterations=its, status=status, solver=solver,
        effective_sample_size=effective_sample_size(p),
    )
