"""CasADi/IPOPT formulations of the re-weighting duals: the cross-check and an option.

Each function takes the *standardised* problem the fast solvers use (advantages
``a_i <= 0`` in units of the return scale, ``log q_i`` of the base distribution) and
solves the same convex dual with IPOPT through ``casadi.Opti``, the log-sum-exp written
with ``casadi.logsumexp``. They are selected with ``solver="casadi"`` in
:func:`~promplan.solvers.policy_search.reps.solve_reps`,
:func:`~promplan.solvers.policy_search.contextual_reps.solve_contextual_reps` and
:func:`~promplan.solvers.policy_search.dual_reps.solve_dual_reps`. They are slower
(building and solving an NLP costs milliseconds; see docs/policy_search.md), which is
why ``"numeric"`` is the default.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from promplan.errors import NoSolutionFound, SolverError
from promplan.validation import FloatArray

__all__ = ["casadi_contextual_dual", "casadi_dual_reps_dual", "casadi_reps_eta"]

_OPTS: dict[str, Any] = {
    "ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-12,
    "ipopt.bound_relax_factor": 0.0, "ipopt.acceptable_tol": 1e-10, "ipopt.max_iter": 500,
}


def _finite(lb: FloatArray) -> tuple[FloatArray, np.ndarray]:
    used = np.isfinite(lb)
    return lb[used], used


def _solve(opti: ca.Opti, problem: str) -> tuple[ca.OptiSol, int]:
    opti.solver("ipopt", _OPTS)
    try:
        sol = opti.solve()
    except RuntimeError as exc:  # IPOPT failure: report it with its statistics
        stats = opti.stats()
        raise NoSolutionFound(problem, stats, f"IPOPT failed on {problem}: "
                              f"{stats.get('return_status')}") from exc
    return sol, int(sol.stats().get("iter_count", 0))


def casadi_reps_eta(a: FloatArray, log_base: FloatArray, epsilon: float) -> tuple[float, int]:
    """Minimise ``x eps + x logsumexp(log q + a / x)`` over ``x > 0`` with IPOPT.

    Returns the standardised temperature x (eta = x * scale) and IPOPT's iterations.
    """
    lb, used = _finite(log_base)
    opti = ca.Opti()
    x = opti.variable()
    opti.subject_to(x >= 1e-8)
    opti.set_initial(x, 1.0 / np.sqrt(2.0 * epsilon))
    opti.minimize(x * epsilon + x * ca.logsumexp(ca.DM(lb) + ca.DM(a[used]) / x))
    try:
        sol, its = _solve(opti, "episodic REPS dual")
    except NoSolutionFound:
        raise
    except Exception as exc:  # pragma: no cover - unexpected backend error
        raise SolverError(f"casadi failed on the REPS dual: {exc}") from exc
    return float(sol.value(x)), its


def casadi_contextual_dual(
    r: FloatArray, features: FloatArray, log_base: FloatArray, epsilon: float,
    x0: float, theta0: FloatArray,
) -> tuple[float, FloatArray, int]:
    """Minimise the contextual REPS dual over ``(x > 0, theta)`` with IPOPT.

    ``g = x eps + theta^T phi_bar + x logsumexp(log q + (r - Phi theta) / x)``,
    ``phi_bar = sum_i q_i phi_i``; r standardised returns ``(N,)``, Phi ``(N, k)``.
    Returns ``(x, theta (k,), iterations)``.
    """
    lb, used = _finite(log_base)
    phi = features[used]
    q = np.exp(lb)
    phi_bar = q @ phi
    opti = ca.Opti()
    x = opti.variable()
    theta = opti.variable(phi.shape[1])
    opti.subject_to(x >= 1e-8)
    opti.set_initial(x, x0)
    opti.set_initial(theta, theta0)
    adv = ca.DM(r[used]) - ca.mtimes(ca.DM(phi), theta)
    opti.minimize(x * epsilon + ca.dot(ca.DM(phi_bar), theta)
                  + x * ca.logsumexp(ca.DM(lb) + adv / x))
    sol, its = _solve(opti, "contextual REPS dual")
    return float(sol.value(x)), np.atleast_1d(np.asarray(sol.value(theta), dtype=float)), its


def casadi_dual_reps_dual(
    r: FloatArray, ell: FloatArray, sign: FloatArray, bound: FloatArray,
    log_base: FloatArray, epsilon: float,
) -> tuple[FloatArray, int]:
    """Minimise the Dual REPS dual over ``(eta, mu_1..J)`` with IPOPT.

    ``g = eta eps - sum_j s_j mu_j b_j + c logsumexp(log q + B / c)``,
    ``c = eta - sum_j s_j mu_j > 0``, ``B = r + sum_j s_j mu_j l_j``, ``eta, mu_j >= 0``, with
    ``s_j = +1`` for a repulsive constraint (b_j = xi_k) and ``-1`` for the attractive
    one (b_j = epsilon_good), standardised units (see
    :mod:`promplan.solvers.policy_search.dual_reps`); r, l ``(J, N)`` and log q on the
    used samples. Returns ``((eta, mu_1..J), iterations)``.
    """
    opti = ca.Opti()
    eta = opti.variable()
    mu = opti.variable(len(sign))
    sm = ca.DM(sign) * mu
    c = eta - ca.sum1(sm)
    b = ca.DM(r) + ca.mtimes(ca.DM(ell).T, sm)
    opti.subject_to(eta >= 0)          # a KKT point needs eta >= 0 (was unconstrained)
    opti.subject_to(mu >= 0)
    opti.subject_to(c >= 1e-8)
    opti.set_initial(eta, 1.0 / np.sqrt(2.0 * epsilon))
    opti.set_initial(mu, 0.0)
    opti.minimize(eta * epsilon - ca.dot(sm, ca.DM(bound))
                  + c * ca.logsumexp(ca.DM(log_base) + b / c))
    sol, its = _solve(opti, "Dual REPS dual")
    values = np.concatenate([[float(sol.value(eta))],
                             np.atleast_1d(np.asarray(sol.value(mu), dtype=float))])
    return values, its
