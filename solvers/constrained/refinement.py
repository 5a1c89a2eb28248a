"""Clearance between grid phases: verify the SQP's plan, refine the grid, re-solve.

The SQP of :mod:`~promplan.solvers.constrained.sqp` enforces a nonlinear constraint
(obstacle clearance) at the phases of its grid only. After it converges, every
constraint that can check its path between the grid phases (``check_between(v) ->``
:class:`~promplan.solvers.constrained.swept.SweptCheck`, e.g.
:class:`~promplan.solvers.constrained.robot_clearance.RobotClearance`) checks the
returned mean there. Where the distance dips below ``d_safe - tolerance``, the phase of
the dip is added to that constraint's grid (``with_phases``: local refinement) and the
problem is re-solved, warm-started from the previous solution, for at most
``SQPOptions.refinement_rounds`` rounds. A plan that still dips is returned with the
status ``"not_converged"`` and a message saying where; never as ``"solved"``.

The phases added are returned in the warm start (``active["refined_phases"]``), so that
a similar, warm-started request starts from the refined grid.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from promplan.deadline import Deadline, check_deadline
from promplan.solvers.constrained.problem import ConstrainedProblem, NonlinearConstraint
from promplan.solvers.constrained.result import WarmStart
from promplan.solvers.constrained.sqp import SolveOutcome, SQPOptions, solve_constrained_problem
from promplan.solvers.constrained.swept import SweptCheck

__all__ = ["solve_with_refinement"]

_KEY = "refined_phases"


def _checkable(nl: NonlinearConstraint) -> bool:
    return hasattr(nl, "check_between") and hasattr(nl, "with_phases")


def _with_phases(problem: ConstrainedProblem, added: dict[int, np.ndarray]
                 ) -> ConstrainedProblem:
    nls = tuple(nl.with_phases(added[i]) if i in added else nl  # type: ignore[attr-defined]
                for i, nl in enumerate(problem.nonlinear))
    return dataclasses.replace(problem, nonlinear=nls)


def _previous_phases(problem: ConstrainedProblem, warm_start: WarmStart | None
                     ) -> dict[int, np.ndarray]:
    """Refined phases of a warm start, for the constraints that take them."""
    prev = {} if warm_start is None else warm_start.active.get(_KEY, {})
    out: dict[int, np.ndarray] = {}
    if not isinstance(prev, Mapping):
        return out
    for i, x in prev.items():
        if (isinstance(i, int) and 0 <= i < len(problem.nonlinear)
                and _checkable(problem.nonlinear[i])):
            arr = np.asarray(x, dtype=float).ravel()
            arr = arr[np.isfinite(arr) & (arr >= 0.0) & (arr <= 1.0)]
            if arr.size:
                out[i] = arr
    return out


def _describe(checks: dict[int, SweptCheck]) -> str:
    worst = min(checks.values(), key=lambda c: c.lower_bound)
    where = ", ".join(f"{x:.4g}" for x in worst.violations[:5])
    return (f"clearance between grid phases falls to {worst.min_sampled:+.3g} m from d_safe "
            f"(certified bound {worst.lower_bound:+.3g} m, tolerance {worst.tolerance:.3g} m)"
            + (f" near phases {where}" if where else ""))


def solve_with_refinement(
    problem: ConstrainedProblem,
    *,
    options: SQPOptions | None = None,
    warm_start: WarmStart | None = None,
    deadline: Deadline | None = None,
) -> SolveOutcome:
    """:func:`solve_constrained_problem`, then verify and refine between grid phases.

    Parameters
    ----------
    problem : ConstrainedProblem
    options : SQPOptions
        ``refinement_rounds`` bounds the re-solves.
    warm_start : WarmStart, optional
        May carry refined phases of an earlier, similar request.
    deadline : Deadline, optional
        Checked in every SQP iteration of every solve and before every refinement
        round (stage ``"clearance refinement round k"``); raises
        :class:`~promplan.errors.DeadlineReached`. None: no budget.

    Returns
    -------
    SolveOutcome
        ``residuals.swept_clearance`` / ``swept_bound``: the sampled smallest
        ``distance - d_safe`` between (and at) the grid phases and its certified lower
        bound (inf without such a constraint or plan);
        ``iterations`` and ``qp_solves`` add up over the re-solves. A plan whose
        clearance still dips below ``d_safe - tolerance`` has status "not_converged".
    """
    options = options or SQPOptions()
    if not any(_checkable(nl) for nl in problem.nonlinear):
        return solve_constrained_problem(problem, options=options, warm_start=warm_start,
                                         deadline=deadline)
    added = _previous_phases(problem, warm_start)
    if added:
        problem = _with_phases(problem, added)
    out = solve_constrained_problem(problem, options=options, warm_start=warm_start,
                                    deadline=deadline)
    iterations, qp_solves, solve_time = out.iterations, out.qp_solves, out.solve_time
    swept = bound = float("inf")
    status, message = out.status, out.message
    for round_ in range(options.refinement_rounds + 1):
        if out.status not in ("solved", "not_converged"):
            status, message = out.status, out.message
            swept = bound = float("inf")
            break
        checks = {i: nl.check_between(out.v)  # type: ignore[attr-defined]
                  for i, nl in enumerate(problem.nonlinear) if _checkable(nl)}
        swept = min(c.min_sampled for c in checks.values())
        bound = min(c.lower_bound for c in checks.values())
        status, message = out.status, out.message
        bad = {i: c.violations for i, c in checks.items() if c.violations.size}
        if out.status != "solved" or all(c.ok for c in checks.values()):
            break
        if not bad or round_ == options.refinement_rounds:
            status = "not_converged"
            message = (_describe(checks) + f" after {round_} refinement rounds"
                       if bad else _describe(checks) + " (bound not settled)")
            break
        for i, x in bad.items():
            added[i] = np.union1d(added.get(i, np.zeros(0)), x)
        check_deadline(deadline, f"clearance refinement round {round_ + 1}")
        problem = _with_phases(problem, bad)
        out = solve_constrained_problem(problem, options=options, warm_start=out.warm_start,
                                        deadline=deadline)
        iterations += out.iterations
        qp_solves += out.qp_solves
        solve_time += out.solve_time
    active: dict[str, Any] = dict(out.warm_start.active)
    active[_KEY] = dict(added)  # (WarmStart keeps read-only copies)
    return out._replace(status=status, message=message, iterations=iterations,
                        qp_solves=qp_solves, solve_time=solve_time,
                        residuals=out.residuals._replace(swept_clearance=swept,
                                                         swept_bound=bound),
                        warm_start=WarmStart(out.warm_start.z, active))
