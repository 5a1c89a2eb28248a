"""``condition_constrained(limits_along=True)``, the default: the joint limits hold along
the whole movement, not only at the grid phases (the library enforced them on its grid
only; the service's ``plan`` and ``condition_constrained`` refined the grid themselves).
A 2-DoF point ProMP whose velocity peaks lie between 10 grid phases: 1.38 v_max between
them on the grid alone."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from promplan.deadline import Deadline
from promplan.errors import DeadlineReached, InvalidInputError
from promplan.solvers.constrained import JointLimits, condition_constrained
from promplan.solvers.constrained.limits import LIMIT_TOLERANCE
from promplan.solvers.constrained.scenarios import point_demos
from promplan.solvers.promp import Observation, ProMP, fit_promp

from ..deadline_helpers import ExpiresAtStage

DENSE = np.linspace(0, 1, 20_001)
STEPS = 10


@pytest.fixture(scope="module")
def promp() -> ProMP:
    return fit_promp(point_demos(n_demos=10, n_steps=50), 8, duration=0.7).promp


@pytest.fixture(scope="module")
def vmax(promp: ProMP) -> np.ndarray:
    """0.8 of the prior mean's peak speed per DoF [1/s]."""
    return 0.8 * np.abs(promp.mean_trajectory(DENSE, 1)).max(0)


def _allowed(bound: np.ndarray) -> np.ndarray:
    """The bound plus the tolerance of the check (relative to max(1, |bound|))."""
    return bound + LIMIT_TOLERANCE * np.maximum(1.0, np.abs(bound))


def _speed_ratio(r: Any, vmax: np.ndarray) -> float:
    """Largest |qdot| / v_max of the returned mean on the dense grid."""
    return float(np.max(np.abs(r.promp.mean_trajectory(DENSE, 1)) / vmax))


def test_velocity_limits_hold_between_the_grid_phases(promp: ProMP, vmax: np.ndarray) -> None:
    lim = JointLimits(velocity_max=vmax)
    grid_only = condition_constrained(promp, limits=lim, steps=STEPS, limits_along=False)
    assert grid_only.status == "solved"
    assert _speed_ratio(grid_only, vmax) > 1.01  # the grid alone: exceeded between phases
    r = condition_constrained(promp, limits=lim, steps=STEPS)
    assert r.status == "solved", r.message
    v = r.promp.mean_trajectory(DENSE, 1)
    assert np.all(np.abs(v) <= _allowed(vmax))
    assert r.limit_excess is not None and r.limit_excess <= LIMIT_TOLERANCE
    assert "velocity_limit" in r.limit_worst
    # the limits sit on their bound somewhere: the excess is the margin, about 0
    assert r.limit_excess > -1e-3
    # the grid solved on: the 10 phases and those the check added, sorted, read-only
    assert set(np.linspace(0, 1, STEPS)) < set(r.grid)
    assert np.all(np.diff(r.grid) > 0)
    assert not r.grid.flags.writeable
    with pytest.raises(ValueError):
        r.grid[0] = 0.5
    assert r.iterations > grid_only.iterations  # re-solves add up
    # the plan is the optimum of the QP on that grid, which costs more than the grid's
    on_grid = condition_constrained(promp, limits=lim, steps=r.grid, limits_along=False)
    assert r.objective == pytest.approx(on_grid.objective, rel=1e-9)
    assert r.objective > grid_only.objective


def test_limits_along_false_keeps_the_grid_semantics(promp: ProMP, vmax: np.ndarray) -> None:
    lim = JointLimits(velocity_max=vmax)
    r = condition_constrained(promp, limits=lim, steps=STEPS, limits_along=False)
    np.testing.assert_array_equal(r.grid, np.linspace(0, 1, STEPS))
    assert r.limit_excess is None and r.limit_worst == ""
    assert "limit_phases" not in r.warm_start.active
    # on the grid the limits hold (and bind), between the phases not
    v = np.abs(r.promp.mean_trajectory(np.linspace(0, 1, STEPS), 1))
    assert np.all(v <= _allowed(vmax)) and np.isclose(v / vmax, 1.0, atol=1e-6).any()
    assert _speed_ratio(r, vmax) > 1.01


def test_via_point_phases_are_on_the_grid_solved_on(promp: ProMP, vmax: np.ndarray) -> None:
    via = Observation(0.37, promp.mean_trajectory([0.37])[0] + 0.02)
    r = condition_constrained(promp, via_points=[via], limits=JointLimits(velocity_max=vmax),
                              steps=STEPS)
    assert r.status == "solved", r.message
    assert 0.37 in set(r.grid) and set(np.linspace(0, 1, STEPS)) <= set(r.grid)
    assert np.all(np.abs(r.promp.mean_trajectory(DENSE, 1)) <= _allowed(vmax))
    np.testing.assert_allclose(r.promp.mean_trajectory([0.37])[0], via.value, atol=1e-9)


def test_chance_tightened_limits_hold_along_the_movement(promp: ProMP) -> None:
    # a narrow prior (cov / 1e4) so that the tightening fits in the bound
    narrow = ProMP(promp.basis, 2, np.array(promp.mean), np.array(promp.cov) * 1e-4,
                   np.array(promp.noise_cov))
    vmax = 0.8 * np.abs(narrow.mean_trajectory(DENSE, 1)).max(0)
    r = condition_constrained(narrow, limits=JointLimits(velocity_max=vmax), alpha=0.1,
                              steps=STEPS)
    assert r.status == "solved", r.message
    kappa = 1.2815515655446004  # z_{0.9}
    v = np.abs(r.promp.mean_trajectory(DENSE, 1))
    s = r.promp.std_trajectory(DENSE, 1, include_noise=False)
    assert np.all(v + kappa * s <= _allowed(vmax))
    assert r.limit_excess is not None and r.limit_excess <= LIMIT_TOLERANCE
    # the mean alone (no tightening) keeps its margin kappa sigma
    assert np.all(v < vmax)


def test_rounds_running_out_is_not_converged_and_says_where(promp: ProMP,
                                                           vmax: np.ndarray) -> None:
    r = condition_constrained(promp, limits=JointLimits(velocity_max=vmax), steps=STEPS,
                              limit_rounds=0)
    assert r.status == "not_converged" and not r.ok
    assert "velocity_limit" in r.message and "after 0 refinement rounds" in r.message
    assert r.limit_excess is not None and r.limit_excess > 0.01  # (1.38 v_max)
    assert r.limit_worst in r.message
    np.testing.assert_array_equal(r.grid, np.linspace(0, 1, STEPS))


def test_warm_start_starts_from_the_refined_grid(promp: ProMP, vmax: np.ndarray) -> None:
    lim = JointLimits(velocity_max=vmax)
    r = condition_constrained(promp, limits=lim, steps=STEPS)
    added = r.warm_start.active["limit_phases"]
    assert not added.flags.writeable
    assert set(added) == set(r.grid) - set(np.linspace(0, 1, STEPS))
    again = condition_constrained(promp, limits=lim, steps=STEPS, warm_start=r.warm_start)
    assert again.status == "solved"
    assert set(r.grid) <= set(again.grid)
    assert again.objective == pytest.approx(r.objective, rel=1e-9)
    assert again.iterations < r.iterations  # no rounds to redo
    # without limits_along the warm start's phases are not used: the grid is steps
    grid_only = condition_constrained(promp, limits=lim, steps=STEPS, warm_start=r.warm_start,
                                      limits_along=False)
    np.testing.assert_array_equal(grid_only.grid, np.linspace(0, 1, STEPS))


def test_without_limits_nothing_is_checked(promp: ProMP) -> None:
    r = condition_constrained(promp, steps=STEPS)
    assert r.status == "solved" and r.limit_excess is None
    np.testing.assert_array_equal(r.grid, np.linspace(0, 1, STEPS))


def test_refinement_rounds_check_the_deadline(promp: ProMP, vmax: np.ndarray) -> None:
    lim = JointLimits(velocity_max=vmax)
    clock = ExpiresAtStage(stage="limit refinement round 2")
    with pytest.raises(DeadlineReached, match="limit refinement round 2"):
        condition_constrained(promp, limits=lim, steps=STEPS, deadline=clock)
    assert "limit refinement round 1" in clock.seen
    assert clock.seen.index("limit refinement round 1") > 0  # after the first solve
    timed = condition_constrained(promp, limits=lim, steps=STEPS,
                                  deadline=Deadline.after(600.0))
    plain = condition_constrained(promp, limits=lim, steps=STEPS)
    np.testing.assert_array_equal(timed.promp.mean, plain.promp.mean)


@pytest.mark.parametrize(("kw", "argument"), [
    ({"limits_along": "yes"}, "limits_along"),
    ({"limit_rounds": -1}, "limit_rounds"),
    ({"limit_check_phases": [0.5, 1.5]}, "limit_check_phases"),
    ({"limit_check_phases": [[0.5]]}, "limit_check_phases"),
])
def test_bad_options_are_refused_naming_them(promp: ProMP, kw: dict[str, Any],
                                             argument: str) -> None:
    with pytest.raises(InvalidInputError) as err:
        condition_constrained(promp, limits=JointLimits(velocity_max=np.ones(2)), **kw)
    assert err.value.argument == argument
