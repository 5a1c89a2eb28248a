"""One tolerance for a row nothing can move: the QP's fixed-row check, the final check
and the infeasibility certificate agree, so a via-point just past a limit is "solved"
(within feasibility_tolerance) or "infeasible" with a certificate, never
"solver_failed" (QA finding 2)."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.solvers.constrained import JointLimits, SQPOptions, condition_constrained
from promplan.solvers.constrained.scenarios import reaching_demos
from promplan.solvers.promp import Observation, ProMP, fit_promp

LIMITS = JointLimits(np.full(7, -2.5), np.full(7, 2.5))


@pytest.fixture(scope="module")
def arm_promp() -> ProMP:
    return fit_promp(reaching_demos(n_steps=60), 10, duration=2.0).promp


def _solve(promp: ProMP, value: float, tol: float | None = None):
    options = None if tol is None else SQPOptions(feasibility_tolerance=tol)
    return condition_constrained(promp, via_points=[Observation(0.5, [value], dofs=(3,))],
                                 limits=LIMITS, steps=60, options=options)


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("eps", [1e-7, 2e-7, 5e-7, 9e-7])
def test_via_point_within_tolerance_past_limit_is_solved(arm_promp: ProMP, sign: float,
                                                         eps: float) -> None:
    r = _solve(arm_promp, sign * (2.5 + eps))
    assert r.status == "solved", r.message
    assert r.residuals.inequality <= 1e-6
    assert r.residuals.equality <= 1e-8


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("eps", [1.00001e-6, 1.01e-6, 1.2e-6, 1.9e-6, 3e-6, 1e-3])
def test_via_point_beyond_tolerance_past_limit_is_infeasible(arm_promp: ProMP, sign: float,
                                                             eps: float) -> None:
    r = _solve(arm_promp, sign * (2.5 + eps))
    assert r.status == "infeasible", r.message
    side = "upper" if sign > 0 else "lower"
    assert {(c.name, c.side, c.item) for c in r.conflicts} == {
        ("via_point[0]", "equal", 3), ("position_limit", side, 3)}


def test_feasibility_tolerance_is_the_fixed_row_tolerance(arm_promp: ProMP) -> None:
    """A looser feasibility_tolerance moves the boundary with it."""
    assert _solve(arm_promp, 2.5 + 5e-5, tol=1e-4).status == "solved"
    assert _solve(arm_promp, 2.5 + 2e-4, tol=1e-4).status == "infeasible"
