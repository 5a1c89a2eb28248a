"""One call: condition a ProMP on via-points, then constrain it (the public entry point).

``condition_constrained(promp, via_points=..., limits=..., walls=..., clearance=...,
alpha=...)`` does math.md's "Constrained conditioning (the QP)":

1. condition on the joint-space via-points (exact and noisy observations): mu',
   Sigma';
2. factor Sigma' (its symmetric square root on the directions with variance: the
   directions an exact via-point conditioned away are dropped, so the mean cannot move
   along them; "no variance" relative to the prior's) and build the rows: via-point
   equalities, joint position / velocity / acceleration limits and walls at every step
   of the phase grid, clearance and task-space via-points (nonlinear, re-linearised by
   the SQP). Task-space points are equalities of the SQP in Sigma''s metric, started
   from the mode of the task conditioning (linearised and iterated) and from IK
   configurations (the better local optimum is kept); the returned covariance Sigma_t
   is Sigma' conditioned on the task rows linearised at the returned mean, and the
   chance tightening is re-solved until it is Sigma_t's;
3. with an ``alpha`` in (0, 0.5), tighten every limit and clearance row by
   ``kappa sigma`` (``kappa = z_{1-alpha}``, ``sigma`` the row's standard deviation
   under the returned covariance; for clearance a function of the plan, linearised
   with its gradient);
4. solve the whitened QP / SQP; return a **new** ProMP with the mean moved to the
   solution and the covariance Sigma' kept, so that each (linear) limit holds with
   probability >= 1 - alpha under the returned distribution (exactly for linear rows;
   to first order for clearance);
5. with ``limits_along`` (the default), check the returned ProMP's limits between the
   grid phases, add the phases where they are exceeded to the grid and re-solve
   (:mod:`~promplan.solvers.constrained.limits_along`), so that they hold along the
   whole movement, not only on the grid.

Covariance choice: the conditioned Sigma' is kept, not shrunk (Frank et al. also
optimise a Cholesky factor of the covariance; see ``promplan.solvers.constrained.ipopt``
for that objective). When the tightening cannot be met with Sigma' (a limit band
narrower than ``2 kappa sigma_t``), the status is "infeasible" and the conflict names
the limit row.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy.stats import norm

from promplan.deadline import Deadline, check_deadline
from promplan.errors import DeadlineReached, InvalidInputError
from promplan.solvers.constrained.limits import (
    LIMIT_TOLERANCE,
    JointLimits,
    Wall,
    limit_blocks,
    wall_blocks,
)
from promplan.solvers.constrained.limits_along import (
    limit_check_grid,
    solve_with_limits_along,
)
from promplan.solvers.constrained.problem import (
    ConstrainedProblem,
    ConstraintBlock,
    NonlinearConstraint,
    whitening_factor,
)
from promplan.solvers.constrained.refinement import solve_with_refinement
from promplan.solvers.constrained.result import ConstrainedResult, Timings, WarmStart
from promplan.solvers.constrained.sqp import SolveOutcome, SQPOptions
from promplan.solvers.constrained.task_start import (
    joint_target_candidates,
    joint_targets,
)
from promplan.solvers.constrained.viapoints import (
    TaskViaPoint,
    TaskViaPointConstraint,
    condition_task_via_points,
    via_point_blocks,
)
from promplan.validation import (
    FloatArray,
    as_array,
    check_choice,
    check_int,
    describe,
    freeze,
)

__all__ = ["condition_constrained", "kappa_from_alpha", "phase_grid"]


ALPHA_RANGE = "a finite number in (0, 0.5)"
"""What ``alpha`` must be (:func:`kappa_from_alpha`)."""


def kappa_from_alpha(alpha: float | None) -> float:
    """``z_{1-alpha}`` (0 for ``alpha=None``: constraints on the mean only).

    Only ``alpha < 0.5`` is a chance constraint this solver can honour: the tightened
    row ``a^T mu + kappa |L^T a| <= b`` is a second-order cone (convex) for
    ``kappa >= 0``; for ``alpha > 0.5`` (``kappa < 0``) the term ``kappa |L^T a|`` is
    concave and the constraint non-convex (it asks the mean to be *outside* the limit
    by up to ``|kappa| sigma``, a union of regions), and ``alpha = 0.5`` is
    ``alpha=None`` (kappa 0). Rather than treat them as 0.5 silently, they are refused.

    Raises
    ------
    InvalidInputError
        alpha not a finite number in the open interval (0, 0.5) (argument ``"alpha"``).
    """
    if alpha is None:
        return 0.0
    try:
        a = float(alpha)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError("alpha", ALPHA_RANGE, describe(alpha)) from exc
    if not (np.isfinite(a) and 0.0 < a < 0.5):
        why = (" (alpha >= 0.5 would loosen the limits: a non-convex chance constraint; "
               "use alpha=None for constraints on the mean)") if np.isfinite(a) and \
            0.5 <= a < 1.0 else ""
        raise InvalidInputError("alpha", ALPHA_RANGE + why, repr(alpha))
    return float(norm.ppf(1.0 - a))


def phase_grid(steps: Any) -> FloatArray:
    """A phase grid: an int n gives ``linspace(0, 1, n)``; an array is validated in [0, 1]."""
    if isinstance(steps, (int, np.integer)) and not isinstance(steps, bool):
        return np.linspace(0.0, 1.0, check_int("steps", steps, low=2))
    x = as_array("steps", steps, (None,))
    if x.size < 1 or x.min() < 0 or x.max() > 1:
        raise InvalidInputError("steps", "an int >= 2 or phases in [0, 1]", describe(steps))
    return x


def _split_via_points(promp: Any, via_points: Any) -> tuple[list[Any], list[TaskViaPoint]]:
    from promplan.solvers.promp import Observation

    if via_points is None:
        via_points = ()
    elif isinstance(via_points, (Observation, TaskViaPoint)):
        via_points = (via_points,)
    if not isinstance(via_points, Sequence):
        raise InvalidInputError("via_points", "a sequence of Observation / TaskViaPoint",
                                describe(via_points))
    joint, task = [], []
    for i, vp in enumerate(via_points):
        if isinstance(vp, Observation):
            d = promp.n_dofs
            if vp.dofs is None and vp.size != d:  # (as stack_observations names it)
                raise InvalidInputError(f"via_points[{i}].value", f"shape ({d},) (all DoFs)",
                                        f"shape ({vp.size},)")
            if vp.dofs is not None and max(vp.dofs) >= d:
                raise InvalidInputError(f"via_points[{i}].dofs", f"DoF indices in [0, {d - 1}]",
                                        repr(vp.dofs))
            joint.append(vp)
        elif isinstance(vp, TaskViaPoint):
            task.append(vp)
        else:
            raise InvalidInputError(f"via_points[{i}]", "an Observation or a TaskViaPoint",
                                    describe(vp))
    return joint, task


def _start_from_ik(cond: Any, task: TaskViaPointConstraint, limits: JointLimits | None,
                   guess: FloatArray, deadline: Deadline | None
                   ) -> tuple[FloatArray, FloatArray] | None:
    """The mean conditioned on the task points' IK configurations
    (:func:`~promplan.solvers.constrained.task_start.joint_targets`: limit-aware with
    ``limits``, unbounded without) and the covariance linearised there; None when the
    IK finds none."""
    from promplan.solvers.promp import Observation

    n = cond.n_dofs
    lo, hi = ((np.full(n, -np.inf), np.full(n, np.inf)) if limits is None
              else limits.position_bounds(n))
    Q = joint_targets(task, np.asarray(cond.mean), np.asarray(cond.cov), lo, hi, guess,
                      deadline)
    if Q is None:
        return None
    at_ik = cond.condition([Observation(pt.phase, q) for pt, q in zip(task.points, Q,
                                                                      strict=True)])
    v, cov, _ = condition_task_via_points(np.asarray(cond.mean), np.asarray(cond.cov), task,
                                          iterations=1, start=np.asarray(at_ik.promp.mean),
                                          deadline=deadline)
    return v, cov


#: Limit-feasible starts of the fallback (one per IK branch) the SQP runs from at most:
#: the default of ``condition_constrained(fallback_starts=...)``.
FALLBACK_STARTS = 4


def _budget_before(deadline: Deadline | None, reserve: float) -> Deadline | None:
    """``deadline`` moved ``reserve`` [s] earlier (the time kept for the work after an
    optional step), the same kind of deadline; None stays None."""
    return None if deadline is None else dataclasses.replace(deadline, at=deadline.at - reserve)


def _starts_within_limits(cond: Any, task: TaskViaPointConstraint, limits: JointLimits,
                          phase: FloatArray, mode: FloatArray, factor: FloatArray,
                          deadline: Deadline | None, reserve: float
                          ) -> list[tuple[float, FloatArray]]:
    """Starts that meet every limit on ``phase`` and every task point, one per IK
    branch: the most likely mean through the branch's configurations of the task
    points (:func:`~promplan.solvers.constrained.task_start.joint_target_candidates`,
    limit-aware, the first seeded with the task ``mode``) under the limits (the linear
    constrained conditioning, a QP).

    Returns ``(|z|^2, v)`` by increasing ``|z|^2``, the start's objective in the SQP's
    whitened coordinates (``v = mean + factor z``: the cost of the configurations and
    of meeting the limits through them); the branches whose QP is not solved are left
    out (empty when the IK finds none). The first branch's QP runs under ``deadline``
    (a DeadlineReached propagates); the others under it moved ``reserve`` [s] earlier,
    and the screening stops when that passes.
    """
    from promplan.solvers.promp import Observation

    mean, cov = np.asarray(cond.mean), np.asarray(cond.cov)
    lo, hi = limits.position_bounds(cond.n_dofs)
    out = []
    for j, Q in enumerate(joint_target_candidates(task, mean, cov, lo, hi, mode, deadline)):
        budget = deadline if j == 0 else _budget_before(deadline, reserve)
        try:
            check_deadline(budget, f"fallback screening {j + 1}")
            through = condition_constrained(
                cond, via_points=[Observation(pt.phase, q) for pt, q in zip(task.points, Q,
                                                                           strict=True)],
                limits=limits, steps=phase, deadline=budget, limits_along=False)
        except DeadlineReached:
            if j == 0:
                raise
            break
        if through.status == "solved":
            v = np.asarray(through.promp.mean)
            z, *_ = np.linalg.lstsq(factor, v - mean, rcond=None)
            out.append((float(z @ z), v))
    return sorted(out, key=lambda item: item[0])


def _solve_from_limits(s: _Setup, cond: Any, task: TaskViaPointConstraint,
                       limits: JointLimits, phase: FloatArray, mode: FloatArray,
                       build: Callable[[tuple[FloatArray, FloatArray]], ConstrainedProblem],
                       reserve: float
                       ) -> tuple[tuple[ConstrainedProblem, SolveOutcome, FloatArray] | None,
                                  int, int]:
    """The fallback of a task request whose other starts end ``not_converged``: the
    SQP from the limit-feasible starts of :func:`_starts_within_limits`, the cheapest
    first, at most ``s.fallback_starts`` of them; the best outcome (:func:`_better`:
    solved first, then the lower objective) with its problem and start covariance
    (the covariance linearised at the start), or None without a start; and the SQP's
    iteration and QP counts.

    The IK start conditions on configurations without the limits, and with velocity
    limits its restoration can stall although the request is feasible (measured: 4 of
    5 such reachable targets on the arm at 80-99 % of its reach end solved from here).
    One IK branch is not enough: the configuration closest to the prior can be by far
    the dearest to reach within the velocity limits (arm7, a goal at 31 % of its
    reach: 43030 through the closest configuration, 1158.7 through another branch;
    at 99 %: 1.80e6 -> 1052.9 and 118834 -> 1236.5), and the cheapest start need not
    end best (a goal at 39 %: 1772 from the cheapest, 621 from the second), so every
    one of the ``s.fallback_starts`` is run. Deadline: the first start runs under
    ``s.deadline`` (as the one fallback start did before); the others under it
    ``reserve`` [s] earlier (the time kept for what follows, an estimate: twice the
    grid's solve before the fallback, or the longest fallback solve so far if longer),
    and they stop when that passes instead of raising, so that an optional start does
    not turn a plan found within the deadline into a DeadlineReached (unless the work
    after the fallback outlasts the estimate).
    """
    mean, cov = np.asarray(cond.mean), np.asarray(cond.cov)
    starts = _starts_within_limits(cond, task, limits, phase, mode, s.factor, s.deadline,
                                   reserve)
    best: tuple[ConstrainedProblem, SolveOutcome, FloatArray] | None = None
    iterations = qp_solves = 0
    for j, (_, v) in enumerate(starts[:s.fallback_starts]):
        budget = s.deadline if j == 0 else _budget_before(s.deadline, reserve)
        t = time.perf_counter()
        try:
            check_deadline(budget, f"fallback start {j + 1}")
            _, cov_v, _ = condition_task_via_points(mean, cov, task, iterations=1, start=v,
                                                    deadline=budget)
            problem = build((v, cov_v))
            out = solve_with_refinement(problem, options=s.options, deadline=budget)
        except DeadlineReached:
            if j == 0:
                raise
            break
        reserve = max(reserve, time.perf_counter() - t)
        iterations, qp_solves = iterations + out.iterations, qp_solves + out.qp_solves
        if best is None or _better(out, best[1]):
            best = (problem, out, cov_v)
    return best, iterations, qp_solves


def _within_range(promp: Any, v: FloatArray, limits: JointLimits, phase: FloatArray,
                  tol: float) -> bool:
    """The mean trajectory of parameters ``v`` within the position limits on ``phase``."""
    Y = promp.with_params(v, promp.cov).mean_trajectory(phase)
    lo, hi = limits.position_bounds(promp.n_dofs)
    return bool(np.all(lo - tol <= Y) and np.all(hi + tol >= Y))


def _task_starts(cond: Any, task: TaskViaPointConstraint, limits: JointLimits | None,
                 phase: FloatArray, tol: float, deadline: Deadline | None
                 ) -> tuple[list[tuple[FloatArray, FloatArray]], FloatArray]:
    """Start candidates ``(v, Sigma_t)`` of the SQP with task via-points, and the mode
    of the task conditioning (the fallback's IK seed, :func:`_solve_from_limits`).

    The mode of the task conditioning (Gauss-Newton from the joint-conditioned mean)
    and the mean conditioned on IK configurations of the task points (limit-aware with
    limits, unbounded without); the SQP runs from each and the better local optimum is
    kept. (QA: without limits only the mode was tried, a local optimum 2.2 times
    worse, 722.04 against 324.02, while the same request with non-binding position
    limits started from the IK and found 324.02.) A mode outside the position limits
    is no candidate: the restoration from there stalls (11 of 12 reachable targets
    "not_converged" from a narrow prior; 100 iterations each), and the IK start is its
    limit-aware replacement.
    """
    mean, cov = np.asarray(cond.mean), np.asarray(cond.cov)
    mode, cov_mode, _ = condition_task_via_points(mean, cov, task, deadline=deadline)
    out = []
    if limits is None or _within_range(cond, mode, limits, phase, tol):
        out.append((mode, cov_mode))
    ik = _start_from_ik(cond, task, limits, mode, deadline)
    if ik is not None and not (out and np.allclose(
            ik[0], mode, rtol=0.0, atol=1e-9 * (1.0 + float(np.abs(mode).max())))):
        out.append(ik)
    return out or [(mode, cov_mode)], mode


def _task_covariance(cond: Any, task: TaskViaPointConstraint, v: FloatArray) -> FloatArray:
    """The joint-conditioned covariance conditioned on the task rows linearised at v
    (the returned mean): zero variance of the task points to first order there."""
    _, cov, _ = condition_task_via_points(np.asarray(cond.mean), np.asarray(cond.cov), task,
                                          iterations=1, start=v)
    return cov


#: Re-solves of the chance-tightened problem with the tightening of the covariance at
#: the last solution (task via-points; the covariance depends on where it is linearised).
TIGHTENING_ROUNDS = 5
#: Change of a row's standard deviation accepted between the tightening solved with and
#: the returned covariance's, relative to it (a violation probability off by at most
#: ``phi(kappa) kappa TIGHTENING_RTOL``, below 2.5e-4 for every alpha).
TIGHTENING_RTOL = 1e-3


def _tightening_gap(problem: ConstrainedProblem, T: FloatArray, v: FloatArray) -> float:
    """Largest change of a chance row's tightening ``kappa |a^T T|`` [its units] when
    ``problem``'s tightening factor is replaced by ``T`` (linear rows, and the
    nonlinear rows linearised at v), beyond ``TIGHTENING_RTOL`` of the new one."""
    T0 = problem.tightening_factor
    gap = 0.0
    rows = [b.A for b in problem.blocks if b.chance]
    for nl in problem.nonlinear:
        if nl.chance:
            rows.append(np.asarray(nl.evaluate(v).jacobian))
    for A in rows:
        if A.size:
            new = np.linalg.norm(A @ T, axis=1)
            d = np.abs(new - np.linalg.norm(A @ T0, axis=1)) - TIGHTENING_RTOL * new
            gap = max(gap, float(d.max()))
    return problem.kappa * gap


def _better(out: SolveOutcome, than: SolveOutcome) -> bool:
    """``out`` preferred to ``than``: solved over anything else, then the lower
    objective ``|z|^2`` (the same metric for every start)."""
    if (out.status == "solved") != (than.status == "solved"):
        return out.status == "solved"
    return out.status == "solved" and float(out.z @ out.z) < float(than.z @ than.z)


def _retighten(problem: ConstrainedProblem, out: SolveOutcome, cond: Any,
               task: TaskViaPointConstraint,
               build: Callable[[tuple[FloatArray, FloatArray]], ConstrainedProblem],
               reference: float, tol: float, options: SQPOptions | None,
               deadline: Deadline | None
               ) -> tuple[ConstrainedProblem, SolveOutcome, FloatArray, int, int]:
    """The covariance conditioned on the task rows linearised at the solution, and the
    chance tightening made consistent with it.

    The task-conditioned covariance depends on where the task rows are linearised: the
    one of the SQP's start is not the one of the returned mean (QA: a task point kept
    an end-effector std of [4.4, 1.7, 10.3] mm there). With a chance level the
    tightening of the rows depends on it in turn: the problem is re-solved,
    warm-started, with the tightening of the covariance at the last solution until it
    changes no chance row by more than ``tol`` + ``TIGHTENING_RTOL`` of its standard
    deviation (at most ``TIGHTENING_ROUNDS``
    re-solves; else "not_converged").

    Returns
    -------
    problem, out, cov, iterations, qp_solves
        The last problem solved, its outcome, the covariance at ``out.v`` and the
        re-solves' counts.
    """
    iterations = qp_solves = 0
    for round_ in range(TIGHTENING_ROUNDS + 1):
        cov = _task_covariance(cond, task, out.v)
        if problem.kappa == 0.0 or out.status != "solved":
            break
        gap = _tightening_gap(problem, whitening_factor(cov, reference=reference), out.v)
        if gap <= tol:
            break
        if round_ == TIGHTENING_ROUNDS:
            out = out._replace(status="not_converged", message=(
                f"the chance tightening under the covariance at the solution still moves "
                f"by {gap:.3g} after {TIGHTENING_ROUNDS} re-solves"))
            break
        check_deadline(deadline, f"task covariance round {round_ + 1}")
        problem = build((np.asarray(out.v), cov))
        out = solve_with_refinement(problem, options=options, warm_start=out.warm_start,
                                    deadline=deadline)
        iterations, qp_solves = iterations + out.iterations, qp_solves + out.qp_solves
    return problem, out, cov, iterations, qp_solves

@dataclasses.dataclass(frozen=True)
class _Setup:
    """What the solves on every limit grid share (:func:`_solve_on_grid`)."""

    promp: Any  # the prior
    cond: Any  # conditioned on the joint-space via-points
    mean: FloatArray  # cond's mean
    factor: FloatArray  # whitening factor of cond's covariance
    reference: float  # largest prior variance: the round-off scale
    via_blocks: tuple[ConstraintBlock, ...]
    nonlinear: tuple[NonlinearConstraint, ...]  # clearance (+ the task points)
    task: TaskViaPointConstraint | None
    via_phases: FloatArray  # (k,): the limits also hold there
    limits: JointLimits | None
    walls: tuple[Wall, ...]
    kappa: float
    tolerance: float
    options: SQPOptions | None
    covariance: str
    scale_steps: int
    deadline: Deadline | None
    fallback_starts: int  # (condition_constrained's)


def _solve_on_grid(s: _Setup, grid: FloatArray, warm_start: WarmStart | None
                   ) -> ConstrainedResult:
    """The constrained conditioning with the limits and walls on ``grid`` (and the
    via-point phases): the steps 2 to 4 of the module docstring."""
    t0 = time.perf_counter()
    # Limits also hold at the via-point phases (an exact via-point outside a limit is then
    # an infeasibility, not a plan that violates between two grid steps).
    phase = np.union1d(grid, s.via_phases) if s.via_phases.size else grid
    cond, mean, reference, deadline = s.cond, s.mean, s.reference, s.deadline
    starts: list[tuple[FloatArray, FloatArray] | None] = [None]
    mode: FloatArray | None = None  # (of the task conditioning, when computed)
    if s.task is not None:
        # The mean moves in the metric of the joint-conditioned covariance with the task
        # points as nonlinear equalities (re-linearised by the SQP), from the mode of the
        # task conditioning and from IK configurations (both, with or without limits:
        # the better local optimum is kept); a covariance conditioned on one
        # linearisation would tie the mean to that linearisation's tangent space (QA:
        # limits then "infeasible" for reachable targets). The chance constraints and
        # the returned covariance are the ones conditioned on the task rows linearised
        # at the returned mean.
        starts = [(mean, np.asarray(cond.cov))]
        if not s.task.proven_conflicts(s.tolerance):  # (else the SQP reports them at once)
            task_starts, mode = _task_starts(cond, s.task, s.limits, phase, s.tolerance,
                                             deadline)
            starts = list(task_starts)
            if warm_start is not None:  # (the warm start is where the SQP starts)
                starts = starts[:1]
    blocks = [*s.via_blocks]
    if s.limits is not None:
        blocks += limit_blocks(s.promp, s.limits, phase)
    blocks += wall_blocks(s.promp, s.walls, phase)
    kappa, options = s.kappa, s.options
    t1 = time.perf_counter()

    def build(at: tuple[FloatArray, FloatArray] | None) -> ConstrainedProblem:
        """The problem started at ``at = (v, Sigma_t)`` (tightened under Sigma_t)."""
        tightening = start = None
        if at is not None:
            tightening = whitening_factor(at[1], reference=reference)
            start, *_ = np.linalg.lstsq(s.factor, at[0] - mean, rcond=None)
        problem = ConstrainedProblem(mean, s.factor, tuple(blocks), s.nonlinear, kappa,
                                     tightening, start)
        # Constraints that compute less when told the tightening (RobotClearance:
        # distance Jacobians only for the pairs that can enter the QP).
        return dataclasses.replace(problem, nonlinear=tuple(
            nl.with_tightening(kappa, problem.tightening_factor)
            if hasattr(nl, "with_tightening") else nl for nl in problem.nonlinear))

    iterations = qp_solves = 0
    chosen: tuple[ConstrainedProblem, SolveOutcome, FloatArray | None] | None = None
    for at in starts:
        problem = build(at)
        out = solve_with_refinement(problem, options=options, warm_start=warm_start,
                                    deadline=deadline)
        iterations, qp_solves = iterations + out.iterations, qp_solves + out.qp_solves
        if chosen is None or _better(out, chosen[1]):
            chosen = (problem, out, None if at is None else at[1])
    if chosen is None:  # (starts is never empty)
        raise RuntimeError("no start candidate")
    if (s.task is not None and s.limits is not None and warm_start is None
            and s.fallback_starts > 0 and chosen[1].status == "not_converged"):
        if mode is None:
            mode, _, _ = condition_task_via_points(mean, np.asarray(cond.cov), s.task,
                                                   deadline=deadline)
        # The time kept for the work after the fallback's optional starts (the
        # re-tightening, and the rounds of limits along the path, each re-solving
        # warm-started from the task starts): twice this grid's whole solve so far, an
        # estimate. (One regular start's solve was too little: QA, arm7 at 31 % of
        # reach, a deadline of 6 s: three limit rounds after the fallback took 1.2 s,
        # more than the 1.1-1.4 s kept, and a plan found in time was lost.)
        fallback, its, solves = _solve_from_limits(
            s, cond, s.task, s.limits, phase, mode, build, 2.0 * (time.perf_counter() - t0))
        iterations, qp_solves = iterations + its, qp_solves + solves
        if fallback is not None and _better(fallback[1], chosen[1]):
            chosen = fallback
    problem, out, cov_t = chosen
    if s.task is not None and out.status in ("solved", "not_converged"):
        problem, out, cov_t, its, solves = _retighten(
            problem, out, cond, s.task, build, reference, s.tolerance, options, deadline)
        iterations, qp_solves = iterations + its, qp_solves + solves
    scale = 1.0
    if s.covariance == "scale" and kappa > 0 and out.status != "solved":
        # Largest s in (0, 1) for which the tightening kappa s sigma can be met; the
        # mean's objective is unchanged by s (a constant factor), only the tightening.
        lo, hi, best = 0.0, 1.0, None
        for step in range(1, s.scale_steps + 1):
            check_deadline(deadline, f"covariance scale step {step}")
            mid = 0.5 * (lo + hi)
            trial = solve_with_refinement(
                dataclasses.replace(problem, kappa=kappa * mid),
                options=options, warm_start=out.warm_start if best is None else best.warm_start,
                deadline=deadline)
            iterations += trial.iterations
            qp_solves += trial.qp_solves
            if trial.status == "solved":
                lo, best = mid, trial
            else:
                hi = mid
        if best is not None:
            out, scale = best, lo
            if s.task is not None:
                cov_t = _task_covariance(cond, s.task, out.v)
    if out.status == "infeasible":
        # The unconstrained conditioned ProMP (with task points: the first start), as a
        # new object also without via-points.
        first = starts[0]
        new = (cond.with_params(cond.mean, cond.cov) if first is None
               else cond.with_params(first[0], first[1]))
    else:
        cov = np.asarray(cond.cov) if cov_t is None else cov_t
        new = cond.with_params(out.v, cov * scale**2 if scale != 1.0 else cov)
    t2 = time.perf_counter()
    # With task via-points |z|^2 is measured from the mean conditioned on the joint-space
    # via-points, in its metric (the task points are constraints, not conditioned on).
    objective = float(out.z @ out.z) if out.status != "infeasible" else 0.0
    solved_on = np.array(phase, dtype=float)
    freeze(solved_on)
    return ConstrainedResult(out.status, new, iterations, qp_solves, out.residuals,
                             Timings(t1 - t0, t2 - t1, t2 - t0), out.conflicts,
                             objective, out.warm_start, out.message, scale, solved_on)


def condition_constrained(
    promp: Any,
    *,
    via_points: Sequence[Any] | None = (),
    limits: JointLimits | None = None,
    walls: Sequence[Wall] | None = (),
    clearance: Sequence[NonlinearConstraint] | NonlinearConstraint | None = (),
    alpha: float | None = None,
    steps: Any = 100,
    robot: Any = None,
    options: SQPOptions | None = None,
    warm_start: WarmStart | None = None,
    covariance: str = "keep",
    scale_steps: int = 8,
    deadline: Deadline | None = None,
    limits_along: bool = True,
    limit_check_phases: Any = None,
    limit_rounds: int | None = None,
    fallback_starts: int = FALLBACK_STARTS,
) -> ConstrainedResult:
    """Most likely ProMP under via-points, limits, walls and clearance (math.md QP).

    Parameters
    ----------
    promp : ProMP
        Prior (full or reduced).
    via_points : sequence of Observation or TaskViaPoint, optional
        Exact observations are equalities of the mean (and zero-variance points of
        the returned covariance); noisy ones are soft (conditioned on only);
        TaskViaPoint needs ``robot``.
    limits : JointLimits, optional
        Position / velocity / acceleration bounds per DoF (``JointLimits.from_robot``).
    walls : sequence of Wall, optional
        Half-spaces on the trajectory.
    clearance : NonlinearConstraint or sequence of them, optional
        :class:`PointClearance` (point ProMP among spheres) or
        :class:`~promplan.solvers.constrained.robot_clearance.RobotClearance`; build
        them on the *prior* ProMP (rows depend only on the basis and the offset).
    alpha : float in (0, 0.5), optional
        Chance level: every limit / clearance row holds with probability 1 - alpha
        under the returned ProMP (None: constraints on the mean only; alpha >= 0.5
        is refused, see :func:`kappa_from_alpha`).
    steps : int or (n,) array
        Phase grid of the limits and walls (int n: ``linspace(0, 1, n)``); with
        ``limits_along`` the first one, refined where the limits are exceeded between
        its phases (``result.grid`` is the grid solved on).
    robot : Robot, optional
        For task-space via-points.
    options : SQPOptions
    warm_start : WarmStart, optional
        ``result.warm_start`` of a similar earlier request (same limits and steps); with
        ``limits_along`` it carries the limit phases that request added.
    covariance : {"keep", "scale"}
        "keep" returns the conditioned Sigma'. "scale" (only matters with an alpha):
        when the chance constraints cannot be met with Sigma', shrink it to
        ``s^2 Sigma'`` with the largest s in (0, 1) found by ``scale_steps``
        bisection steps for which they can (Frank et al. also shrink the covariance);
        ``result.cov_scale`` reports s.
    scale_steps : int
        Bisection steps for ``covariance="scale"``.
    deadline : Deadline, optional
        Wall-clock budget (:class:`promplan.deadline.Deadline`, absolute ``time.time()``
        [s]), checked in every task via-point iteration, every SQP iteration, before
        every clearance and limit refinement round, every ``covariance="scale"``
        bisection step and every IK branch and start of the fallback
        (``fallback_starts``; one clock read each). None (default): no budget.
    limits_along : bool
        True (default): the joint limits hold along the whole movement, not only on
        the grid (:func:`~promplan.solvers.constrained.limits_along.solve_with_limits_along`):
        the returned ProMP's limits are checked (chance-tightened under ``alpha``) on
        ``LIMIT_CHECK_STEPS`` phases (20 per basis function when more) and
        ``limit_check_phases``, every local maximum refined between them; the phases
        of the maxima beyond ``LIMIT_TOLERANCE`` of the bound (relative to
        ``max(1, |bound|)``; ``options.feasibility_tolerance`` when larger, the excess
        the solver allows a row) are added to the grid
        and the problem re-solved, warm-started, for at most ``limit_rounds`` rounds; a
        plan still in excess is "not_converged". ``result.limit_excess`` is the
        largest relative excess. False: the limits hold on the grid only. Walls and
        clearance are not checked by it (walls are enforced on the refined grid too).
    limit_check_phases : (k,) array, optional
        Phases in [0, 1] where the limits are checked besides the dense grid (the
        waypoints the plan will be sampled at).
    limit_rounds : int, optional
        Re-solves of ``limits_along`` at most (0 to 100; None: ``LIMIT_ROUNDS`` = 8).
    fallback_starts : int
        Task via-points under limits, when the SQP from every regular start ends
        "not_converged": the SQP is run from at most this many starts that meet the
        limits and the task points, one per IK branch of the task points, the cheapest
        first, and the best plan kept (0 to 16; 0: no fallback; default
        ``FALLBACK_STARTS`` = 4). Requests solved from a regular start never run it.
        With a ``deadline``, the branches and starts after the first run under it
        moved earlier by the longest solve so far and are skipped once that passes.

    Returns
    -------
    ConstrainedResult
        ``status`` in ``STATUSES``; never raises for an infeasible request.

    Raises
    ------
    InvalidInputError
        NaN via-point, unknown DoF, alpha outside (0, 0.5), malformed limits, a
        ``limits_along`` that is no bool, ``limit_check_phases`` outside [0, 1].
    DeadlineReached
        ``deadline`` passed; ``stage`` says where (``"SQP iteration 3"``, ``"clearance
        refinement round 1"``, ``"limit refinement round 1"``, ``"covariance scale step
        2"``, ``"task via-point iteration 4"``, the fallback's ``"fallback screening 2"``
        and ``"fallback start 1"``: only its first branch and start raise it, the later
        ones stop there, see ``fallback_starts``).
    """
    t0 = time.perf_counter()
    from promplan.solvers.promp import ProMP

    if not isinstance(promp, ProMP):
        raise InvalidInputError("promp", "a ProMP", describe(promp))
    kappa = kappa_from_alpha(alpha)
    check_choice("covariance", covariance, ("keep", "scale"))
    scale_steps = check_int("scale_steps", scale_steps, low=1, high=30)
    if not isinstance(limits_along, (bool, np.bool_)):
        raise InvalidInputError("limits_along", "True or False", describe(limits_along))
    if limit_rounds is not None:
        limit_rounds = check_int("limit_rounds", limit_rounds, low=0, high=100)
    fallback_starts = check_int("fallback_starts", fallback_starts, low=0, high=16)
    check_extra = None
    if limit_check_phases is not None:
        check_extra = as_array("limit_check_phases", limit_check_phases, (None,))
        if check_extra.size and (check_extra.min() < 0 or check_extra.max() > 1):
            raise InvalidInputError("limit_check_phases", "phases in [0, 1]",
                                    describe(limit_check_phases))
    phase = phase_grid(steps)
    joint_vps, task_vps = _split_via_points(promp, via_points)
    if task_vps and robot is None:
        raise InvalidInputError("robot", "a Robot for task-space via-points", "None")
    if limits is not None and not isinstance(limits, JointLimits):
        raise InvalidInputError("limits", "a JointLimits(position_min, position_max, "
                                "velocity_max, acceleration_max)", describe(limits))
    lims = None if limits is None else limits.validated(promp.n_dofs)
    if walls is None:
        walls = ()
    elif isinstance(walls, Wall):
        walls = (walls,)
    if not isinstance(walls, Sequence):
        raise InvalidInputError("walls", "a sequence of Wall", describe(walls))
    for i, wall in enumerate(walls):
        if not isinstance(wall, Wall):
            raise InvalidInputError(f"walls[{i}]", "a Wall(normal, offset, name)",
                                    describe(wall))
    if warm_start is not None and not isinstance(warm_start, WarmStart):
        raise InvalidInputError("warm_start", "the WarmStart of an earlier result "
                                "(result.warm_start) or None", describe(warm_start))
    if clearance is None:
        clearance = ()
    elif not hasattr(clearance, "linearize") and not isinstance(clearance, Sequence):
        raise InvalidInputError("clearance", "a NonlinearConstraint (PointClearance, "
                                "RobotClearance) or a sequence of them", describe(clearance))
    nls: tuple[NonlinearConstraint, ...] = (
        (clearance,) if hasattr(clearance, "linearize")  # type: ignore[assignment]
        else tuple(clearance))  # type: ignore[arg-type]
    for i, nl in enumerate(nls):
        if not hasattr(nl, "linearize") or not hasattr(nl, "evaluate"):
            raise InvalidInputError(f"clearance[{i}]", "a NonlinearConstraint (PointClearance, "
                                    "RobotClearance)", describe(nl))

    cond = promp.condition(joint_vps).promp if joint_vps else promp
    # Directions at the round-off level of the conditioning (relative to the prior's
    # variance, not to what is left of it) are dropped.
    reference = float(np.linalg.eigvalsh(promp.cov)[-1])
    task = TaskViaPointConstraint(promp, robot, task_vps) if task_vps else None
    setup = _Setup(
        promp, cond, np.array(cond.mean), whitening_factor(cond.cov, reference=reference),
        reference, tuple(via_point_blocks(promp, joint_vps)),
        nls if task is None else (*nls, task), task,
        np.asarray([vp.phase for vp in (*joint_vps, *task_vps)], dtype=float), lims,
        tuple(walls), kappa, (options or SQPOptions()).feasibility_tolerance, options,
        covariance, scale_steps, deadline, fallback_starts)
    t1 = time.perf_counter()

    def solve(grid: FloatArray, warm: WarmStart | None) -> ConstrainedResult:
        return _solve_on_grid(setup, grid, warm)

    if limits_along and lims is not None:
        result = solve_with_limits_along(
            solve, phase, lims, limit_check_grid(promp.basis.n_basis, check_extra),
            kappa=kappa, tolerance=max(LIMIT_TOLERANCE, setup.tolerance),
            warm_start=warm_start, rounds=limit_rounds, deadline=deadline)
    else:
        result = solve(phase, warm_start)
    # (the validation and the joint conditioning are setup too)
    tm = result.timings
    return result._replace(timings=Timings(tm.setup + (t1 - t0), tm.solve,
                                           time.perf_counter() - t0))
