"""Dual REPS when its smooth dual has no valid stationary point: the primal in p.

:mod:`.dual_reps` solves the Dual REPS problem through the dual
``g = eta eps - sum_j s_j mu_j b_j + c log sum_i q_i exp(B_i / c)`` (math.md), which is
the dual only where ``c = eta - sum_j s_j mu_j > 0``. The Lagrangian

    L(p; eta, mu) = B.p - c KL(p || q) + eta eps - sum_j s_j mu_j b_j

is concave in p for c > 0 but convex for c < 0 (a repulsion active while the KL(p||q)
bound is slack, eta* = 0: then c = -lambda): its supremum over the simplex is at a
vertex and the dual function is, for every ``(eta, mu) >= 0``,

    g = eta eps - sum_j s_j mu_j b_j + c log sum_i q_i exp(B_i / c)        (c > 0)
    g = eta eps - sum_j s_j mu_j b_j + max_i (B_i + c log q_i)             (c <= 0)

(continuous at c = 0, where both are ``max_i B_i``). Every value of g is an upper bound
on the primal optimum (weak duality), but with the non-convex repulsive constraints
``KL(pi || p_bad,k) >= xi_k`` the smallest one may lie above it (a duality gap): there
is then no multiplier whose Lagrangian maximiser is the solution, and the dual cannot
give it. This module solves the primal directly instead:

    max_p  r.p   s.t.  p in the simplex,  KL(p || q) <= eps,
                       s_j (KL(p || q) + l_j.p - b_j) >= 0     (j = 1..J)

(standardised returns r, ``s_j = +1`` repulsive, ``-1`` attractive), in three steps:

1. **Bound.** The minimum of g over ``c <= 0`` is a linear program in
   ``(eta, mu, t)`` (HiGHS); unbounded means g -> -inf, a certificate that no feasible
   p exists. Its value, g at the REPS temperature (mu = 0) and g at the multipliers of
   the final solve are upper bounds on the optimum.
2. **Feasible start.** Candidates: q, the vertices inside the KL ball, and for each
   constraint the point of the ball that best satisfies it alone (maximising the
   convex ``KL + l.p`` over the ball is attained at an extreme point: the REPS
   solution for returns l on the sphere KL = eps, or a vertex; minimising it, for the
   attractor, is convex: ``p ~ q exp(-l / (1 + nu))``). If none satisfies every
   constraint, IPOPT maximises the smallest margin from the best of them (phase 1).
3. **Solve.** IPOPT (CasADi) on the primal from the feasible starts, each result
   checked for feasibility with the module's own KL; the best feasible point wins.

It is ``"optimal"`` when its expected return reaches the smallest upper bound (to
1e-9 of the return scale: the duality gap is closed, e.g. equal returns, where every
feasible p is optimal), otherwise ``"locally_optimal"`` (a KKT point of the primal,
feasible, with the gap to the bound reported through ``dual_value``). With one
repulsive constraint and no attractor the largest reachable ``KL(pi || p_bad)`` is
computed exactly, so "infeasible" is then certain; with several constraints the
phase-1 search is local and its failure is reported as such.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import casadi as ca
import numpy as np
from scipy.optimize import linprog

from promplan.solvers.policy_search._common import log_normalise, sample_kl
from promplan.solvers.policy_search.reps import solve_reps
from promplan.validation import FloatArray

__all__ = ["PrimalOutcome", "dual_function", "solve_dual_reps_primal"]

_IPOPT: dict[str, Any] = {
    "ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-11,
    "ipopt.acceptable_tol": 1e-9, "ipopt.max_iter": 500, "ipopt.bound_relax_factor": 0.0,
    "ipopt.bound_push": 1e-10, "ipopt.bound_frac": 1e-10,
}
# the NLP holds its constraints with this slack [nats], so that IPOPT's own tolerance
# cannot leave the returned point infeasible by the module's KL
_SLACK = 1e-9
# a margin this far below 0 [nats] counts as violated
_FEAS_TOL = 1e-9


def kl_slack(eps: float) -> float:
    """The slack [nats] kept inside ``KL(p||q) <= eps``: ``_SLACK``, or ``1e-6 eps`` when
    that is smaller, so that any ``eps > 0`` leaves a non-empty ball."""
    return min(_SLACK, 1e-6 * eps)


class PrimalOutcome(NamedTuple):
    """Result of :func:`solve_dual_reps_primal` (standardised units).

    ``weights (n,)`` feasible; ``multipliers (1 + J,)`` ``(eta, mu_1..J) >= 0`` of the
    primal KKT point (IPOPT's, in return-scale units); ``upper_bound`` the smallest
    dual value found (>= the optimum); ``optimal`` whether ``r.p`` reaches it;
    ``iterations`` IPOPT iterations over all solves.
    """

    weights: FloatArray
    multipliers: FloatArray
    upper_bound: float
    optimal: bool
    iterations: int


class Infeasible(NamedTuple):
    """No feasible point: ``certain`` (a dual certificate or the exact reachable
    extreme), the best margins ``(J,)`` found [nats] and a human-readable reason."""

    certain: bool
    margins: FloatArray
    reason: str


def dual_function(y: FloatArray, r: FloatArray, ell: FloatArray, sign: FloatArray,
                  bound: FloatArray, log_base: FloatArray, eps: float) -> float:
    """Dual REPS dual function at ``y = (eta, mu_1..J) >= 0`` for every sign of c.

    ``c > 0``: ``eta eps - s.mu.b + c logsumexp(log q + B / c)``; ``c <= 0``: the
    Lagrangian's supremum at a vertex, ``eta eps - s.mu.b + max_i (B_i + c log q_i)``.
    """
    sm = sign * y[1:]
    c = float(y[0] - np.sum(sm))
    b = r + sm @ ell
    base = float(y[0] * eps - sm @ bound)
    if c > 0:
        return base + c * log_normalise(log_base + b / c)[0]
    return base + float(np.max(b + c * log_base))


def _kl(p: FloatArray, log_base: FloatArray) -> float:
    return sample_kl(p, log_base)


def _margins(p: FloatArray, ell: FloatArray, sign: FloatArray, bound: FloatArray,
             log_base: FloatArray) -> FloatArray:
    """``s_j (KL(p||q) + l_j.p - b_j)`` (J,): >= 0 where constraint j holds [nats]."""
    m: FloatArray = sign * (_kl(p, log_base) + ell @ p - bound)
    return m


def _lp_bound(r: FloatArray, ell: FloatArray, sign: FloatArray, bound: FloatArray,
              log_base: FloatArray, eps: float) -> tuple[float, FloatArray] | None:
    """Minimum of the dual over ``c <= 0`` (an LP); None when it is unbounded below."""
    j = len(sign)
    # x = (eta, mu_1..J, t); rows: B_i + c log q_i - t <= 0 and c <= 0
    a_ub = np.hstack([log_base[:, None], (sign[:, None] * (ell - log_base[None, :])).T,
                      -np.ones((len(r), 1))])
    a_ub = np.vstack([a_ub, np.r_[1.0, -sign, 0.0]])
    b_ub = np.r_[-r, 0.0]
    cost = np.r_[eps, -sign * bound, 1.0]
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub,
                  bounds=[(0, None)] * (1 + j) + [(None, None)], method="highs")
    if res.status == 3:
        return None
    if res.status != 0:
        return np.inf, np.zeros(1 + j)
    return float(res.fun), np.asarray(res.x[:1 + j], dtype=float)


def _candidates(ell: FloatArray, sign: FloatArray, log_base: FloatArray,
                eps: float) -> tuple[list[FloatArray], bool]:
    """Start points in the KL ball, and whether the repulsive constraint's largest
    reachable value is among them exactly (one repulsive constraint, no attractor)."""
    n = len(log_base)
    q = np.exp(log_base)
    out = [q]
    inside = np.flatnonzero(-log_base <= eps)
    out += [np.eye(n)[i] for i in inside]
    exact = len(sign) == 1 and sign[0] > 0
    # REPS holds its KL to within its tol of the bound: aim a little inside the ball
    # (relative to eps: an absolute margin left nothing of a ball of eps <= 1e-8)
    inner = eps - 10.0 * kl_slack(eps)
    for lj, sj in zip(ell, sign, strict=True):
        if sj > 0:                               # maximise KL + l.p: sphere or vertex
            res = solve_reps(lj, inner, importance_weights=q)
            exact = exact and res.status == "optimal"      # on the sphere KL = eps
            out.append(np.array(res.weights))
        else:                                    # minimise KL + l.p: convex
            _, p = log_normalise(log_base - lj)
            out.append(p if _kl(p, log_base) <= inner else
                       np.array(solve_reps(-lj, inner, importance_weights=q).weights))
    return out, exact


class _Nlp:
    """The primal (or its phase-1 problem) as a CasADi NLP solved by IPOPT from starts.

    Variables ``x = (p (n), s)`` with p >= 0 as *variable bounds* (IPOPT's iterates stay
    strictly inside them, so ``p log p`` is always defined); constraints
    ``sum p = 1``, ``KL(p||q) <= eps - slack`` and ``margins - s >= 0`` (phase 1:
    maximise s <= 1e-6) or ``margins >= slack`` with s = 0 (the primal: maximise r.p).
    """

    def __init__(self, r: FloatArray | None, ell: FloatArray, sign: FloatArray,
                 bound: FloatArray, log_base: FloatArray, eps: float) -> None:
        n, j = len(log_base), len(sign)
        self.n, self.n_con, self.phase1 = n, j, r is None
        x = ca.SX.sym("x", n + 1)
        p, s = x[:n], x[n]
        kl = ca.sum1(p * (ca.log(p) - ca.DM(log_base)))
        margins = ca.DM(sign) * (kl + ca.mtimes(ca.DM(ell), p) - ca.DM(bound))
        g = ca.vertcat(ca.sum1(p), kl, margins - s)
        f = -s if r is None else -ca.dot(ca.DM(r), p)
        self.solver = ca.nlpsol("dual_reps_primal", "ipopt", {"x": x, "f": f, "g": g},
                                _IPOPT)
        s_hi = 1e-6 if r is None else 0.0
        s_lo = -np.inf if r is None else 0.0
        self.lbx = np.r_[np.zeros(n), s_lo]
        self.ubx = np.r_[np.full(n, np.inf), s_hi]
        self.lbg = np.r_[1.0, -np.inf, np.full(j, 0.0 if r is None else _SLACK)]
        self.ubg = np.r_[1.0, eps - kl_slack(eps), np.full(j, np.inf)]

    def solve(self, p0: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray, int]:
        """``(p, (eta, mu), iterations)`` from ``p0`` (mixed 1e-9 with q to be
        interior); the multipliers are 0 for the phase-1 problem or a failed solve, and
        a failed solve returns IPOPT's last iterate (the caller checks feasibility)."""
        start = np.r_[(1.0 - 1e-9) * p0 + 1e-9 * q, 0.0]
        sol = self.solver(x0=start, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg,
                          ubg=self.ubg)
        stats = self.solver.stats()
        its = int(stats.get("iter_count", 0))
        x = np.asarray(sol["x"], dtype=float).ravel()
        p = np.maximum(x[:self.n], 0.0)
        if not (np.all(np.isfinite(p)) and p.sum() > 0):
            return p0, np.zeros(1 + self.n_con), its
        p = p / p.sum()
        if self.phase1 or not stats.get("success", False):
            return p, np.zeros(1 + self.n_con), its
        lam = np.abs(np.asarray(sol["lam_g"], dtype=float).ravel())
        return p, np.r_[lam[1], lam[2:]], its


def solve_dual_reps_primal(
    r: FloatArray, ell: FloatArray, sign: FloatArray, bound: FloatArray,
    log_base: FloatArray, eps: float, reps_bound: float,
) -> PrimalOutcome | Infeasible:
    """Solve the standardised Dual REPS primal (see the module docstring).

    Parameters
    ----------
    r : (n,) array
        Standardised returns of the used samples (max 0).
    ell : (J, n) array
        Log-ratios ``log q - log p_x`` of the constraints.
    sign : (J,) array
        +1 repulsive (``KL(pi||p_bad,k) >= b``), -1 attractive (``<= b``).
    bound : (J,) array
        xi_k or epsilon_good [nats].
    log_base : (n,) array
        log q_i (finite).
    eps : float
        Bound on KL(p || q) [nats].
    reps_bound : float
        The episodic REPS dual value (g at mu = 0), an upper bound on the optimum.

    Returns
    -------
    PrimalOutcome, or Infeasible when no feasible point is found.
    """
    q = np.exp(log_base)
    lp = _lp_bound(r, ell, sign, bound, log_base, eps)
    cands, exact = _candidates(ell, sign, log_base, eps)
    margins = [_margins(p, ell, sign, bound, log_base) for p in cands]
    feasible = [p for p, m in zip(cands, margins, strict=True)
                if np.all(m >= -_FEAS_TOL) and _kl(p, log_base) <= eps]
    if lp is None:          # weak duality: g -> -inf bounds every feasible value
        return Infeasible(True, np.max(np.stack(margins), axis=0),
                          "the dual is unbounded below, a certificate that no weights "
                          "meet the constraints" + ("" if exact else
                                                    " (the values are the best of the "
                                                    "start points)"))
    iterations = 0
    if not feasible and not exact:
        best = int(np.argmax([float(np.min(m)) for m in margins]))
        p1, _, its = _Nlp(None, ell, sign, bound, log_base, eps).solve(cands[best], q)
        iterations += its
        m1 = _margins(p1, ell, sign, bound, log_base)
        cands.append(p1)
        margins.append(m1)
        if np.all(m1 >= -_FEAS_TOL) and _kl(p1, log_base) <= eps:
            feasible.append(p1)
    if not feasible:
        best_m = np.max(np.stack(margins), axis=0)
        reason = ("that is the largest value reachable within KL(p||q) <= epsilon"
                  if exact else "those are the best found by a local search (IPOPT "
                  "maximising the smallest margin), not a proof of infeasibility")
        return Infeasible(exact, best_m, reason)
    nlp = _Nlp(r, ell, sign, bound, log_base, eps)
    starts = sorted(feasible, key=lambda p: -float(p @ r))[:3]
    best_p: FloatArray = starts[0]
    best_y: FloatArray = np.zeros(1 + len(sign))
    for p0 in starts:
        p, y, its = nlp.solve(p0, q)
        iterations += its
        ok = np.all(_margins(p, ell, sign, bound, log_base) >= -_FEAS_TOL) and \
            _kl(p, log_base) <= eps
        if ok and float(p @ r) > float(best_p @ r):
            best_p, best_y = p, y
    ub = min(reps_bound, lp[0])
    if np.any(best_y > 0):
        ub = min(ub, dual_function(best_y, r, ell, sign, bound, log_base, eps))
    value = float(best_p @ r)
    return PrimalOutcome(best_p, best_y, ub, bool(value >= ub - 1e-9), iterations)
