"""Conflicts of infeasible constrained requests: the Farkas certificate names the exact
via-points with the limits they fight, and the reported set is irreducible (re-solved
alone it is infeasible; without any one member it is feasible)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.solvers.constrained import (
    Conflict,
    ConstrainedProblem,
    ConstraintBlock,
    JointLimits,
    condition_constrained,
)
from promplan.solvers.constrained.infeasibility import (
    conditioned_directions,
    find_conflicts,
    range_basis,
)
from promplan.solvers.constrained.limits import limit_blocks
from promplan.solvers.constrained.problem import whitening_factor
from promplan.solvers.constrained.scenarios import reaching_demos
from promplan.solvers.constrained.sqp import solve_constrained_problem, whiten_blocks
from promplan.solvers.constrained.viapoints import via_point_blocks
from promplan.solvers.promp import Observation, ProMP, fit_promp

STEPS = 60


@pytest.fixture(scope="module")
def promp() -> ProMP:
    return fit_promp(reaching_demos(n_steps=60), 10, duration=2.0).promp


def _grid(vias: Sequence[Observation]) -> np.ndarray:
    """The phase grid condition_constrained uses (steps plus the via-point phases)."""
    return np.union1d(np.linspace(0, 1, STEPS), [v.phase for v in vias])


def _subproblem_status(promp: ProMP, vias: Sequence[Observation], limits: JointLimits,
                       conflicts: Sequence[Conflict], drop: int | None = None) -> str:
    """Status of the request made of the reported constraints only (minus ``drop``).

    A ``via_point[i]`` conflict keeps DoF ``item`` of via-point i (conditioned on, and
    its equality row); a limit conflict keeps its side of its rows (DoF, phases).
    """
    keep = [c for k, c in enumerate(conflicts) if k != drop]
    named: dict[int, list[int]] = {}
    for c in keep:
        if c.name.startswith("via_point["):
            named.setdefault(int(c.name[10:-1]), []).append(c.item)
    sub_vias = []
    for i, dofs in sorted(named.items()):
        v = vias[i]
        full = list(range(promp.n_dofs)) if v.dofs is None else list(v.dofs)
        values = np.asarray(v.value)[[full.index(j) for j in dofs]]
        sub_vias.append(Observation(v.phase, values, dofs=tuple(dofs)))
    cond = promp.condition(sub_vias).promp if sub_vias else promp
    blocks = list(via_point_blocks(promp, sub_vias))
    by_name = {b.name: b for b in limit_blocks(promp, limits.validated(promp.n_dofs),
                                               _grid(vias))}
    for c in keep:
        if c.name.startswith("via_point["):
            continue
        b = by_name[c.name]
        rows = np.flatnonzero((b.item == c.item) & np.isin(b.phase, c.phases))
        assert rows.size == len(c.phases)
        inf = np.full(rows.size, np.inf)
        lo = b.lower[rows] if c.side == "lower" else -inf
        hi = b.upper[rows] if c.side == "upper" else inf
        blocks.append(ConstraintBlock(c.name, b.A[rows], lo, hi, b.phase[rows], b.item[rows]))
    problem = ConstrainedProblem(np.array(cond.mean), whitening_factor(cond.cov), tuple(blocks))
    return solve_constrained_problem(problem).status


def _assert_irreducible(promp: ProMP, vias: Sequence[Observation], limits: JointLimits,
                        conflicts: Sequence[Conflict]) -> None:
    assert _subproblem_status(promp, vias, limits, conflicts) == "infeasible"
    for k in range(len(conflicts)):
        assert _subproblem_status(promp, vias, limits, conflicts, drop=k) == "solved", \
            f"still infeasible without {conflicts[k]}"


CLOSE = [Observation(0.5, [0.0], dofs=(0,)), Observation(0.52, [2.0], dofs=(0,))]


@pytest.mark.parametrize("with_position", [True, False], ids=["position+velocity", "velocity"])
def test_close_via_points_against_a_velocity_limit_are_named(promp: ProMP,
                                                            with_position: bool) -> None:
    # The QA's case: 2 rad in 0.02 of phase (0.04 s) on DoF 0 against |qdot| <= 0.6.
    bound = np.full(7, 2.5) if with_position else None
    limits = JointLimits(None if bound is None else -bound, bound, np.full(7, 0.6))
    r = condition_constrained(promp, via_points=CLOSE, limits=limits, steps=STEPS)
    assert r.status == "infeasible"
    found = {(c.name, c.side, c.item, c.phases) for c in r.conflicts}
    assert ("via_point[0]", "equal", 0, (0.5,)) in found
    assert ("via_point[1]", "equal", 0, (0.52,)) in found
    vel = [c for c in r.conflicts if c.name == "velocity_limit"]
    assert vel and all(c.side == "upper" for c in vel)  # the climb from 0 to 2
    # DoF 0 only: the other DoFs are free in parameter space, so no irreducible set
    # involves them.
    assert all(c.item == 0 for c in r.conflicts)
    assert _subproblem_status(promp, CLOSE, limits, r.conflicts) == "infeasible"
    # Neither the limit alone nor one via-point with it is infeasible.
    for k in range(len(r.conflicts)):
        if r.conflicts[k].name.startswith("via_point"):
            assert _subproblem_status(promp, CLOSE, limits, r.conflicts, drop=k) == "solved"


def test_one_via_point_outside_a_position_limit(promp: ProMP) -> None:
    limits = JointLimits(np.full(7, -2.5), np.full(7, 2.5), np.full(7, 3.0))
    vias = [Observation(0.4, np.array([2.8]), dofs=(3,))]
    r = condition_constrained(promp, via_points=vias, limits=limits, steps=STEPS)
    assert r.status == "infeasible"
    assert [(c.name, c.side, c.item, c.phases) for c in sorted(r.conflicts)] == [
        ("position_limit", "upper", 3, (0.4,)), ("via_point[0]", "equal", 3, (0.4,))]
    _assert_irreducible(promp, vias, limits, r.conflicts)


def test_feasible_request_has_no_conflicts(promp: ProMP) -> None:
    limits = JointLimits(np.full(7, -2.5), np.full(7, 2.5), np.full(7, 3.0))
    goal = Observation(1.0, promp.mean_trajectory([1.0])[0] + 0.05)
    r = condition_constrained(promp, via_points=[goal, CLOSE[0]], limits=limits, steps=STEPS)
    assert r.status == "solved" and r.conflicts == ()


def test_conditioned_directions_complete_the_range_of_the_factor(promp: ProMP) -> None:
    cond = promp.condition(CLOSE).promp
    L = whitening_factor(cond.cov)
    U = range_basis(L)
    rows = np.vstack([b.A for b in via_point_blocks(promp, CLOSE)])
    Q = conditioned_directions(rows, U)
    assert U.shape[1] + Q.shape[1] == promp.n_params  # a full-rank prior: all of R^M
    np.testing.assert_allclose(U.T @ Q, 0, atol=1e-10)
    np.testing.assert_allclose(Q.T @ Q, np.eye(Q.shape[1]), atol=1e-10)
    # Without the via-point rows the whitened problem cannot name them (H L = 0).
    np.testing.assert_allclose(rows @ L, 0, atol=1e-6 * np.abs(rows).max())


def test_find_conflicts_on_a_feasible_problem_is_empty(promp: ProMP) -> None:
    cond = promp.condition(CLOSE[:1]).promp
    L = whitening_factor(cond.cov)
    limits = JointLimits(np.full(7, -2.5), np.full(7, 2.5)).validated(7)
    blocks = [*via_point_blocks(promp, CLOSE[:1]), *limit_blocks(promp, limits, _grid(CLOSE))]
    qp = whiten_blocks(np.array(cond.mean), L, blocks, 0.0)
    assert find_conflicts(qp, blocks, L, tolerance=1e-6) == ()


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 6), st.integers(6, 41), st.integers(2, 12), st.floats(1.0, 2.0),
       st.booleans())
def test_property_reported_conflicts_are_irreducible(promp: ProMP, dof: int, step: int,
                                                     steps_apart: int, rise: float,
                                                     outside: bool) -> None:
    # Two via-points on one DoF at grid phases ``steps_apart`` steps apart (``2 gap`` s
    # for ``gap`` of phase), ``rise`` rad apart, against a velocity limit of half the
    # mean speed needed (and, when ``outside``, the second one beyond a position limit
    # too): infeasible; the conflicts, re-solved alone, are infeasible and without any
    # one of them feasible.
    phase, gap = step / (STEPS - 1), steps_apart / (STEPS - 1)
    start = float(promp.mean_trajectory([phase])[0, dof])
    vias = [Observation(phase, [start], dofs=(dof,)),
            Observation(phase + gap, [start + rise], dofs=(dof,))]
    top = np.full(7, start + (0.8 if outside else 3.0) * rise)
    limits = JointLimits(-np.full(7, 10.0), top,
                         np.full(7, 0.5 * rise / (gap * promp.duration)))
    r = condition_constrained(promp, via_points=vias, limits=limits, steps=STEPS)
    assert r.status == "infeasible" and r.conflicts
    assert all(c.item == dof for c in r.conflicts)
    assert {"via_point[1]"} <= {c.name for c in r.conflicts}
    _assert_irreducible(promp, vias, limits, r.conflicts)
