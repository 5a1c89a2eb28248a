"""The CasADi/IPOPT variant of the arm's obstacle clearance (capsule links against
spheres, exact forward kinematics) cross-checks the SQP on the linearised distance:
same whitened objective, same via-point and limit rows, same clearance phases."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.errors import InvalidInputError
from promplan.geometry.collision import check_trajectory
from promplan.geometry.scene import Obstacle, Scene
from promplan.solvers.constrained import JointLimits, condition_constrained
from promplan.solvers.constrained.conditioning import phase_grid
from promplan.solvers.constrained.ipopt import solve_ipopt
from promplan.solvers.constrained.limits import limit_blocks
from promplan.solvers.constrained.problem import ConstrainedProblem, whitening_factor
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.solvers.constrained.scenarios import ArmReaching, arm_reaching
from promplan.solvers.constrained.sqp import SQPOptions
from promplan.solvers.constrained.viapoints import via_point_blocks

STEPS = 40
D_SAFE = 0.02


@pytest.fixture(scope="module")
def arm() -> ArmReaching:
    return arm_reaching(1, n_steps=STEPS, n_basis=10)


def _problem(arm: ArmReaching, cl: RobotClearance, kappa: float = 0.0) -> ConstrainedProblem:
    """The problem condition_constrained builds: conditioned on the goal, limits on the
    step grid plus the via-point phase, the clearance as the nonlinear block."""
    lims = JointLimits.from_robot(arm.robot).validated(arm.promp.n_dofs)
    phase = np.union1d(phase_grid(STEPS), [arm.goal.phase])
    cond = arm.promp.condition([arm.goal]).promp
    blocks = (*via_point_blocks(arm.promp, [arm.goal]), *limit_blocks(arm.promp, lims, phase))
    return ConstrainedProblem(np.array(cond.mean), whitening_factor(cond.cov), blocks, (cl,),
                              kappa)


def test_sqp_and_ipopt_agree_on_the_arm(arm: ArmReaching) -> None:
    phase = np.linspace(0, 1, STEPS)
    cl = RobotClearance(arm.promp, arm.robot, arm.scene, phase, d_safe=D_SAFE)
    prior = check_trajectory(arm.robot, arm.scene, arm.promp.mean_trajectory(phase))
    assert prior.distance.min() < D_SAFE  # the sphere sits on the prior's mean path
    opts = SQPOptions(step_tolerance=1e-9, feasibility_tolerance=1e-9)
    r = condition_constrained(arm.promp, via_points=[arm.goal],
                              limits=JointLimits.from_robot(arm.robot), clearance=cl,
                              steps=STEPS, options=opts)
    assert r.status == "solved"
    # The SQP's between-steps check may have added phases to the clearance grid: IPOPT
    # gets the same grid (the result's warm start carries it).
    refined = r.warm_start.active.get("refined_phases", {}).get(0)
    grid = cl if refined is None else cl.with_phases(refined)
    ip = solve_ipopt(_problem(arm, grid))
    assert ip.status == "solved"
    np.testing.assert_allclose(ip.z @ ip.z, r.objective, rtol=1e-3)
    Q_ip = arm.promp.with_params(ip.v, arm.promp.cov).mean_trajectory(phase)
    np.testing.assert_allclose(Q_ip, r.promp.mean_trajectory(phase), atol=1e-3)
    rep = check_trajectory(arm.robot, arm.scene, Q_ip)
    assert rep.distance.min() >= D_SAFE - 1e-4
    np.testing.assert_allclose(Q_ip[-1], arm.goal.value, atol=1e-6)
    assert np.all(Q_ip <= arm.robot.q_max + 1e-6) and np.all(Q_ip >= arm.robot.q_min - 1e-6)


def test_chance_tightened_clearance_matches_the_collision_jacobians(arm: ArmReaching) -> None:
    """With kappa > 0 every pair keeps ``d - kappa |dd/dv L| >= d_safe`` at IPOPT's
    solution, the standard deviation from the collision module's own Jacobians."""
    cl = RobotClearance(arm.promp, arm.robot, arm.scene, np.linspace(0, 1, 20),
                        d_safe=D_SAFE)
    kappa = 1.0
    prob = _problem(arm, cl, kappa)
    ip = solve_ipopt(prob)
    assert ip.status == "solved"
    lin = cl.evaluate(ip.v)
    sigma = np.linalg.norm(lin.jacobian @ prob.factor, axis=1)
    assert np.min(lin.values - kappa * sigma) >= D_SAFE - 1e-6
    assert np.min(lin.values) >= D_SAFE + 1e-3  # the tightening moved the mean away
    det = solve_ipopt(_problem(arm, cl))
    assert ip.z @ ip.z > det.z @ det.z


def test_non_sphere_obstacles_are_refused(arm: ArmReaching) -> None:
    box = Scene((Obstacle.box("table", [0.3, 0.3, 0.02], np.eye(4)),))
    cl = RobotClearance(arm.promp, arm.robot, box, np.linspace(0, 1, 5), d_safe=D_SAFE)
    with pytest.raises(InvalidInputError, match="sphere"):
        solve_ipopt(_problem(arm, cl))
