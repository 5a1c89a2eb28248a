"""The QP's acceptance is scale-invariant (QA finding 6): the same problem re-timed to a
short duration (acceleration rows of standard deviation 3e7 rad/s^2 and more) is solved
with the same objective, and a failure always says why."""

from __future__ import annotations

import numpy as np
import pytest

import promplan.solvers.constrained.qp as qp_module
from promplan.solvers.constrained import JointLimits, QPOptions, SQPOptions, condition_constrained
from promplan.solvers.constrained.qp import WhitenedQP
from promplan.solvers.constrained.scenarios import point_demos
from promplan.solvers.promp import fit_promp

PHASE = np.linspace(0, 1, 50)


def _solve(duration: float, solver: str = "ldp"):
    promp = fit_promp(point_demos(n_demos=15, n_steps=50), 8, duration=duration).promp
    peak = np.abs(promp.mean_trajectory(PHASE, 2)).max(0)
    limits = JointLimits(acceleration_max=0.5 * peak)
    r = condition_constrained(promp, limits=limits, steps=50,
                              options=SQPOptions(qp=QPOptions(solver=solver)))
    return r, promp, 0.5 * peak


@pytest.fixture(scope="module")
def reference() -> float:
    r, _, _ = _solve(1.0)
    assert r.status == "solved"
    return r.objective


@pytest.mark.parametrize("solver", ["ldp", "clarabel"])
@pytest.mark.parametrize("duration", [1e-3, 1e-4, 1e-6])
def test_short_durations_give_the_same_solved_plan(reference: float, duration: float,
                                                   solver: str) -> None:
    # T = 1e-3 and 1e-4 were "solver_failed" with an empty message (the normalised
    # violation 9e-15 times the row's std 2.9e7 against the absolute 1e-7)
    r, _, amax = _solve(duration, solver)
    assert r.status == "solved", r.message
    np.testing.assert_allclose(r.objective, reference, rtol=1e-6)
    acc = np.abs(r.promp.mean_trajectory(PHASE, 2))
    assert np.all(acc <= amax * (1 + 1e-9))


@pytest.mark.parametrize("factor", [1e-3, 1.0, 1e4, 1e9])
def test_violation_is_relative_to_a_row_std_above_one_unit(factor: float) -> None:
    rng = np.random.default_rng(0)
    C = rng.standard_normal((5, 3))
    lo, hi = -np.ones(5), np.ones(5)
    z = np.full(3, 2.0)
    s = np.linalg.norm(C, axis=1)
    r = (C @ z) / s
    normalised = np.maximum(np.maximum(lo / s - r, r - hi / s), 0.0)  # in std units
    scaled = WhitenedQP.from_rows(factor * C, factor * lo, factor * hi)
    np.testing.assert_allclose(scaled.scale, factor * s, rtol=1e-12)
    # in the rows' units (rad) while a row's std is below one unit, in stds above
    np.testing.assert_allclose(scaled.violation(z), normalised * np.minimum(factor * s, 1.0),
                               rtol=1e-9)
    assert (normalised > 0).sum() >= 2


def test_a_failed_subproblem_always_has_a_message(monkeypatch: pytest.MonkeyPatch) -> None:
    C = np.eye(2)
    qp = WhitenedQP.from_rows(C, np.array([1.0, -np.inf]), np.array([np.inf, np.inf]))
    bad = np.zeros(2)  # violates row 0 by 1
    monkeypatch.setattr(qp_module, "_solve_ldp",
                        lambda *a: ("solver_failed", np.zeros(2), ""))
    status, _, message = qp_module._refined(qp, np.arange(2), bad, None,
                                            QPOptions(solver="osqp"), "")
    assert status == "solver_failed"
    assert "violating its rows by 1" in message and "osqp" in message
