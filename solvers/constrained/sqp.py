"""Sequential QPs until the true nonlinear constraints hold (math.md, obstacle clearance).

At the iterate ``v_k = mu' + L z_k`` every nonlinear constraint ``g(v) >= lower``
(clearance: signed distance >= d_safe) is linearised,
``g(v_k) + J (v - v_k) >= lower`` (+ ``kappa |J^T L|`` for a chance row), joined
with the fixed linear rows (limits, via-points, walls) and the whitened QP of
:mod:`~promplan.solvers.constrained.qp` is solved inside a trust region
``|z - z_k|_inf <= Delta``. Step control: a step is accepted when the true constraint
violation does not grow (or is within tolerance); otherwise it is halved (and Delta
with it). Iterations stop when the step is below ``step_tolerance`` and the true
(tightened) constraints hold. Because ``z_k`` satisfies its own linearisation once
feasible, the objective ``|z|^2`` never increases along feasible iterates.
The QP working set is carried across iterations and returned as a warm start.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from promplan.deadline import Deadline, check_deadline
from promplan.errors import SolverError
from promplan.solvers.constrained.curvature import (
    estimate_multipliers,
    lagrangian_curvature,
    solve_with_curvature,
)
from promplan.solvers.constrained.infeasibility import BOX_FACTOR, find_conflicts
from promplan.solvers.constrained.problem import (
    ConstrainedProblem,
    ConstraintBlock,
    Linearization,
)
from promplan.solvers.constrained.qp import (
    FIXED_VIOLATED,
    MAX_WHITENED_NORM,
    QPOptions,
    WhitenedQP,
    WhitenedSolution,
    solve_whitened_qp,
)
from promplan.solvers.constrained.result import Conflict, Residuals, WarmStart
from promplan.solvers.constrained.task_clearance import proven_task_clearance_conflicts
from promplan.validation import FloatArray, freeze

__all__ = ["RESTORATION_WEIGHT", "SQPOptions", "SolveOutcome", "checked_rows", "elastic_qp",
           "evaluate_residuals", "merit_descent_step", "solve_constrained_problem",
           "violation_sum_squares", "whiten_blocks"]


class SQPOptions(NamedTuple):
    """Settings of the SQP loop.

    Attributes
    ----------
    max_iterations : int
        SQP iterations (each one QP with cutting-plane rounds). 100 by default: the
        QP's model has the curvature of task-space via-points
        (:mod:`~promplan.solvers.constrained.curvature`; a far point: 5 iterations,
        99 without it) but not the clearance's, which converges linearly where the
        multipliers are large (obstacles on the path: 10 to 40).
    step_tolerance : float
        Stop when ``|z_{k+1} - z_k| <= step_tolerance (1 + |z_k|)`` and the objective
        changes by at most ``0.01 step_tolerance (1 + |z_k|^2)``.
    feasibility_tolerance : float
        Allowed violation of a true constraint [its units: rad, m].
    trust_radius : float
        Initial trust region on each whitened coordinate (Delta).
    accept_violation : float
        A step whose true violation is below this is accepted even if the violation
        grew (the second-order error of the linearisation near convergence; the next
        iterations remove it).
    qp : QPOptions
    verbose : bool
        Print one line per SQP iteration.
    refinement_rounds : int
        Re-solves with phases added to the clearance grid where the plan dips below
        ``d_safe`` between grid phases
        (:func:`~promplan.solvers.constrained.refinement.solve_with_refinement`).
    """

    max_iterations: int = 100
    step_tolerance: float = 1e-4
    feasibility_tolerance: float = 1e-6
    trust_radius: float = 3.0
    accept_violation: float = 1e-4
    qp: QPOptions = QPOptions()
    verbose: bool = False
    refinement_rounds: int = 4


class SolveOutcome(NamedTuple):
    """What :func:`solve_constrained_problem` returns (weight space only)."""

    status: str
    v: FloatArray
    z: FloatArray
    iterations: int
    qp_solves: int
    residuals: Residuals
    conflicts: tuple[Conflict, ...]
    warm_start: WarmStart
    solve_time: float
    message: str


def whiten_blocks(mean: FloatArray, L: FloatArray, blocks: Sequence[ConstraintBlock],
                  kappa: float, tightening: FloatArray | None = None) -> WhitenedQP:
    """Rows of ``blocks`` in whitened variables, chance rows tightened by ``kappa |T^T a|``
    (``T = tightening``, default L).

    Returns the normalised :class:`WhitenedQP` ``lo <= C z <= hi`` with ``C = A L``.
    """
    if not blocks:
        n = L.shape[1]
        return WhitenedQP(np.zeros((0, n)), np.zeros(0), np.zeros(0), np.zeros(0))
    A = np.vstack([b.A for b in blocks])
    lo = np.concatenate([b.lower for b in blocks])
    hi = np.concatenate([b.upper for b in blocks])
    C = A @ L
    r0 = A @ mean
    lo = lo - r0
    hi = hi - r0
    if kappa > 0:
        chance = np.concatenate([np.full(b.n_rows, b.chance) for b in blocks])
        CT = C if tightening is None else A @ tightening
        t = kappa * np.sqrt(np.einsum("ij,ij->i", CT, CT)) * chance
        lo = np.where(np.isfinite(lo), lo + t, lo)
        hi = np.where(np.isfinite(hi), hi - t, hi)
    # Rows' standard deviations against |a| times the widest direction's (for
    # whitening_factor's L, the largest column norm is sqrt of the largest eigenvalue).
    widest = float(np.sqrt(np.einsum("ij,ij->j", L, L)).max(initial=0.0))
    # Rows Sigma' was conditioned on exactly (A L = 0 but for round-off) are fixed.
    conditioned = np.concatenate([np.full(b.n_rows, b.conditioned) for b in blocks])
    return WhitenedQP.from_rows(C, lo, hi, np.sqrt(np.einsum("ij,ij->i", A, A)) * widest,
                                fixed=conditioned)


def checked_rows(nl: Any, lin: Linearization, method: str) -> Linearization:
    """``lin`` (what ``nl.<method>(v)`` returned), refused when not finite.

    A NaN value or a non-finite Jacobian entry would be dropped by the comparisons of
    the violation (``max(0, nan)`` is 0: QA had a constraint evaluating to NaN reported
    "solved") or poison the QP.

    Raises
    ------
    SolverError
        Naming the constraint, the method, the row's phase and item.
    """
    values = np.asarray(lin.values, dtype=float)
    jac = np.asarray(lin.jacobian, dtype=float)
    bad = np.isnan(values)
    if jac.shape[:1] == values.shape:
        bad |= ~np.isfinite(jac).all(axis=tuple(range(1, jac.ndim)))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        phase = np.asarray(lin.phase)
        item = np.asarray(lin.item)
        where = (f" at phase {float(phase[i]):.6g}, item {int(item[i])}"
                 if phase.shape == values.shape and item.shape == values.shape else "")
        raise SolverError(
            f"constraint {getattr(nl, 'name', type(nl).__name__)!r}: {method} returned a "
            f"non-finite value or Jacobian in {int(bad.sum())} of {values.size} rows"
            f"{where} (value {float(values[i])!r}); expected finite distances and gradients")
    return lin


def _evaluate(nl: Any, v: FloatArray) -> Linearization:
    """``nl.evaluate(v)``, checked (:func:`checked_rows`)."""
    return checked_rows(nl, nl.evaluate(v), "evaluate")


def _nonlinear_blocks(problem: ConstrainedProblem, v: FloatArray,
                      evaluate: bool, exact: bool = True) -> list[ConstraintBlock]:
    """Linearised rows of the nonlinear constraints at v.

    A chance-tightened row ``g(v) - kappa sigma(v) >= lower`` is linearised with the
    gradient of ``sigma(v) = |J(v) T|`` when the constraint provides it
    (``linearize_tightened(v, T, kappa)``): the block is then final (not tightened
    again). Otherwise sigma is frozen at the iterate (the block's own tightening,
    ``kappa |J T|`` at v_k), which the SQP then converges to as a fixed point that is
    not the tightened problem's optimum. ``exact=False`` freezes sigma for every
    constraint (the SQP's first phase, see :func:`solve_constrained_problem`).
    """
    out = []
    tight = problem.kappa > 0 and exact
    for nl in problem.nonlinear:
        if tight and nl.chance and not evaluate and hasattr(nl, "linearize_tightened"):
            lin = checked_rows(nl, nl.linearize_tightened(v, problem.tightening_factor,
                                                           problem.kappa),
                               "linearize_tightened")
            out.append(lin.block(nl.name, v, False))
            continue
        lin = _evaluate(nl, v) if evaluate else checked_rows(nl, nl.linearize(v), "linearize")
        out.append(lin.block(nl.name, v, nl.chance))
    return out


def second_order_correction(problem: ConstrainedProblem, cand: FloatArray,
                            blocks: Sequence[ConstraintBlock]
                            ) -> npt.NDArray[np.float64] | None:
    """``cand`` moved back onto the nonlinear equality rows (task via-points) of
    ``blocks``, their linearisation at the iterate: ``cand + q`` with the least-norm
    ``q`` (whitened) such that ``A L q = -r``, ``r`` the rows' true residuals at
    ``cand``, ``A`` their Jacobian (the classic second-order correction of an SQP step
    against the Maratos effect, Nocedal and Wright, section 18.3). None without equality
    rows.

    Full steps along a curved equality break it by its curvature (steps of 1-3 whitened
    units left 1e-5 to 1e-4 m at an arm's end effector) and were halved, with the trust
    region, every other iteration (measured: an arm7 goal at 99 % of its reach crept
    from |z|^2 = 2.16e6 to 1.93e6 in 100 iterations, "not_converged"; with the
    correction, solved).
    """
    eq = [(b, nl) for b, nl in zip(blocks, problem.nonlinear, strict=True)
          if b.A.shape[0] and np.array_equal(b.lower, b.upper)]
    if not eq:
        return None
    v = problem.params_from_whitened(cand)
    A = np.vstack([b.A for b, _ in eq]) @ problem.factor
    true = [nl.evaluate(v) for _, nl in eq]  # (rows of the linearisation: the same ones)
    r = np.concatenate([np.asarray(lin.values) - np.asarray(lin.lower) for lin in true])
    if A.shape[0] != r.shape[0] or not np.all(np.isfinite(r)):
        return None
    q, *_ = np.linalg.lstsq(A, -r, rcond=None)
    return np.asarray(cand + q, dtype=np.float64)


def evaluate_residuals(problem: ConstrainedProblem, z: FloatArray,
                       linear: WhitenedQP | None = None) -> Residuals:
    """True residuals at ``v = mu' + L z`` of every (tightened) constraint of ``problem``."""
    v = problem.params_from_whitened(z)
    lin = linear if linear is not None else whiten_blocks(
        problem.mean, problem.factor, problem.blocks, problem.kappa, problem.tightening)
    viol = lin.violation(z)
    eq_rows = lin.lo == lin.hi
    equality = float(viol[eq_rows].max(initial=0.0))
    inequality = float(viol[~eq_rows].max(initial=0.0))
    clearance = 0.0
    min_clear = float("inf")
    for nl in problem.nonlinear:
        e = _evaluate(nl, v)
        if e.values.size == 0:
            continue
        if e.equality:
            equality = max(equality, float(np.abs(e.values - e.lower).max()))
            continue
        tight = problem.kappa * np.linalg.norm(e.jacobian @ problem.tightening_factor, axis=1) \
            if (problem.kappa > 0 and nl.chance) else 0.0
        margin = e.values - tight - e.lower
        min_clear = min(min_clear, float(margin.min()))
        clearance = max(clearance, float(np.maximum(-margin, 0.0).max()))
    return Residuals(equality, inequality, clearance, min_clear)


MAX_SIDE_CHOICES = 4
"""Obstacles whose side is chosen jointly (2^k unboxed QPs) when a path passes through."""

SIDE_PREFERENCE = 0.5
"""Another side replaces the current one when its least-norm estimate is at most this
fraction of the current side's (the estimate, from one linearisation, is rough)."""


def _choose_sides(problem: ConstrainedProblem, v: FloatArray, linear: WhitenedQP,
                  options: QPOptions, fixed_tolerance: float, exact: bool,
                  decided: dict[int, set[int]]
                  ) -> tuple[ConstrainedProblem, FloatArray | None, int]:
    """The side of each obstacle a path through it passes on, chosen by the objective.

    Called when the trust-region QP is infeasible. For a constraint that offers sides
    (``inside_obstacles(v)``, ``with_sides(flip)``:
    :class:`~promplan.solvers.constrained.clearance.PointClearance`), the obstacles the
    path at v passes through and whose side is not decided yet are tried on both sides
    (jointly, at most ``MAX_SIDE_CHOICES`` of them; the rest keep the default): for each
    choice the linearisation's QP without trust region (the least-norm plan on that
    side of the tangent half-spaces, which lie outside the spheres) is solved, and the
    choice of the lowest ``|z|^2`` is kept for the rest of the solve; the current side
    unless another's is at most ``SIDE_PREFERENCE`` (half) of it or the current one is
    infeasible (on QA's cases the estimates differ by 10^4 where the side matters, by
    15 % where both sides are good and the current one is the better one). The default
    normal (across the path at its deepest step) otherwise pushes the path to whichever
    side it happens to lie on, which may be the side a wall or a limit closes (QA:
    relaxing a wall made the objective 950 times worse; or "not_converged").

    Returns
    -------
    problem : ConstrainedProblem
        With the chosen sides.
    z : (r,) array or None
        The chosen side's least-norm point (None when nothing was chosen or no choice
        is feasible): the step to take when the trust-region QP is infeasible.
    qp_solves : int
    """
    solves = 0
    best_z: FloatArray | None = None
    for i, nl in enumerate(problem.nonlinear):
        if not (hasattr(nl, "inside_obstacles") and hasattr(nl, "with_sides")
                and hasattr(nl, "flipped")):
            continue
        todo = [int(k) for k in nl.inside_obstacles(v) if int(k) not in decided.get(i, set())]
        todo = todo[:MAX_SIDE_CHOICES]
        if not todo:
            continue
        K = len(nl.flipped)
        best: tuple[float, Any, FloatArray] | None = None
        for code in range(2 ** len(todo)):
            flip = np.zeros(K, bool)
            flip[[k for j, k in enumerate(todo) if code >> j & 1]] = True
            cand = nl.with_sides(flip)
            trial = dataclasses.replace(
                problem, nonlinear=(*problem.nonlinear[:i], cand, *problem.nonlinear[i + 1:]))
            blocks = _nonlinear_blocks(trial, v, evaluate=False, exact=exact)
            nl_qp = whiten_blocks(trial.mean, trial.factor, blocks, trial.kappa,
                                  trial.tightening)
            qp = WhitenedQP(*(np.concatenate([a, b]) for a, b in zip(linear, nl_qp,
                                                                       strict=True)))
            sol = solve_whitened_qp(qp, options=options, fixed_tolerance=fixed_tolerance)
            solves += sol.rounds
            if sol.status != "solved":
                continue
            # The estimate is rough: the current side (code 0) is kept unless another
            # is clearly better.
            score = float(sol.z @ sol.z) / (1.0 if code == 0 else SIDE_PREFERENCE)
            if best is None or score < best[0]:
                best = (score, cand, sol.z)
        decided.setdefault(i, set()).update(todo)
        if best is not None:
            problem = dataclasses.replace(
                problem, nonlinear=(*problem.nonlinear[:i], best[1], *problem.nonlinear[i + 1:]))
            best_z = best[2]
    return problem, best_z, solves


def _violated_pinned_rows(problem: ConstrainedProblem, v: FloatArray,
                          tol: float) -> tuple[Conflict, ...]:
    """Conflicts of the nonlinear rows that no step can change and that are violated
    at v (constraints with ``pinned_rows``; empty when none)."""
    out = []
    for nl in problem.nonlinear:
        if not hasattr(nl, "pinned_rows"):
            continue
        e = _evaluate(nl, v)
        pinned = np.asarray(nl.pinned_rows(problem.factor), bool)
        if pinned.shape != e.values.shape:
            continue
        gap = (np.abs(e.values - e.lower) if e.equality else e.lower - e.values)
        for i in np.flatnonzero(pinned & (gap > tol)):
            out.append(Conflict(nl.name, "equal" if e.equality else "lower", int(e.item[i]),
                                (float(e.phase[i]),), float(gap[i])))
    return tuple(out)


def _pinning_via_points(problem: ConstrainedProblem,
                        pinned: tuple[Conflict, ...]) -> tuple[Conflict, ...]:
    """The exact via-point rows at the phases of ``pinned`` rows (what pins them), one
    conflict per DoF, weighted as the largest pinned violation.

    (A certificate of the linearisation at that iterate is no proof: QA had a
    self-collision row at phase 0.73, where every joint still varies, named instead of
    the pinned goal phase.)
    """
    phases = np.array(sorted({c.phases[0] for c in pinned}))
    weight = max(c.weight for c in pinned)
    out = []
    for block in problem.blocks:
        if not block.conditioned:
            continue
        for i in range(block.n_rows):
            if np.any(np.abs(phases - float(block.phase[i])) <= 1e-12):
                out.append(Conflict(block.name, "equal", int(block.item[i]),
                                    (float(block.phase[i]),), weight))
    return tuple(out)


def _converged(z_old: FloatArray, z_new: FloatArray, step_tolerance: float) -> bool:
    """The SQP's stopping test on a step from ``z_old`` to ``z_new``.

    The step is small, ``|dz| <= step_tolerance (1 + |z|)``, *and* so is the change of
    the objective, ``| |z_new|^2 - |z_old|^2 | <= 0.01 step_tolerance (1 + |z_old|^2)``:
    the step test alone is relative to ``|z|``, which far from the optimum counts
    steps that still lower the objective by 10^6 as converged (QA: steps of 8.6 at
    ``|z| = 7.5e4``, "solved" at 5.6e9 where the optimum is 8846).
    """
    dz = float(np.linalg.norm(z_new - z_old))
    old = float(z_old @ z_old)
    return (dz <= step_tolerance * (1.0 + np.sqrt(old))
            and abs(float(z_new @ z_new) - old) <= 0.01 * step_tolerance * (1.0 + old))


def _violation(res: Residuals) -> float:
    """The largest violation (NaN propagates: it never passes a ``<= tol`` test)."""
    return float(np.max([res.equality, res.inequality, res.clearance]))


def violation_sum_squares(problem: ConstrainedProblem, z: FloatArray,
                          linear: WhitenedQP) -> float:
    """Sum of squared violations of every (tightened) true constraint at
    ``v = mu' + L z``, in the rows' units: the merit of a restoration step (the
    quantity :func:`elastic_qp` minimises for the linearisation)."""
    total = float(np.sum(linear.violation(z) ** 2))
    v = problem.params_from_whitened(z)
    T = problem.tightening_factor
    for nl in problem.nonlinear:
        e = _evaluate(nl, v)
        if e.values.size == 0:
            continue
        if e.equality:
            total += float(np.sum((e.values - e.lower) ** 2))
            continue
        tight = problem.kappa * np.linalg.norm(e.jacobian @ T, axis=1) \
            if (problem.kappa > 0 and nl.chance) else 0.0
        values = e.values
        if hasattr(nl, "signed_distances"):
            # The true distances (evaluate's rows inside an obstacle share a normal:
            # a surrogate whose violation can be stationary where the true one is not).
            true = np.asarray(nl.signed_distances(v), dtype=float)
            if true.shape == values.shape and not np.isnan(true).any():
                values = true
        total += float(np.sum(np.maximum(e.lower + tight - values, 0.0) ** 2))
    return total


def merit_descent_step(problem: ConstrainedProblem, z: FloatArray, linear: WhitenedQP,
                       length: float) -> FloatArray | None:
    """A step that lowers :func:`violation_sum_squares` along its (numerical) gradient.

    The restoration QP minimises the squared violations of the *linearisation*; where
    that model disagrees with the true constraints (PointClearance's shared normal of
    the steps inside an obstacle, a RobotClearance normal that turns) its step can
    fail to reduce the true merit in every trust region although the merit does fall
    along its gradient (QA: 0.2156729 -> 0.2156705 after a step of 1e-3, where the SQP
    said "locally infeasible"). The gradient is taken by forward differences (``r``
    evaluations of the constraints, only in this fallback), and a backtracking search
    from ``length`` (whitened units) down to ``1e-8 length`` along ``-g`` keeps the first
    point with an Armijo decrease.

    Returns
    -------
    (r,) array or None
        The new point, or None when no decrease was found (a stationary point of the
        violation: then locally infeasible).
    """
    f0 = violation_sum_squares(problem, z, linear)
    if f0 <= 0.0:
        return None
    h = 1e-7 * (1.0 + float(np.abs(z).max(initial=0.0)))
    eye = np.eye(z.shape[0])
    g = np.array([(violation_sum_squares(problem, z + h * e, linear) - f0) / h for e in eye])
    gnorm = float(np.linalg.norm(g))
    if not np.isfinite(gnorm) or gnorm == 0.0:
        return None
    d = -g / gnorm
    t = length
    while t >= 1e-8 * length:
        cand = z + t * d
        if violation_sum_squares(problem, cand, linear) < f0 - 1e-4 * t * gnorm:
            return cand
        t *= 0.5
    return None


def _locally_infeasible(violation: float) -> str:
    """The message of a restoration that cannot reduce the violation."""
    return (f"locally infeasible: the constraint violation {violation:.3g} cannot be reduced "
            "from this plan (neither the restoration QP's steps nor a step along the "
            "gradient of the sum of squared violations lower it: a stationary point of the "
            "violation); the nonlinear constraints may be unsatisfiable")


RESTORATION_WEIGHT = 1e3
"""rho_0 of the elastic (restoration) QP: a violation x of a relaxed row (in its own
units, rad or m) costs ``(rho x)^2`` against ``|z|^2`` (:func:`elastic_qp`)."""


def elastic_qp(qp: WhitenedQP, z: FloatArray, radius: float,
               rho: float = RESTORATION_WEIGHT, max_slacks: int | None = None
               ) -> tuple[WhitenedQP, FloatArray, tuple[FloatArray, FloatArray]]:
    """The restoration QP of a linearisation that is infeasible in the trust region.

    The movable rows violated at ``z`` (by ``x_i``) are relaxed by slacks (the rows that
    hold at z stay hard; fixed rows, which no step changes, are left out):

        minimise |z'|^2 + |t|^2   s.t.   lo <= C z' + E t / rho <= hi,
                                         |z' - z|_inf <= radius,

    one free slack per violated row (``E_ij = 1 / scale_i``: the slack is the violation
    in the row's own units, rad or m, as the SQP's merit) for the ``max_slacks`` (default
    ``max(2 n, 100)``) most violated rows; the rest, if any, share one slack scaled by
    their violations (``E_i = x_i``: the fraction of their violation left, the same
    for all), which keeps the QP small when a start violates hundreds of limit rows.
    This is a least-distance problem in ``(z', t)`` (the same solver as the SQP's QP)
    that is always feasible: ``z' = z`` with ``t0 = rho x`` (``rho`` for the shared
    slack) meets it, with ``rho = rho_0 / max(1, max x)``: far from feasible the weight
    is lowered so that ``|t0|`` stays of order ``rho_0``. A violation x costs
    ``rho^2 x^2``, so the step minimises the sum of squared violations of the
    linearisation within the trust region first (the quadratic-penalty form of the
    elastic mode / feasibility restoration of SQP methods) and ``|z'|^2`` after;
    the SQP keeps it when the same measure of the *true* constraints decreases
    (:func:`violation_sum_squares`). The SQP passes the rows shifted to its iterate
    (``lo - C z_k <= C y <= hi - C z_k``, ``z = 0``, the step ``y = z' - z_k``), so that
    the restoration's regulariser is the step's length, not the plan's distance from
    the prior: ``|z'|^2`` pulled each restoration step back towards the prior, and where
    the feasible set is far (QA: velocity limits at 0.95 / 0.9 / 0.85 of the peak speed
    and a sphere on the path, optimum ``|z|^2`` 4.4e4 to 4.2e5 at ``|z|`` 58) the
    restoration stalled at a violating plan ("not_converged" after 100 iterations).

    Returns
    -------
    qp : WhitenedQP
        Rows ``[C, E / rho]`` of the movable rows (scale 1: normalised units).
    x0 : (n + k,) array
        The feasible start ``(z, t0)``.
    box : ((n + k,), (n + k,)) arrays
        The trust region on z' (t unbounded: -inf, inf).
    """
    movable = qp.scale > 0
    C, lo, hi, scale = qp.C[movable], qp.lo[movable], qp.hi[movable], qp.scale[movable]
    r = C @ z
    below, above = lo - r > 0, r - hi > 0
    viol = np.where(below, lo - r, np.where(above, hi - r, 0.0))  # signed, normalised
    units = viol * scale  # in the rows' own units (rad, m), as the SQP's merit
    bad = np.flatnonzero(below | above)
    bad = bad[np.argsort(-np.abs(units[bad]), kind="stable")]
    cap = max(2 * z.shape[0], 100) if max_slacks is None else max_slacks
    own, common = np.sort(bad[:cap]), bad[cap:]
    rho = rho / max(1.0, float(np.abs(units).max(initial=0.0)))
    k = own.size + (1 if common.size else 0)
    E = np.zeros((C.shape[0], k))
    # Own slacks measure the violation in the row's units: t / rho = s_i * (C z - lo)_i.
    E[own, np.arange(own.size)] = 1.0 / (rho * scale[own])
    t0 = rho * units[own]
    if common.size:
        E[common, -1] = viol[common] / rho
        t0 = np.concatenate([t0, [rho]])
    box = (np.concatenate([z - radius, np.full(k, -np.inf)]),
           np.concatenate([z + radius, np.full(k, np.inf)]))
    eqp = WhitenedQP(np.hstack([C, E]), lo, hi, np.ones(C.shape[0]))
    return eqp, np.concatenate([z, t0]), box


RESCALE = 1e4
"""Factor of the coordinates ``y = z / s`` in which a QP that a backend calls
infeasible is solved once more, ``s = RESCALE max(1, b / MAX_WHITENED_NORM)`` with b
the largest distance of a row's bound from the origin (:func:`_solve_qp`)."""


def _solve_qp(qp: WhitenedQP, z0: FloatArray, working: np.ndarray, options: QPOptions,
              tol: float, factor: FloatArray, radius: float) -> WhitenedSolution:
    """:func:`solve_whitened_qp` (no trust region); when it says "infeasible", the same
    QP once more in coordinates ``y = z / s`` (:data:`RESCALE`; rows ``lo / s <= C y <= hi / s``,
    tolerances divided by s: the same feasible set and minimiser, ``z = s y``), kept
    when it is solved, its ``z`` meets the rows within ``tol`` and the plan lies within
    the box of the infeasibility certificates, ``|L z|_inf <= radius`` (``factor`` L;
    :data:`~promplan.solvers.constrained.infeasibility.BOX_FACTOR` ``max(1, |mu'|)``:
    parameters farther out are no plan, and the certificate proves the rest
    infeasible within that box).

    A backend's "infeasible" is no proof: LDP refuses solutions beyond
    ``MAX_WHITENED_NORM`` standard deviations from the mean, and clarabel stops on
    "primal infeasible" at such distances (QA: one demonstration fitted with
    ``cov_floor_abs=1e-12``, a via-point 0.3 off the demo and a limit 0.01 above it:
    feasible at ``|z| = 2.0e6``, "infeasible" from both). The SQP's proof of
    infeasibility is the Farkas certificate, not this status.
    """
    sol = solve_whitened_qp(qp, z0=z0, working=working, options=options,
                            fixed_tolerance=tol)
    if sol.status != "infeasible":
        return sol
    # (the largest bound's distance from the origin is a lower bound on |z|)
    moving = qp.scale > 0
    bound = float(np.max(np.maximum(np.maximum(qp.lo[moving], -qp.hi[moving]), 0.0),
                         initial=0.0))
    s = RESCALE * max(1.0, bound / MAX_WHITENED_NORM)
    scaled = WhitenedQP(qp.C, qp.lo / s, qp.hi / s, qp.scale)
    again = solve_whitened_qp(scaled, z0=z0 / s, working=working,
                              options=options._replace(tolerance=options.tolerance / s),
                              fixed_tolerance=tol / s)
    if again.status != "solved":
        return sol._replace(rounds=sol.rounds + again.rounds)
    z = s * again.z
    if (float(qp.violation(z).max(initial=0.0)) > tol
            or float(np.abs(factor @ z).max(initial=0.0)) > radius):
        return sol._replace(rounds=sol.rounds + again.rounds)
    return again._replace(z=z, rounds=sol.rounds + again.rounds)


def solve_constrained_problem(
    problem: ConstrainedProblem,
    *,
    options: SQPOptions | None = None,
    warm_start: WarmStart | None = None,
    deadline: Deadline | None = None,
) -> SolveOutcome:
    """Solve a :class:`ConstrainedProblem` (QP if purely linear, SQP otherwise).

    Parameters
    ----------
    problem : ConstrainedProblem
    options : SQPOptions
    warm_start : WarmStart, optional
        From a previous result with the same linear constraint layout.
    deadline : Deadline, optional
        Wall-clock budget (:class:`promplan.deadline.Deadline`, absolute ``time.time()``
        [s]), checked before every SQP iteration (each one QP with its cutting-plane
        rounds); None: no budget.

    Returns
    -------
    SolveOutcome
        ``status`` in {"solved", "infeasible", "not_converged", "solver_failed"}; on
        infeasibility ``conflicts`` names the constraints (grouped rows).

    Raises
    ------
    DeadlineReached
        ``deadline`` passed before an iteration (stage ``"SQP iteration k"``).
    """
    options = options or SQPOptions()
    t0 = time.perf_counter()
    n = problem.n_whitened
    L = problem.factor
    linear = whiten_blocks(problem.mean, L, problem.blocks, problem.kappa, problem.tightening)
    m_lin = linear.C.shape[0]
    z: FloatArray = np.zeros(n) if problem.start is None else np.array(problem.start)
    work_lin = np.zeros(m_lin, bool)
    if warm_start is not None and warm_start.z.shape == (n,):
        z = np.array(warm_start.z, dtype=float)
        prev = warm_start.active.get("linear")
        if isinstance(prev, np.ndarray) and prev.shape == (m_lin,):
            work_lin = prev.copy()
    tol = options.feasibility_tolerance
    qp_opts = options.qp._replace(tolerance=min(options.qp.tolerance, tol))
    # Plans lie within the box of the infeasibility certificates (parameters' units).
    box_radius = BOX_FACTOR * max(1.0, float(np.abs(problem.mean).max(initial=0.0)))
    has_nl = bool(problem.nonlinear)
    radius = options.trust_radius
    min_radius = 1e-3
    qp_solves = 0
    best: tuple[float, FloatArray] | None = None
    res_z = evaluate_residuals(problem, z, linear) if has_nl else None
    status, message = "not_converged", ""
    conflicts: tuple[Conflict, ...] = ()
    linear_feasible: bool | None = None  # the linear rows alone (checked when needed)
    restorations = 0
    # Chance-tightened nonlinear rows: a first phase with sigma frozen at the iterate
    # (to its fixed point, at most 15 iterations; it picks the side of the obstacles
    # as the deterministic problem does), then the exact linearisation with sigma's
    # gradient to the tightened problem's KKT point. A warm start (a converged earlier
    # solution) starts exact.
    exact = warm_start is not None or not (problem.kappa > 0 and any(
        nl.chance and hasattr(nl, "linearize_tightened") for nl in problem.nonlinear))
    frozen_limit = 15  # the frozen phase's fixed point iteration need not converge
    decided: dict[int, set[int]] = {}  # obstacles whose side was chosen, per constraint
    # Nonlinear rows proven impossible before any iteration (a task point beyond the
    # robot's reach): infeasible, the SQP does not start.
    proven = tuple(c for nl in problem.nonlinear if hasattr(nl, "proven_conflicts")
                   for c in nl.proven_conflicts(tol))
    if proven:
        proven_why = "task via-points no configuration meets: " + "; ".join(
            why for nl in problem.nonlinear if hasattr(nl, "explain_proven")
            for why in [nl.explain_proven(tol)] if why)
    else:  # (a task point the obstacle clearance forbids)
        proven, why = proven_task_clearance_conflicts(problem.nonlinear, tol)
        proven_why = f"task via-points the obstacle clearance forbids: {why}"
    # Constraints with second derivatives (task points) add them to the QP's model,
    # with the multipliers of the previous QP (none at the first iteration).
    curved = any(hasattr(nl, "curvature") for nl in problem.nonlinear)
    multipliers: dict[int, FloatArray] = {}
    it = 0
    for it in range(1, options.max_iterations + 1):
        if proven:
            it, status, conflicts, message = 0, "infeasible", proven, proven_why
            break
        check_deadline(deadline, f"SQP iteration {it}")
        if it > frozen_limit:
            exact = True
        v = problem.params_from_whitened(z)
        nl_blocks = _nonlinear_blocks(problem, v, evaluate=False, exact=exact) \
            if has_nl else []
        nl_qp = whiten_blocks(problem.mean, L, nl_blocks, problem.kappa, problem.tightening)
        qp = WhitenedQP(*(np.concatenate([a, b]) for a, b in zip(linear, nl_qp, strict=True)))
        working = np.concatenate([work_lin, np.ones(nl_qp.C.shape[0], bool)])
        box = (z - radius, z + radius) if has_nl else None
        B = (lagrangian_curvature(problem, z, multipliers) if multipliers else None)
        sol = None
        if B is not None:
            sol = solve_with_curvature(qp, z, B, working, radius, qp_opts, tol)
            qp_solves += sol.rounds
            if sol.status != "solved":  # (the same rows: the plain QP says what is wrong)
                sol, B = None, None
        if sol is None and not has_nl:
            sol = _solve_qp(qp, z, working, qp_opts, tol, L, box_radius)
            qp_solves += sol.rounds
        if sol is None:
            sol = solve_whitened_qp(qp, z0=z, working=working, box=box, options=qp_opts,
                                    fixed_tolerance=tol)
            qp_solves += sol.rounds
        if sol.status == "solved" and curved:
            multipliers = estimate_multipliers(problem, qp, sol, z, B, nl_blocks, m_lin)
        restoring = False
        cert_qp, cert_blocks = qp, [*problem.blocks, *nl_blocks]
        if sol.status != "solved" and has_nl:
            # The linearisation has no point in the trust region. That proves nothing
            # about the nonlinear problem, unless the linear rows alone (via-points,
            # limits, walls) are infeasible: checked once, then a restoration step.
            if linear_feasible is None:
                lin_sol = _solve_qp(linear, z, work_lin, qp_opts, tol, L, box_radius)
                qp_solves += lin_sol.rounds
                linear_feasible = lin_sol.status == "solved"
                if not linear_feasible:
                    sol, cert_qp, cert_blocks = lin_sol, linear, list(problem.blocks)
            pinned = _violated_pinned_rows(problem, v, tol) if linear_feasible else ()
            if pinned:
                # Rows no step can change, violated: proven (the linearised rows then
                # name the conflict, the via-points that pin them included).
                conflicts = (*pinned, *_pinning_via_points(problem, pinned))
                status = "infeasible"
                message = ("nonlinear constraints violated where the distribution has no "
                           "variance (their inputs are pinned by exact via-points)")
                break
            side_z = None
            if linear_feasible:
                # A path through an obstacle, pushed to a side that walls or limits close?
                problem, side_z, solves = _choose_sides(problem, v, linear, qp_opts, tol,
                                                        exact, decided)
                qp_solves += solves
            if linear_feasible and side_z is not None:
                # Towards the chosen side's least-norm plan (outside the tangent
                # half-spaces), within the trust region: that plan comes from one
                # linearisation without trust region and can be very far (QA: a step of
                # 7.5e4 to |z|^2 = 5.6e9 where the optimum is 8846). Judged as a
                # restoration step (the violation must fall), re-linearised after.
                direction = side_z - z
                reach = float(np.abs(direction).max(initial=0.0))
                if reach > radius:
                    direction = direction * (radius / reach)
                sol = sol._replace(status="solved", z=z + direction, working=working)
                restoring = True
            elif linear_feasible:
                # About the iterate: y = z' - z (|y|^2 regularises the step, the
                # violation decides; |z'|^2 pulled the restoration back to the prior
                # and stalled it short of a far feasible set, QA: 4 of 15 arm cases
                # with binding velocity limits and spheres solved, now 15).
                r_z = qp.C @ z
                eqp, x0, ebox = elastic_qp(
                    WhitenedQP(qp.C, qp.lo - r_z, qp.hi - r_z, qp.scale), np.zeros(n), radius)
                rsol = solve_whitened_qp(eqp, z0=x0, box=ebox, options=qp_opts)
                qp_solves += rsol.rounds
                if rsol.status != "solved" and qp_opts.solver != "clarabel":
                    # Feasible by construction (at x0): a failure is the backend's.
                    rsol = solve_whitened_qp(eqp, z0=x0, box=ebox,
                                             options=qp_opts._replace(solver="clarabel"))
                    qp_solves += rsol.rounds
                target: FloatArray | None = (z + rsol.z[:n] if rsol.status == "solved"
                                             else None)
                if target is None:
                    # Both backends failed on an ill-conditioned elastic QP (QA: rows of
                    # norm 88 at |z| = 8e3): the restoration only needs a point of lower
                    # violation, which a step along the merit's gradient may give.
                    target = merit_descent_step(problem, z, linear, radius)
                if target is None:
                    status, message = "not_converged", (
                        "the linearised constraints are infeasible in the trust region, "
                        f"the restoration QP failed ({rsol.message}) and no step along the "
                        "gradient of the sum of squared violations lowers it")
                    break
                sol = sol._replace(status="solved", z=target, working=working)
                restoring = True
                restorations += 1
        if sol.status != "solved":
            # Infeasible for sure only with a Farkas certificate (solvers also stop on
            # "insufficient progress" for nearly infeasible problems), and only of
            # linear rows: of the problem's own (via-points, limits, walls), never of a
            # linearisation. The equalities conditioned away (exact via-points) take
            # part in it.
            size = float(np.abs(problem.mean).max(initial=0.0))
            conflicts = find_conflicts(cert_qp, cert_blocks, L, tolerance=tol,
                                       candidates=sol.working, scale=size)
            if not conflicts and sol.message == FIXED_VIOLATED:
                # A fixed row off by just over tol: the LP cannot resolve a margin of
                # round-off size. The only point that row admits violates it by more
                # than a solved result may, so a certificate of the rows relaxed by
                # tol / 2 (a proof that the exact rows cannot hold) is the answer.
                conflicts = find_conflicts(cert_qp, cert_blocks, L, tolerance=0.5 * tol,
                                           candidates=sol.working, scale=size)
            if conflicts:
                status, message = "infeasible", sol.message or "constraints conflict"
            else:
                status, message = "solver_failed", sol.message
            break
        if not restoring:
            work_lin = sol.working[:m_lin] | work_lin
        if not has_nl:
            z = sol.z
            status = "solved"
            break
        step = sol.z - z
        if res_z is None:
            res_z = evaluate_residuals(problem, z, linear)
        viol_old = _violation(res_z)
        # a restoration step that no longer moves: shrink the region, then (below) a
        # descent step on the merit or 'locally infeasible', as for a rejected step
        stalled = restoring and bool(
            np.linalg.norm(step) <= options.step_tolerance * (1 + np.linalg.norm(z)))
        if stalled and radius > min_radius:
            radius = max(radius * 0.5, min_radius)
            continue
        if (not restoring and _converged(z, sol.z, options.step_tolerance)
                and viol_old <= tol):
            # The QP at z returns z: a KKT point of the linearisation that already holds
            # the true constraints (typical for a warm start); no new evaluation needed.
            if not exact:
                exact = True
                continue
            status = "solved"
            break
        tau = 1.0
        accepted = False
        merit_old = (violation_sum_squares(problem, z, linear) if restoring and not stalled
                     else 0.0)
        for trial in range(0 if stalled else 8):
            cand = z + tau * step
            res_c = evaluate_residuals(problem, cand, linear)
            viol_c = _violation(res_c)
            # Restoration must reduce the violation (its own merit, the sum of squares);
            # an optimality step may keep it.
            if (viol_c <= tol or violation_sum_squares(problem, cand, linear) < merit_old) \
                    if restoring else viol_c <= max(options.accept_violation, viol_old):
                accepted = True
                break
            if not restoring and trial == 0:
                # The full step broke the nonlinear equalities by their curvature (the
                # Maratos effect): corrected back onto their linearisation at z, once.
                corrected = second_order_correction(problem, cand, nl_blocks)
                if corrected is not None:
                    res_s = evaluate_residuals(problem, corrected, linear)
                    if _violation(res_s) <= max(options.accept_violation, viol_old):
                        cand, res_c, accepted = corrected, res_s, True
                        break
            tau *= 0.5
        if restoring and not accepted:
            # No reduction along the step: shrink the trust region and re-linearise here.
            if radius <= min_radius:
                descent = merit_descent_step(problem, z, linear, options.trust_radius)
                if descent is not None:
                    z, res_z, radius = descent, None, max(radius, options.trust_radius)
                    restorations += 1
                    continue
                status, message = "not_converged", _locally_infeasible(viol_old)
                break
            radius = max(radius * 0.25, min_radius)
            continue
        if not restoring and not accepted:
            # Every step length breaks the acceptance rule (the linearisation is poor at
            # this scale): stay, and re-solve in a smaller trust region. (Taking the last,
            # shortest candidate anyway let the iterates drift out of the feasible set,
            # 2e-4 to 8e-4 over 100 iterations below IPOPT's objective: QA, arm, alpha
            # 0.05.) In the frozen phase the frozen sigma is that poor model: go exact.
            if not exact:
                exact = True
                continue
            if radius > min_radius:
                radius = max(radius * 0.25, min_radius)
                continue
            status, message = "not_converged", (
                "no step within the smallest trust region keeps the constraints within "
                f"{options.accept_violation:g}")
            if best is not None:
                z = best[1]
                message += " (returning the best feasible iterate)"
            break
        if tau < 1.0:
            radius = max(radius * 0.5, min_radius)
        elif float(np.max(np.abs(step), initial=0.0)) >= 0.99 * radius:
            # A full step that the trust region cut short: the model is good, widen it
            # (a far first iterate takes fewer iterations of at most radius each).
            radius *= 2.0
        z_prev, z, res_z = z, cand, res_c
        if options.verbose:
            print(f"sqp {it}: |z|^2={z @ z:.6g} viol={_violation(res_z):.3g} tau={tau:.3g} "
                  f"step={np.linalg.norm(z - z_prev):.3g} radius={radius:.3g} "
                  f"rows={qp.C.shape[0]} rounds={sol.rounds}"
                  + (" (restoration)" if restoring else ""))
        if _violation(res_z) <= tol:
            obj = float(z @ z)
            if best is None or obj <= best[0]:
                best = (obj, z.copy())
        if restoring:
            continue
        small_step = _converged(z_prev, z, options.step_tolerance)
        # Rows of tiny variance (an exactly conditioned task via-point) leave round-off
        # steps that do not change the objective: stop on a stalled objective as well.
        stalled = abs(float(z @ z - z_prev @ z_prev)) <= 1e-9 * (1 + float(z_prev @ z_prev))
        if (small_step or stalled) and _violation(res_z) <= tol:
            if not exact:
                exact = True
                continue
            status = "solved"
            break
    else:
        message = f"SQP stopped after {options.max_iterations} iterations"
        if restorations:
            message += (f" ({restorations} restoration steps: the linearised constraints "
                        "were infeasible)")
        if best is not None:
            z = best[1]
            message += " (returning the best feasible iterate)"
    residuals = evaluate_residuals(problem, z, linear)
    if status == "solved" and _violation(residuals) > tol:
        status, message = "not_converged", "constraints violated beyond tolerance"
    z = np.array(z, dtype=float)
    v = problem.params_from_whitened(z)
    freeze(z, v)
    warm = WarmStart(z, {"linear": work_lin})
    return SolveOutcome(status, v, z, it, qp_solves, residuals, conflicts, warm,
                        time.perf_counter() - t0, message)
