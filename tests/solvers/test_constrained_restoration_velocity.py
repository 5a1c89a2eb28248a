"""Restoration with binding velocity limits and a sphere on the path (QA B #1): the
elastic QP of an infeasible linearisation is taken about the iterate (the step, not
the plan, is what it keeps small), so the restoration reaches the feasible set and
the SQP the optimum; before, its ``|z'|^2`` pulled every restoration step back to the
prior and the SQP stalled "not_converged" at a violating plan."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.geometry.collision import check_trajectory
from promplan.solvers.constrained import JointLimits, condition_constrained
from promplan.solvers.constrained.conditioning import phase_grid
from promplan.solvers.constrained.ipopt import solve_ipopt
from promplan.solvers.constrained.limits import limit_blocks
from promplan.solvers.constrained.problem import ConstrainedProblem, whitening_factor
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.solvers.constrained.scenarios import ArmReaching, arm_reaching
from promplan.solvers.constrained.viapoints import via_point_blocks

STEPS = 40
D_SAFE = 0.02


@pytest.fixture(scope="module")
def arm() -> ArmReaching:
    return arm_reaching(1, n_steps=STEPS, n_basis=10)


@pytest.mark.parametrize("fraction", [0.95, 0.85])
def test_binding_velocity_limits_and_a_sphere_reach_ipopts_optimum(arm: ArmReaching,
                                                                  fraction: float) -> None:
    phase = np.linspace(0, 1, STEPS)
    cond = arm.promp.condition([arm.goal]).promp
    v_max = fraction * np.abs(cond.mean_trajectory(phase, 1)).max(0)
    limits = JointLimits(arm.robot.q_min, arm.robot.q_max, v_max)
    cl = RobotClearance(arm.promp, arm.robot, arm.scene, phase, d_safe=D_SAFE)
    r = condition_constrained(arm.promp, via_points=[arm.goal], limits=limits,
                              clearance=cl, steps=STEPS)
    assert r.status == "solved", r.message
    grid = np.union1d(phase, [arm.goal.phase])
    assert np.all(np.abs(r.promp.mean_trajectory(grid, 1)) <= v_max + 1e-6)
    assert r.residuals.min_clearance >= -1e-6
    # IPOPT (exact kinematics, capsule-sphere distances) on the same problem and grid
    # (the limit grid solved on: STEPS phases, the goal's and those limits_along added).
    refined = r.warm_start.active.get("refined_phases", {}).get(0)
    lims = limits.validated(arm.promp.n_dofs)
    blocks = (*via_point_blocks(arm.promp, [arm.goal]),
              *limit_blocks(arm.promp, lims, r.grid))
    assert set(np.union1d(phase_grid(STEPS), [arm.goal.phase])) <= set(r.grid)
    reference = float(np.linalg.eigvalsh(arm.promp.cov)[-1])
    problem = ConstrainedProblem(np.array(cond.mean),
                                 whitening_factor(cond.cov, reference=reference), blocks,
                                 (cl if refined is None else cl.with_phases(refined),))
    ip = solve_ipopt(problem)
    assert ip.status == "solved"
    np.testing.assert_allclose(r.objective, ip.z @ ip.z, rtol=1e-4)
    rep = check_trajectory(arm.robot, arm.scene, r.promp.mean_trajectory(phase))
    assert rep.distance.min() >= D_SAFE - 1e-4
