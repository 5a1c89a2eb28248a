"""A starting point for task-space via-points under joint limits: limit-aware IK.

The SQP of :func:`~promplan.solvers.constrained.condition_constrained` starts task-space
via-points from the mode of the task conditioning (Gauss-Newton on the posterior mode,
:func:`~promplan.solvers.constrained.viapoints.condition_task_via_points`), which knows
no limits. Far from the prior that mode leaves the joint range, and the restoration
steps from there can stall in a local minimum of the violation although the request is
feasible (measured: 11 of 12 reachable targets on the arm "not_converged" with the
position limits; one plain ``plan`` towards a task goal 0.5 m from the shoulder too).

Here each task point gets a configuration first: one close to the distribution's
marginal at its phase (Mahalanobis distance) that puts the frame on the point within the
joint range,

    min_q |L^-1 (q - q_bar)|^2   s.t.   p(q) = p*,   q_min <= q <= q_max,

with ``S = L L^T`` the marginal covariance of the configuration at that phase (a local
minimiser, the best of several starts: the problem is not convex). Each start gives two
candidates by a projected Levenberg-Marquardt method (bounded least squares, the
variables at a bound that the step pushes out are held): the start moved onto the
point (``min |p(q) - p*|^2``), and the end of a penalty path
(``min w |p(q) - p*|^2 + |L^-1 (q - q_bar)|^2`` for ``w = 1, 1e2, ..., 1e12``, each
warm-started) moved onto the point. Neither alone is enough (measured on the arm: the
path misses the point for 2 of 12 targets, the projection alone costs up to 1e5 times
more); the starts are the guess (the mode without limits), the marginal mean, the
middle of the range and seeded configurations spread over the range (other IK
branches). The distribution conditioned on the configurations (exact joint
observations) gives a mean that holds every task point inside the range at its
phase: the SQP starts there. (scipy's SLSQP fails on narrow marginals, "positive
directional derivative for linesearch", and its bounded least squares costs 0.3 ms an
iteration in Python overhead.)

:func:`joint_target_candidates` returns the configurations of every start, one per
IK branch (those closer than ``BRANCH_TOLERANCE`` to a configuration closer to the
marginal dropped), for the fallback of the constrained conditioning: the closest
configuration to the marginal need not be the cheapest to reach under velocity
limits (measured on arm7: a plan 37 times dearer through it than through another
branch).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy.linalg import solve_triangular

from promplan.deadline import Deadline, check_deadline
from promplan.solvers.linalg import cholesky
from promplan.validation import FloatArray

__all__ = ["joint_target_candidates", "joint_targets"]

#: Accepted distance of the frame from its point [m] (the SQP's tolerance is 1e-6).
POSITION_TOLERANCE = 1e-9
#: Penalty weights of the path to the constrained minimiser [1/m^2].
PENALTY_WEIGHTS = tuple(10.0 ** np.arange(0, 13, 2))
#: Seeded starts spread uniformly over the (finite) joint range, per point.
N_SPREAD = 5
#: Configurations of a point closer than this to a closer-to-the-marginal one (largest
#: joint difference [rad]) are the same IK branch (:func:`joint_target_candidates`;
#: measured on arm7: configurations 0.25 rad apart led the SQP to the same plan).
BRANCH_TOLERANCE = 0.3

Residual = Callable[[FloatArray], tuple[FloatArray, FloatArray]]


class _Frame:
    """``q -> (p(q) - p*, dp/dq (3, n))`` for one task point."""

    def __init__(self, robot: Any, frame: str | None, target: FloatArray) -> None:
        from promplan.geometry.kinematics import FramePosition

        self.position = FramePosition(robot, frame)
        self.target = target

    def __call__(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        p, J = self.position(q)
        return p - self.target, J


def _bounded_least_squares(fun: Residual, q: FloatArray, lower: FloatArray,
                           upper: FloatArray, iterations: int, tolerance: float
                           ) -> FloatArray:
    """Projected Levenberg-Marquardt: ``min |r(q)|^2`` over ``lower <= q <= upper``.

    Each step solves ``(J_F^T J_F + mu I) dq_F = -J_F^T r`` on the free variables F
    (those not at a bound that the gradient pushes against), clipped into the range;
    accepted when ``|r|`` falls (mu / 3), else mu x 10. Stops at ``|r| <= tolerance``,
    after ``iterations`` evaluations, when mu exceeds 1e12 or a step lowers ``|r|^2``
    by at most 1e-12 of itself (stationary).
    """
    q = np.clip(q, lower, upper)
    r, J = fun(q)
    cost = float(r @ r)
    mu = 1e-3 * max(float(np.einsum("ij,ij->", J, J)), 1e-12)
    for _ in range(iterations):
        if cost <= tolerance**2 or mu > 1e12:
            break
        g = J.T @ r
        free = ~(((q <= lower) & (g > 0)) | ((q >= upper) & (g < 0)))
        if not free.any():
            break
        JF = J[:, free]
        step = np.zeros_like(q)
        step[free] = -np.linalg.solve(JF.T @ JF + mu * np.eye(int(free.sum())), g[free])
        cand = np.clip(q + step, lower, upper)
        r_c, J_c = fun(cand)
        cost_c = float(r_c @ r_c)
        if cost_c < cost:
            settled = cost - cost_c <= 1e-12 * cost
            q, r, J, cost, mu = cand, r_c, J_c, cost_c, mu / 3.0
            if settled:
                break
        else:
            mu *= 10.0
    return q


def _point_solutions(frame: _Frame, q_bar: FloatArray, L: FloatArray, lower: FloatArray,
                     upper: FloatArray, starts: Sequence[FloatArray]
                     ) -> list[tuple[float, FloatArray]]:
    """The configurations on the point over two candidates per start (module
    docstring), ``(|L^-1 (q - q_bar)|^2, q)`` by increasing cost (stable: among equal
    costs the first found first), those within ``BRANCH_TOLERANCE`` of a cheaper one
    dropped; empty when no start reaches the point."""
    L_inv = solve_triangular(L, np.eye(L.shape[0]), lower=True)
    found: list[tuple[float, FloatArray]] = []

    def project(q: FloatArray) -> None:
        q = _bounded_least_squares(frame, q, lower, upper, 100, 1e-12)
        if not np.all(np.isfinite(q)) or np.abs(frame(q)[0]).max() > POSITION_TOLERANCE:
            return
        u = L_inv @ (q - q_bar)
        found.append((float(u @ u), q))

    for q0 in starts:
        project(q0)
        q = q0
        for w in PENALTY_WEIGHTS:
            root = np.sqrt(w)

            def penalised(q: FloatArray, root: float = root) -> tuple[FloatArray, FloatArray]:
                r, J = frame(q)
                return (np.concatenate([root * r, L_inv @ (q - q_bar)]),
                        np.vstack([root * J, L_inv]))

            q = _bounded_least_squares(penalised, q, lower, upper, 30, 0.0)
        project(q)
    distinct: list[tuple[float, FloatArray]] = []
    for cost, q in sorted(found, key=lambda item: item[0]):
        if all(np.abs(q - other).max() > BRANCH_TOLERANCE for _, other in distinct):
            distinct.append((cost, q))
    return distinct


def _configurations(constraint: Any, mean: FloatArray, cov: FloatArray, lower: FloatArray,
                    upper: FloatArray, guess: FloatArray | None,
                    deadline: Deadline | None = None) -> list[list[FloatArray]] | None:
    """Per task point, its distinct configurations on the point in the range, the
    closest to the marginal first (:func:`_point_solutions` over the starts of the
    module docstring); None when no start reaches one point. ``deadline`` is checked
    before every point's IK (stage ``"task IK point k"``)."""
    H = constraint.design  # (K, n, M)
    Q_bar = constraint.joints(mean)
    Q_guess = None if guess is None else constraint.joints(guess)
    finite = np.isfinite(lower) & np.isfinite(upper)
    lo, hi = np.where(finite, lower, 0.0), np.where(finite, upper, 0.0)  # (no inf - inf)
    mid = 0.5 * (lo + hi)
    spread = np.random.default_rng(0).uniform(size=(N_SPREAD, mid.size))
    spread = lo + spread * (hi - lo)
    out = []
    for k, point in enumerate(constraint.points):
        check_deadline(deadline, f"task IK point {k + 1}")
        S = H[k] @ cov @ H[k].T
        L = cholesky(S).L  # (jittered when an exact joint via-point pins the phase)
        first = () if Q_guess is None else (Q_guess[k],)
        starts = [np.clip(q, lower, upper) for q in (*first, Q_bar[k], mid, *spread)]
        frame = _Frame(constraint.robot, point.frame, np.asarray(point.position))
        solutions = _point_solutions(frame, Q_bar[k], L, lower, upper, starts)
        if not solutions:
            return None
        out.append([q for _, q in solutions])
    return out


def joint_targets(constraint: Any, mean: FloatArray, cov: FloatArray, lower: FloatArray,
                  upper: FloatArray, guess: FloatArray | None = None,
                  deadline: Deadline | None = None) -> FloatArray | None:
    """Configurations at the task points' phases, in the joint range, on the points.

    Parameters
    ----------
    constraint : TaskViaPointConstraint
        The task points (phases, positions, frames) and the robot.
    mean : (M,) array
        Parameter mean of the distribution (joint via-points conditioned on).
    cov : (M, M) array
        Its covariance.
    lower, upper : (n,) arrays [rad]
        Joint position range (``-inf`` / ``inf`` where unbounded).
    guess : (M,) array, optional
        Parameters whose configurations are tried first, e.g. the mode of the task
        conditioning without limits.
    deadline : Deadline, optional
        Checked before every task point's IK (raises ``DeadlineReached``).

    Returns
    -------
    (K, n) array or None
        ``Q[k]``: a configuration close to the marginal at point k's phase
        (Mahalanobis; the best over the starts, the problem is not convex) that puts
        the frame on the point within the range; None when no start reaches one point.
    """
    per_point = _configurations(constraint, mean, cov, lower, upper, guess, deadline)
    return None if per_point is None else np.array([qs[0] for qs in per_point])


def joint_target_candidates(constraint: Any, mean: FloatArray, cov: FloatArray,
                            lower: FloatArray, upper: FloatArray,
                            guess: FloatArray | None = None,
                            deadline: Deadline | None = None) -> list[FloatArray]:
    """Configurations at the task points' phases on distinct IK branches.

    The configurations :func:`joint_targets` chooses among (every start's local
    minimiser on the point within the range), those within ``BRANCH_TOLERANCE`` [rad]
    of a closer one dropped: other IK solutions of the same task points (the elbow or
    the shoulder turned the other way), which a plan that must also meet velocity
    limits can find far cheaper to reach than the closest one.

    Parameters
    ----------
    constraint, mean, cov, lower, upper, guess, deadline
        As for :func:`joint_targets`.

    Returns
    -------
    list of (K, n) arrays [rad]
        Candidate j holds, for every point, its j-th closest configuration (Mahalanobis,
        as in :func:`joint_targets`; the last one of a point with fewer), so the first
        is :func:`joint_targets`' answer. At most ``2 (N_SPREAD + 3)`` candidates (two
        per start); empty when no start reaches one point.
    """
    per_point = _configurations(constraint, mean, cov, lower, upper, guess, deadline)
    if per_point is None:
        return []
    count = max(len(qs) for qs in per_point)
    return [np.array([qs[min(j, len(qs) - 1)] for qs in per_point]) for j in range(count)]
