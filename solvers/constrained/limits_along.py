"""Joint limits along the whole movement: check the plan between the grid phases, refine
the limit grid, re-solve.

The QP of :func:`~promplan.solvers.constrained.condition_constrained` enforces the
joint limits (math.md, "Constrained conditioning (the QP)": ``q_min <= Phi_t^T w <=
q_max`` and the same with the basis derivatives, chance-tightened by ``kappa sigma_t``)
at the phases of its grid only; between them a plan can exceed a bound (QA: a 0.5 s
plan enforced on 5 phases reached 2.28 v_max between them; a 7-DoF plan on 10 phases
1.3 % above its velocity limit). After every solve the returned ProMP's limits are
checked densely (:func:`~promplan.solvers.constrained.limits.check_limits`: sampled on
``LIMIT_CHECK_STEPS`` phases, 20 per basis function when more, plus the caller's
phases, each local maximum refined between the samples); the phases of the maxima
beyond ``LIMIT_TOLERANCE`` of the bound (or the solver's feasibility tolerance when
looser) (with two neighbours ``LIMIT_SPREAD`` of phase
away) are added to the grid and the problem is re-solved, warm-started, for at most
``LIMIT_ROUNDS`` rounds. A plan still in excess is returned as ``"not_converged"``
with a message saying where; never as ``"solved"``.

The phases added are returned in the warm start (``active["limit_phases"]``), so that a
similar, warm-started request starts from the refined grid.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from promplan.deadline import Deadline, check_deadline
from promplan.solvers.constrained.limits import (
    LIMIT_TOLERANCE,
    JointLimits,
    LimitCheck,
    check_limits,
)
from promplan.solvers.constrained.result import ConstrainedResult, Timings, WarmStart
from promplan.validation import FloatArray, freeze

__all__ = ["LIMIT_CHECK_STEPS", "LIMIT_ROUNDS", "LIMIT_SPREAD", "limit_check_grid",
           "solve_with_limits_along"]

LIMIT_CHECK_STEPS = 2000
"""Phases (at least; 20 per basis function when more) at which the limits of every
solution are checked (:func:`limit_check_grid`), besides the caller's phases."""

LIMIT_ROUNDS = 8
"""Re-solves with the phases of the excess added to the limit grid (default of
``condition_constrained(limit_rounds=None)``, read at call time)."""

LIMIT_SPREAD = 0.05 / (200 - 1)
"""Phase offset of the two neighbours added with every maximum of the excess
(2.5e-4: 1/20 of the spacing of a 200-phase grid). The re-solved maximum moves off a
lone phase (QA's plans: excess x0.1..0.2 per round, 5 rounds); a close bracket holds it
(2 to 3 rounds)."""

_KEY = "limit_phases"

SolveOnGrid = Callable[[FloatArray, WarmStart | None], ConstrainedResult]
"""``solve(grid, warm_start)``: the constrained conditioning with the limits on ``grid``."""


def limit_check_grid(n_basis: int, extra: FloatArray | None = None) -> FloatArray:
    """Where the limits are checked: ``max(LIMIT_CHECK_STEPS, 20 n_basis)`` equally
    spaced phases in [0, 1], united with ``extra`` (k,) (e.g. the waypoints the caller
    samples the plan at)."""
    dense = np.linspace(0.0, 1.0, max(LIMIT_CHECK_STEPS, 20 * int(n_basis)))
    return dense if extra is None else np.union1d(extra, dense)


def _previous_phases(warm_start: WarmStart | None) -> FloatArray:
    """Limit phases a warm start's request added (finite, in [0, 1]; empty if none)."""
    prev = None if warm_start is None else warm_start.active.get(_KEY)
    if prev is None:
        return np.zeros(0)
    try:
        x = np.asarray(prev, dtype=float).ravel()
    except (TypeError, ValueError):
        return np.zeros(0)
    return np.unique(x[np.isfinite(x) & (x >= 0.0) & (x <= 1.0)])


def _added_phases(check: LimitCheck, grid: FloatArray) -> FloatArray:
    """The excess maxima and their ``LIMIT_SPREAD`` neighbours not on ``grid`` yet."""
    at = check.phases
    return np.setdiff1d(np.clip(np.concatenate([at, at - LIMIT_SPREAD, at + LIMIT_SPREAD]),
                                0.0, 1.0), grid)


def _with_phases(warm_start: WarmStart | None, added: FloatArray) -> WarmStart | None:
    if warm_start is None or added.size == 0:
        return warm_start
    return WarmStart(warm_start.z, {**warm_start.active, _KEY: added})


def solve_with_limits_along(
    solve: SolveOnGrid,
    grid: FloatArray,
    limits: JointLimits,
    check_at: FloatArray,
    *,
    kappa: float = 0.0,
    tolerance: float = LIMIT_TOLERANCE,
    warm_start: WarmStart | None = None,
    rounds: int | None = None,
    deadline: Deadline | None = None,
) -> ConstrainedResult:
    """``solve(grid, warm_start)``, then check the limits along the movement and refine.

    Parameters
    ----------
    solve : callable ``(grid (n,), warm_start) -> ConstrainedResult``
        The conditioning with the limits on the phases ``grid``; its result's ``grid``
        is the grid it solved on (the via-point phases included).
    grid : (n,) array
        The first limit grid (phases in [0, 1]); the phases of ``warm_start``'s
        ``active["limit_phases"]`` are added to it.
    limits : JointLimits
        Validated for the ProMP's DoFs.
    check_at : (k,) array
        Phases the limits are checked at (:func:`limit_check_grid`), each local
        maximum of the excess refined between them.
    kappa : float
        Chance tightening ``z_{1-alpha}`` of the check (0: the mean only).
    tolerance : float
        Allowed excess relative to the bound (``LIMIT_TOLERANCE``; not below the
        solver's feasibility tolerance, which a plan may use at the grid phases).
    warm_start : WarmStart, optional
        Of a similar earlier request (the first solve's; the later ones start from the
        previous solution).
    rounds : int, optional
        Re-solves at most (None: :data:`LIMIT_ROUNDS`).
    deadline : Deadline, optional
        Checked before every re-solve (stage ``"limit refinement round k"``) and inside
        every solve; raises :class:`~promplan.errors.DeadlineReached`.

    Returns
    -------
    ConstrainedResult
        The last solve's, with ``iterations``, ``qp_solves`` and the setup / solve
        times summed over the rounds, ``limit_excess`` / ``limit_worst`` of its check
        and its ``grid``; "not_converged" (the message naming the limit, DoF and phase)
        when a solved plan still exceeds a limit by more than ``tolerance`` after
        the rounds; the warm start carries the phases added.
    """
    t0 = time.perf_counter()
    rounds = LIMIT_ROUNDS if rounds is None else rounds
    added = _previous_phases(warm_start)
    if added.size:
        grid = np.union1d(grid, added)
    iterations = qp_solves = 0
    setup = solve_time = 0.0
    for round_ in range(rounds + 1):
        result = solve(grid, warm_start)
        iterations, qp_solves = iterations + result.iterations, qp_solves + result.qp_solves
        setup, solve_time = setup + result.timings.setup, solve_time + result.timings.solve
        check = check_limits(result.promp, limits, check_at, kappa=kappa,
                             tolerance=tolerance)
        status, message = result.status, result.message
        if result.status != "solved" or check.ok:
            break
        new = _added_phases(check, result.grid)
        if round_ == rounds or new.size == 0:
            status = "not_converged"
            message = (f"limits exceeded between the grid phases after {round_} refinement "
                       f"rounds: {check.worst} by {check.excess:.3g} of the bound "
                       f"(tolerance {check.tolerance:.3g})")
            break
        check_deadline(deadline, f"limit refinement round {round_ + 1}")
        grid = np.union1d(result.grid, new)
        added = np.union1d(added, new)
        warm_start = result.warm_start
    solved_on = np.array(result.grid, dtype=float)
    freeze(solved_on)
    return result._replace(
        status=status, message=message, iterations=iterations, qp_solves=qp_solves,
        timings=Timings(setup, solve_time, time.perf_counter() - t0), grid=solved_on,
        limit_excess=check.excess, limit_worst=check.worst,
        warm_start=_with_phases(result.warm_start, added))
