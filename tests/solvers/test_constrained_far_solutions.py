"""Feasible requests whose plan lies far out in the prior's metric (QA B #3): no
"infeasible" on the strength of a backend's norm cap or status, and no conflict that
is not a Farkas certificate (a lone one-sided row never is)."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.solvers.constrained import JointLimits, QPOptions, SQPOptions, condition_constrained
from promplan.solvers.constrained.infeasibility import find_conflicts
from promplan.solvers.constrained.problem import ConstraintBlock
from promplan.solvers.constrained.scenarios import point_demos
from promplan.solvers.constrained.sqp import whiten_blocks
from promplan.solvers.promp import Observation, ProMP, fit_promp

STEPS = 50


def _limit(lower: float, upper: float) -> ConstraintBlock:
    return ConstraintBlock("limit", np.array([[1.0, 0.0]]), np.array([lower]),
                           np.array([upper]), np.array([0.5]), np.array([0]))


def test_the_certificate_box_is_in_parameter_units_not_standard_deviations() -> None:
    # v_0 <= -0.5 under a prior of std 1e-7: 5e6 standard deviations out, but 0.5 in the
    # parameters, well inside the box R = 100 (QA: a lone row reported as the conflict).
    mean, factor = np.zeros(2), 1e-7 * np.eye(2)
    far = [_limit(-np.inf, -0.5)]
    assert find_conflicts(whiten_blocks(mean, factor, far, 0.0), far, factor) == ()
    # ... while v_0 <= -0.5 and v_0 >= 0 conflict: both rows.
    pair = [_limit(-np.inf, -0.5), _limit(0.0, np.inf)]
    found = find_conflicts(whiten_blocks(mean, factor, pair, 0.0), pair, factor)
    assert sorted(c.side for c in found) == ["lower", "upper"]


@pytest.mark.parametrize("solver", ["ldp", "clarabel"])
def test_one_demo_with_a_tiny_covariance_floor_is_solved(solver: str) -> None:
    # QA: one demonstration, cov_floor_abs=1e-12, a via-point 0.3 / 0.1 off the demo and
    # an upper limit 0.01 above it: feasible at |z| = 2e6; "infeasible" with a lone
    # limit row as the conflict. The other backend (osqp) solved it before.
    p = fit_promp(point_demos(n_demos=1, n_steps=STEPS, seed=3), 8,
                  cov_floor_abs=1e-12).promp
    via = Observation(0.5, p.mean_trajectory([0.5])[0] + np.array([0.3, 0.1]))
    limits = JointLimits(None, np.array([np.inf, via.value[1] + 0.01]))
    kw = dict(via_points=[via], limits=limits, steps=STEPS)
    r = condition_constrained(p, options=SQPOptions(qp=QPOptions(solver=solver)), **kw)
    assert r.status == "solved", r.message
    other = condition_constrained(p, options=SQPOptions(qp=QPOptions(solver="osqp")), **kw)
    assert other.status == "solved"
    assert r.objective == pytest.approx(other.objective, rel=1e-6)
    grid = np.union1d(np.linspace(0, 1, STEPS), [0.5])
    assert r.promp.mean_trajectory(grid)[:, 1].max() <= limits.position_max[1] + 1e-6
    np.testing.assert_allclose(r.promp.mean_trajectory([0.5])[0], via.value, atol=1e-9)


@pytest.mark.parametrize("sd", [1e-5, 1e-7])
def test_narrow_prior_plan_scales_with_the_prior(sd: float) -> None:
    # The same request under cov * c^2: the same plan, objective / c^2 (QA: from a prior
    # std of 1e-5 on, "infeasible" naming one position limit row).
    base = fit_promp(point_demos(n_demos=15, n_steps=STEPS), 8).promp
    C0 = np.array(base.cov) / np.linalg.eigvalsh(np.array(base.cov))[-1]
    limits = JointLimits(np.array([-0.5, -0.3]), np.array([3.2, 0.21]))
    via = [Observation(0.5, np.array([2.0, 0.2]))]

    def solve(s: float) -> object:
        p = ProMP(base.basis, 2, np.array(base.mean), C0 * s**2, np.array(base.noise_cov))
        # (limits_along=False: the grid's QP, whose plan scales exactly; the phases a
        # refinement adds are golden-section maxima, placed to round-off)
        return condition_constrained(p, via_points=via, limits=limits, steps=STEPS,
                                     limits_along=False)

    ref, r = solve(1e-3), solve(sd)
    assert ref.status == r.status == "solved", r.message  # type: ignore[attr-defined]
    assert r.objective * sd**2 == pytest.approx(ref.objective * 1e-6, rel=1e-6)  # type: ignore[attr-defined]
    np.testing.assert_allclose(r.promp.mean, ref.promp.mean, atol=1e-8)  # type: ignore[attr-defined]
