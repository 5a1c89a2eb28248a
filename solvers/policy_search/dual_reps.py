"""Dual REPS: clusters of bad rollouts as repulsive KL constraints, good ones as attractor.

What is implemented (math.md's self-consistent form, derived there and re-derived here,
generalised to several bad clusters; not checked against the T-RO 2017 paper). Over
weights p on the N rollouts drawn from the current search distribution q (base
``q_i = 1/N`` or normalised importance weights):

    max_p  sum_i p_i R_i
    s.t.   KL(p || q)         <= epsilon       (multiplier eta       >= 0)
           KL(pi || p_bad,k)  >= xi_k          (multiplier lambda_k  >= 0), k = 1..K
           KL(pi || p_good)   <= epsilon_good  (multiplier kappa     >= 0, optional)

where ``p_bad,k`` are Gaussians fitted to K clusters of the worst rollouts and
``p_good`` to the best (:func:`dual_reps_log_ratios`); the KLs of pi to them are the
sample estimates

    KL(pi || p_x) ~ KL(p || q) + sum_i p_i l_x,i,     l_x,i = log q(theta_i) - log p_x(theta_i).

The repulsive constraints take that estimate's positive part (not in math.md): the true
KL(pi || p_bad) is >= 0, so ``xi = 0`` cannot bind, but the estimate can be negative
(at p = q it is the Monte-Carlo mean of l_bad), and used raw it made ``xi = 0`` bind or
be infeasible. ``max(0, e) >= xi_k`` always holds for ``xi_k = 0`` (the constraint is
dropped; xi = 0 is episodic REPS) and is ``e >= xi_k`` for ``xi_k > 0`` (unchanged).

The Lagrangian gives ``p_i ~ q_i exp(B_i / c)`` with
``B = R + sum_k lambda_k l_bad,k - kappa l_good`` and ``c = eta - sum_k lambda_k + kappa
> 0``, and the dual (convex in the multipliers: a supremum of affine functions)

    g = eta epsilon - sum_k lambda_k xi_k + kappa epsilon_good + c log sum_i q_i exp(B_i / c),
    dg/deta      = epsilon - KL(p || q)
    dg/dlambda_k = KL(p || q) + sum p l_bad,k - xi_k      = KL(pi || p_bad,k) - xi_k
    dg/dkappa    = epsilon_good - KL(p || q) - sum p l_good = epsilon_good - KL(pi || p_good)
    Hessian      = Cov_p(Z) / c,  Z_i = [-u_i, l_bad,k,i + u_i, -l_good,i - u_i], u = B / c.

This dual holds only for c > 0 (math.md does not say so): for c <= 0 the Lagrangian
``B.p - c KL(p||q)`` is convex in p, its supremum over the simplex is at a vertex and
the dual function is ``eta eps - sum lambda xi + kappa eps_g + max_i (B_i + c log q_i)``
(:func:`~promplan.solvers.policy_search.dual_reps_primal.dual_function`). That happens
when the KL(p||q) bound is slack at the optimum (eta* = 0) while a repulsion is active:
c = -lambda < 0.

The repulsive constraints are not convex in p, so strong duality is not guaranteed; but
a KKT point of the bound-constrained dual (eta >= 0, lambda, kappa >= 0, c > 0) is
primal feasible with complementary slackness, hence optimal (Lagrangian sufficiency).
The solver first tries lambda = kappa = 0 (episodic REPS, whose robust solver also
covers the greedy and flat cases), then enumerates the active sets of the other
multipliers by size (eta > 0, then, with an attractor, eta = 0 and kappa > sum lambda),
runs damped Newton on the free ones and returns the first KKT point (``"optimal"``).
If there is none, the primal is solved in p
(:mod:`~promplan.solvers.policy_search.dual_reps_primal`: a feasible start, IPOPT, and
an upper bound from the dual over both signs of c): ``"optimal"`` when the bound
certifies it, else ``"locally_optimal"`` (feasible, a KKT point of the primal,
``dual_value`` the upper bound). Only when no feasible point is found does it raise
:class:`~promplan.errors.NoSolutionFound`, naming the constraint that cannot be met
and the closest value reached (certain with one repulsion and no attractor, or when the
dual is unbounded below; otherwise the result of a local search, and said so).
"""

from __future__ import annotations

from itertools import combinations
from typing import Any, NamedTuple

import numpy as np

from promplan.errors import InvalidInputError, NoSolutionFound
from promplan.solvers.linalg import floor_covariance
from promplan.solvers.policy_search._common import (
    check_epsilon,
    check_log_base,
    check_returns,
    check_solver_options,
    effective_sample_size,
    gaussian_logpdf,
    log_normalise,
    return_scale,
    sample_kl,
    scaled_difference,
    tilted_kl,
)
from promplan.solvers.policy_search.dual_reps_primal import (
    Infeasible,
    solve_dual_reps_primal,
)
from promplan.solvers.policy_search.reps import solve_reps
from promplan.validation import FloatArray, as_array, check_choice, check_int, check_range, freeze

__all__ = ["DualRepsResult", "dual_reps_dual", "dual_reps_log_ratios", "solve_dual_reps"]


class DualRepsResult(NamedTuple):
    """Solution of the Dual REPS dual.

    Attributes
    ----------
    eta : float
        Multiplier of KL(p||q) <= epsilon [units of return].
    lam : float
        Total repulsion ``sum_k lambda_k`` (= lambda for one bad cluster).
    kappa : float
        Multiplier of the attractor [units of return].
    weights : (N,) array
        Normalised weights p_i.
    sample_kl : float
        ``KL(p || q)`` [nats]: <= epsilon (to round-off at a dual KKT point, which is
        polished beyond ``tol``; a lambda = kappa = 0 result is episodic REPS', whose KL
        is epsilon to within its ``tol``).
    kl_bad : float
        ``min_k`` of the sample estimates of ``KL(pi || p_bad,k)`` [nats]; nan without.
    kl_good : float
        Sample estimate of ``KL(pi || p_good)`` [nats] (<= epsilon_good); nan without.
    dual_value : float
        The dual function at the multipliers [units of return]: an upper bound on the
        optimal ``E_p[R]``, equal to it for ``"optimal"`` (and the REPS statuses); for
        ``"locally_optimal"`` the smallest bound found, so ``dual_value - E_p[R]`` bounds
        the loss to the (unknown) optimum.
    gradient : (K + 2,) array
        ``(dg/deta, dg/dlambda_1..K, dg/dkappa)`` at the solution (0 for absent terms).
    active : tuple of str
        The multipliers allowed > 0: "lambda" (or "lambda[k]" for K > 1), "kappa"; for a
        primal solve, those of its KKT point that are > 0.
    iterations : int
        Newton iterations over all tried active sets (+ IPOPT's of a primal solve).
    status : str
        ``"optimal"`` (a KKT point of the dual, or a primal solution reaching the dual
        bound), ``"locally_optimal"`` (a feasible primal KKT point the bound does not
        certify: the dual has no valid stationary point, e.g. eta* = 0 with an active
        repulsion), or the episodic REPS status when lambda = kappa = 0 solves it
        (``"optimal"``, ``"greedy"``, ``"returns_equal"``).
    solver : str
    effective_sample_size : float
    lams : (K,) array
        lambda_k per bad cluster.
    kl_bads : (K,) array
        Sample estimates of ``KL(pi || p_bad,k)`` [nats].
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
    lams: FloatArray
    kl_bads: FloatArray


def _kmeans(x: FloatArray, k: int, iters: int = 50) -> np.ndarray:
    """Deterministic Lloyd k-means (farthest-point start); labels ``(n,)``."""
    centres = [x[0]]
    for _ in range(1, k):
        d2 = np.min([np.sum((x - c) ** 2, axis=1) for c in centres], axis=0)
        centres.append(x[int(np.argmax(d2))])
    c = np.array(centres)
    labels = np.zeros(len(x), dtype=int)
    for _ in range(iters):
        new = np.argmin(np.sum((x[:, None, :] - c[None]) ** 2, axis=2), axis=1)
        if np.array_equal(new, labels) and _ > 0:
            break
        labels = new
        c = np.array([x[labels == j].mean(axis=0) if np.any(labels == j) else c[j]
                      for j in range(k)])
    return labels


def _merge_small(x: FloatArray, labels: np.ndarray) -> list[np.ndarray]:
    """Index groups of the clusters, a cluster of fewer than 2 points merged into the
    nearest remaining centre (so there may be fewer clusters than asked for)."""
    groups = [np.flatnonzero(labels == j) for j in np.unique(labels)]
    while len(groups) > 1 and min(len(g) for g in groups) < 2:
        small = groups.pop(int(np.argmin([len(g) for g in groups])))
        centres = np.array([x[g].mean(axis=0) for g in groups])
        for i in small:
            j = int(np.argmin(np.sum((centres - x[i]) ** 2, axis=1)))
            groups[j] = np.append(groups[j], i)
    return groups


def dual_reps_log_ratios(
    params: Any, returns: Any, mean: Any, cov: Any, *, bad_fraction: float = 0.2,
    good_fraction: float | None = None, n_clusters: int = 1,
    prior_strength: float | None = None,
) -> tuple[FloatArray, FloatArray | None]:
    """Log-ratios ``l = log q(theta_i) - log p_x(theta_i)`` to fitted bad/good Gaussians.

    The ``bad_fraction`` worst rollouts are split into ``n_clusters`` clusters by
    k-means in parameter space (deterministic farthest-point start); each cluster
    (and the ``good_fraction`` best rollouts) gives a Gaussian: its mean, and its
    scatter shrunk towards the sampling covariance with ``m0 = prior_strength``
    pseudo-observations (default M),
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
        Fractions of rollouts forming the bad set and the good cluster.
    n_clusters : int
        K >= 1 bad clusters asked for; a k-means cluster of a single rollout is merged
        into the nearest other one, so fewer rows may come back.
    prior_strength : float, optional
        m0 >= 0 pseudo-observations of the covariance shrinkage (default M).

    Returns
    -------
    (l_bad, l_good)
        ``l_bad`` is ``(N,)`` for ``n_clusters=1``, ``(K', N)`` (K' <= K clusters)
        otherwise; ``l_good`` is ``(N,)`` or None.
    """
    sizes: dict[str, int] = {}
    theta = as_array("params", params, ("N", "M"), sizes=sizes)
    r = check_returns("returns", returns, theta.shape[0])
    mu = as_array("mean", mean, ("M",), sizes=sizes)
    sig = as_array("cov", cov, ("M", "M"), sizes=sizes)
    k_clusters = check_int("n_clusters", n_clusters, 1)
    log_q = gaussian_logpdf(theta, mu, sig)
    order = np.argsort(r)
    m0 = float(theta.shape[1]) if prior_strength is None else check_range(
        "prior_strength", prior_strength, 0.0, None)

    def ratio(idx: np.ndarray) -> FloatArray:
        sel = theta[idx]
        c = sel - sel.mean(axis=0)
        s = floor_covariance((c.T @ c + m0 * sig) / (len(idx) - 1 + m0))
        return log_q - gaussian_logpdf(theta, sel.mean(axis=0), s)

    def count(name: str, frac: float, least: int) -> int:
        frac = check_range(name, frac, 0.0, 1.0, low_open=True, high_open=True)
        k = round(frac * theta.shape[0])
        if k < least:
            raise InvalidInputError(name, f"a fraction selecting at least {least} rollouts",
                                    f"{frac} of {theta.shape[0]}")
        return k

    bad = order[:count("bad_fraction", bad_fraction, 2 * k_clusters)]
    if k_clusters == 1:
        l_bad = ratio(bad)
    else:
        groups = _merge_small(theta[bad], _kmeans(theta[bad], k_clusters))
        l_bad = np.stack([ratio(bad[g]) for g in groups])
    l_good = None
    if good_fraction is not None:
        l_good = ratio(order[-count("good_fraction", good_fraction, 2):])
    return l_bad, l_good


class _Problem(NamedTuple):
    """Standardised Dual REPS problem: J constraints besides KL(p||q) <= epsilon.

    ``ell (J, N)`` log-ratios, ``sign (J,)`` +1 for a repulsive (bad) constraint and -1
    for the attractive one, ``bound (J,)`` xi_k or epsilon_good.
    """

    r: FloatArray
    ell: FloatArray
    sign: FloatArray
    bound: FloatArray
    log_base: FloatArray
    eps: float


def _terms(y: FloatArray, pr: _Problem
           ) -> tuple[float, FloatArray, FloatArray, FloatArray, float]:
    """Dual value, gradient (1+J,), Hessian, weights, KL(p||q) at y = (eta, mu_1..J)."""
    eta, mult = y[0], y[1:]
    sm = pr.sign * mult
    c = eta - float(np.sum(sm))
    b = pr.r + sm @ pr.ell
    u = b / c
    log_z, p = log_normalise(pr.log_base + u)
    log_z, klq = tilted_kl(u, pr.log_base, p, log_z)
    g = eta * pr.eps - float(sm @ pr.bound) + c * log_z
    grad = np.concatenate([[pr.eps - klq], pr.sign * (klq + pr.ell @ p - pr.bound)])
    zmat = np.vstack([-u, pr.sign[:, None] * (pr.ell + u)]).T
    cen = zmat - p @ zmat
    return g, grad, (cen * p[:, None]).T @ cen / c, p, klq


def _newton_free(y0: FloatArray, free: np.ndarray, pr: _Problem, tol: float | FloatArray,
                 max_iter: int) -> tuple[FloatArray, int, bool]:
    """Damped Newton on the free multipliers, keeping eta > 0 (when free) and c > 0.

    ``tol``: on every free gradient component, or per component ``(1 + J,)``.

    The free multipliers may go negative on the way (the dual is defined there as long
    as c > 0); the caller rejects a stationary point with a negative multiplier.
    """
    y = y0.copy()
    g, grad, hess, _, _ = _terms(y, pr)

    def c_of(v: FloatArray) -> float:
        return float(v[0] - pr.sign @ v[1:])

    tol_f = np.broadcast_to(np.asarray(tol, dtype=float), y.shape)[free]
    for it in range(1, max_iter + 1):
        gf = grad[free]
        if np.all(np.abs(gf) <= tol_f):
            return y, it, True
        hf = hess[np.ix_(free, free)]
        try:
            # ridge relative to the Hessian's scale (which is O(eps / eta) at a small
            # epsilon: an absolute 1e-14 swamped it at eps = 1e-10)
            scale_h = float(np.trace(hf)) / hf.shape[0]
            ridge = 1e-14 * (min(1.0, scale_h) if scale_h > 1e-200 else 1.0)
            step_f = -np.linalg.solve(hf + ridge * np.eye(hf.shape[0]), gf)
        except np.linalg.LinAlgError:
            step_f = -gf
        if not np.all(np.isfinite(step_f)):
            step_f = -gf
        if gf @ step_f >= 0:
            step_f = -gf
        step = np.zeros_like(y)
        step[free] = step_f
        t = 1.0
        dc, c = c_of(step), c_of(y)
        if c + dc <= 0:
            t = min(t, 0.9 * c / -dc)
        if free[0] and y[0] + step[0] <= 0:
            t = min(t, 0.9 * y[0] / -step[0])
        tiny = -float(gf @ step_f) < 1e-13 * max(1.0, abs(g))   # below round-off of g
        while True:
            y_new = y + t * step
            if c_of(y_new) <= 1e-12 * max(1.0, abs(y_new[0])):
                return y, it, False            # ran into c -> 0: no KKT point here
            g_new, grad_new, hess_new, _, _ = _terms(y_new, pr)
            if tiny or g_new <= g + 1e-4 * t * float(gf @ step_f):
                break
            if t < 1e-14:                  # round-off floor: accept a near-stationary point
                return y, it, bool(np.all(np.abs(gf) <= np.sqrt(tol_f)))
            t *= 0.5
        y, g, grad, hess = y_new, g_new, grad_new, hess_new
        if c_of(y) < 1e-10 or (free[0] and y[0] < 1e-10):
            return y, it, False
    return y, max_iter, False


def _check_xi(xi: Any, k: int) -> FloatArray:
    """Validate the repulsion bounds: a number >= 0 for every bad cluster (field ``xi``),
    or a list of ``k`` of them (fields ``xi[j]``); returns ``(k,)`` [nats]."""
    if isinstance(xi, (np.ndarray, np.generic)) and np.ndim(xi) == 0:
        xi = xi.item()                         # plain Python numbers in messages
    if np.ndim(xi) == 0:
        return np.full(k, check_range("xi", xi, 0.0, None))
    arr = as_array("xi", xi, (None,))
    if arr.shape[0] != k:
        raise InvalidInputError("xi", f"a number or {k} values (one per bad cluster of "
                                "log_ratio_bad)", f"{arr.shape[0]} values")
    return np.array([check_range(f"xi[{j}]", float(v), 0.0, None) for j, v in enumerate(arr)])


def _as_rows(name: str, value: Any, n: int) -> FloatArray:
    arr = as_array(name, value)
    if arr.ndim == 1:
        arr = arr[None, :]
    return as_array(name, arr, (None, n))


def dual_reps_dual(
    multipliers: Any, returns: Any, log_ratio_bad: Any, epsilon: float, xi: Any,
    log_ratio_good: Any = None, epsilon_good: float = 0.0, importance_weights: Any = None,
) -> tuple[float, FloatArray, FloatArray]:
    """Dual REPS dual value, gradient and Hessian at ``(eta, lambda_1..K, kappa)``.

    Unstandardised; ``log_ratio_bad`` ``(N,)`` or ``(K, N)``, ``xi`` scalar or ``(K,)``,
    multipliers ``(K + 2,)`` (kappa last, ignored without ``log_ratio_good``); gradient
    and Hessian have the same ``K + 2`` layout.
    """
    r = check_returns("returns", returns)
    n = r.shape[0]
    lb_ = _as_rows("log_ratio_bad", log_ratio_bad, n)
    k = lb_.shape[0]
    y = as_array("multipliers", multipliers, (k + 2,), copy=True)
    if log_ratio_good is None:
        y[k + 1] = 0.0
    lg = np.zeros(n) if log_ratio_good is None else as_array("log_ratio_good",
                                                                log_ratio_good, (n,))
    xis = _check_xi(xi, k)
    pr = _Problem(r, np.vstack([lb_, lg]), np.r_[np.ones(k), -1.0],
                  np.r_[xis, float(epsilon_good)], check_log_base(importance_weights, n),
                  float(epsilon))
    g, grad, hess, _, _ = _terms(y, pr)
    return g, grad, hess


def solve_dual_reps(
    returns: Any,
    epsilon: float,
    log_ratio_bad: Any,
    xi: Any,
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
    log_ratio_bad : (N,) or (K, N) array, or None
        ``log q(theta_i) - log p_bad,k(theta_i)`` (:func:`dual_reps_log_ratios`); None
        drops the repulsive constraints.
    xi : float or (K,) array
        Lower bounds on KL(pi || p_bad,k) >= 0 [nats]: one number for every cluster
        (errors name ``xi``) or one per cluster (errors name ``xi[k]``).
    log_ratio_good : (N,) array, optional
        ``log q - log p_good`` for the attractive constraint.
    epsilon_good : float, optional
        Upper bound on KL(pi || p_good) > 0 [nats]: required with ``log_ratio_good``
        and refused without it (it would have no constraint to bound).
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
    InvalidInputError
        Invalid inputs, naming the field (``xi`` for a scalar bound, ``xi[k]`` for an
        element of a list; ``epsilon_good`` without ``log_ratio_good`` or the reverse).
    NoSolutionFound
        If no feasible weights are found: the message names the constraint that cannot
        be met within ``KL(p||q) <= epsilon``, the closest value reached, and whether
        that is certain (one repulsion without attractor: the exact largest reachable
        ``KL(pi||p_bad)``; or a dual unbounded below) or the result of a local search.
    """
    r = check_returns("returns", returns)
    n = r.shape[0]
    eps = check_epsilon("epsilon", epsilon)
    solver = check_choice("solver", solver, ("numeric", "casadi"))
    tol, max_iter = check_solver_options(tol, max_iter)
    lb_ = np.zeros((0, n)) if log_ratio_bad is None else _as_rows("log_ratio_bad",
                                                                   log_ratio_bad, n)
    k = lb_.shape[0]
    xis = _check_xi(xi, k)
    have_good = log_ratio_good is not None
    if not have_good and epsilon_good is not None:
        raise InvalidInputError("epsilon_good", "None without log_ratio_good (the bound "
                                "needs the good log-ratios)", repr(epsilon_good))
    if have_good:
        lg = as_array("log_ratio_good", log_ratio_good, (n,))
        if epsilon_good is None:
            raise InvalidInputError("epsilon_good", "a bound > 0 with log_ratio_good", "None")
        eg = check_epsilon("epsilon_good", epsilon_good)
    lbase = check_log_base(importance_weights, n)
    used = np.isfinite(lbase)
    if int(used.sum()) < 2:
        raise InvalidInputError("returns", "at least 2 rollouts with positive weight",
                                f"{int(used.sum())}")
    scale = return_scale(r, lbase) or 1.0
    r_max = float(np.max(r[used]))
    # the estimate of KL(pi||p_bad,k) is taken at its positive part (module docstring):
    # a bound xi_k = 0 then always holds and its constraint is dropped
    kept = np.flatnonzero(xis > 0.0)
    ell = np.vstack([lb_[kept], lg[None, :]]) if have_good else lb_[kept]
    sign = np.r_[np.ones(kept.size), -1.0] if have_good else np.ones(kept.size)
    bound = np.r_[xis[kept], eg] if have_good else xis[kept]
    pr = _Problem(scaled_difference(r[used], r_max, scale), ell[:, used], sign, bound,
                  lbase[used], eps)
    names = ["lambda" if k == 1 else f"lambda[{j}]" for j in kept]
    names += ["kappa"] if have_good else []
    bads = _Bads(lb_[:, used], xis, kept)
    problem = {"epsilon": eps, "xi": xis.tolist(), "epsilon_good": eg if have_good else None}

    def feasible(p: FloatArray, klq: float, tol_kl: float) -> bool:
        kl_x = klq + pr.ell @ p
        return bool(np.all(pr.sign * (kl_x - pr.bound) >= -tol_kl))

    # all multipliers 0 is episodic REPS: its robust solver covers greedy and flat cases
    reps = solve_reps(r[used], eps, importance_weights=np.exp(lbase[used]), solver=solver)
    p_reps = np.array(reps.weights)
    if feasible(p_reps, reps.sample_kl, 1e-8):
        e_r = float(p_reps @ r[used])
        g = e_r + reps.eta * (eps - reps.sample_kl) if np.isfinite(reps.eta) else e_r
        return _result(n, used, p_reps, reps.eta, np.zeros(len(sign)), (), reps.iterations,
                       reps.status, solver, pr, lbase, bads, have_good, g, reps.sample_kl)
    total = reps.iterations
    found: tuple[FloatArray, tuple[str, ...]] | None = None
    if solver == "casadi":
        from promplan.solvers.policy_search.casadi_duals import casadi_dual_reps_dual

        try:
            y, its = casadi_dual_reps_dual(pr.r, pr.ell, pr.sign, pr.bound, pr.log_base, eps)
        except NoSolutionFound as exc:     # e.g. c -> 0: no valid stationary point
            total += int(exc.result.get("iter_count", 0)) if isinstance(exc.result,
                                                                         dict) else 0
        else:
            total += its
            _, _, _, p_c, klq_c = _terms(y, pr)
            if feasible(p_c, klq_c, 1e-6):
                found = (y, tuple(nm for nm, v in zip(names, y[1:], strict=True)
                                  if v > 1e-9))
    else:
        x0 = 1.0 / np.sqrt(2.0 * eps)
        # eta free (> 0) first; then eta = 0 (KL(p||q) <= eps slack), which needs c > 0
        # from the attractor: kappa > sum lambda
        for eta_free in (True, False) if have_good else (True,):
            for size in range(1, len(sign) + 1):
                for subset in combinations(range(len(sign)), size):
                    if not eta_free and len(sign) - 1 not in subset:
                        continue
                    free = np.zeros(len(sign) + 1, dtype=bool)
                    free[0] = eta_free
                    free[1 + np.array(subset)] = True
                    y0 = np.r_[x0, np.zeros(len(sign))]
                    if not eta_free:
                        y0[0], y0[-1] = 0.0, x0
                    y, its, ok = _newton_free(y0, free, pr, tol, max_iter)
                    total += its
                    if not ok or np.any(y[1:] < -tol):      # free multipliers must be >= 0
                        continue
                    _, grad, _, _, _ = _terms(y, pr)
                    if np.all(grad[~free] >= -tol):          # inactive constraints hold
                        # polish: the active constraints hold to tol; a few more Newton
                        # steps take them to round-off (KL over epsilon by up to 7e-11),
                        # KL(p||q) to 1e-9 relative to epsilon (tiny epsilon)
                        polish = np.full(len(sign) + 1, 1e-14)
                        polish[0] = min(1e-14, 1e-9 * eps)
                        y2, its2, ok2 = _newton_free(y, free, pr, polish, 30)
                        total += its2
                        if ok2 and np.all(y2[1:] >= 0.0):
                            y = y2
                        found = (y, tuple(names[j] for j in subset))
                        break
                if found is not None:
                    break
            if found is not None:
                break
    if found is None:
        # no stationary point of the smooth dual (valid for c > 0 only): the primal
        reps_g = (reps.dual_value - r_max) / scale if np.isfinite(reps.dual_value) else 0.0
        out = solve_dual_reps_primal(pr.r, pr.ell, pr.sign, pr.bound, pr.log_base, eps,
                                     reps_g)
        if isinstance(out, Infeasible):
            raise NoSolutionFound(problem, {"iterations": total, "certain": out.certain},
                                  _infeasible_message(out, names, pr, eps))
        mult = out.multipliers
        act = tuple(nm for nm, v in zip(names, mult[1:], strict=True) if v > 1e-9)
        return _result(n, used, out.weights, mult[0] * scale, mult[1:] * scale, act,
                       total + out.iterations,
                       "optimal" if out.optimal else "locally_optimal", solver, pr, lbase,
                       bads, have_good, out.upper_bound * scale + r_max)
    y, act = found
    g_std, _, _, p_used, klq = _terms(y, pr)
    return _result(n, used, p_used, y[0] * scale, y[1:] * scale, act, total, "optimal",
                   solver, pr, lbase, bads, have_good, g_std * scale + r_max, klq)


def _infeasible_message(out: Infeasible, names: list[str], pr: _Problem,
                        eps: float) -> str:
    """Which constraints cannot be met, and how close the search came."""
    parts = []
    for j, m in enumerate(out.margins):
        if m >= 0:
            continue
        value = float(pr.bound[j] + pr.sign[j] * m)
        if names[j] == "kappa":
            parts.append(f"KL(pi||p_good) <= epsilon_good = {pr.bound[j]:g} (the smallest "
                         f"reached is {value:.6g})")
        else:
            tag = "" if names[j] == "lambda" else names[j][len("lambda"):]
            parts.append(f"KL(pi||p_bad{tag}) >= xi{tag} = {pr.bound[j]:g} (the largest "
                         f"reached is {value:.6g})")
    what = "; ".join(parts) or "the constraints on KL(pi||p_bad) and KL(pi||p_good)"
    return (f"Dual REPS infeasible: {what} cannot be met within KL(p||q) <= "
            f"epsilon = {eps:g}: {out.reason}")


class _Bads(NamedTuple):
    """Every repulsive constraint: log-ratios ``(K, n_used)``, bounds ``(K,)`` and the
    indices kept in the problem (those with xi_k > 0)."""

    ell: FloatArray
    xi: FloatArray
    kept: np.ndarray


def _result(n: int, used: np.ndarray, p_used: FloatArray, eta: float, mult: FloatArray,
            act: tuple[str, ...], its: int, status: str, solver: str, pr: _Problem,
            lbase: FloatArray, bads: _Bads, have_good: bool, g: float,
            klq: float | None = None) -> DualRepsResult:
    p = np.zeros(n)
    p[used] = p_used
    klq = sample_kl(p, lbase) if klq is None else klq     # the tilted form's when known
    k, nk = bads.xi.shape[0], bads.kept.size
    kl_bads = np.maximum(klq + bads.ell @ p_used, 0.0)   # the estimate's positive part
    lams = np.zeros(k)
    lams[bads.kept] = mult[:nk]
    grad = np.zeros(k + 2)
    grad[0] = pr.eps - klq
    grad[1:k + 1] = kl_bads - bads.xi
    kl_good = float(klq + pr.ell[nk] @ p_used) if have_good else float("nan")
    if have_good:
        grad[k + 1] = pr.bound[nk] - kl_good
    freeze(p, grad, lams, kl_bads)
    return DualRepsResult(
        eta=float(eta), lam=float(np.sum(lams)), kappa=float(mult[nk]) if have_good else 0.0,
        weights=p, sample_kl=klq, kl_bad=float(np.min(kl_bads)) if k else float("nan"),
        kl_good=kl_good, dual_value=float(g),
        gradient=grad, active=act, iterations=its, status=status, solver=solver,
        effective_sample_size=effective_sample_size(p), lams=lams, kl_bads=kl_bads,
    )
