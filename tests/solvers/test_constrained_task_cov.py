"""Task-space via-points (QA B #5, #4): the returned covariance is linearised at the
returned mean, the chance tightening is the one of that covariance, and a limit that
does not bind does not change the answer (the same start candidates with and without
limits)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from promplan.geometry.kinematics import frame_jacobians, frame_positions
from promplan.geometry.robot import Robot, load_robot
from promplan.solvers.constrained import JointLimits, TaskViaPoint, condition_constrained
from promplan.solvers.constrained.scenarios import reaching_demos
from promplan.solvers.promp import ProMP, fit_promp

STEPS = 60
#: The docs' task point (reachable; far enough from the prior that the SQP iterates).
POINT = TaskViaPoint(0.6, [0.3, 0.2, 0.4])


@pytest.fixture(scope="module")
def robot() -> Robot:
    return load_robot("arm7")


@pytest.fixture(scope="module")
def promp() -> ProMP:
    return fit_promp(reaching_demos(n_steps=STEPS), 10, duration=2.0).promp


def _task_std(robot: Robot, result: object, phase: float) -> np.ndarray:
    """Linearised end-effector standard deviation [m] under the returned covariance at
    the returned mean."""
    p = result.promp  # type: ignore[attr-defined]
    q = p.mean_trajectory([phase])
    J = frame_jacobians(robot, q)[0, :3]
    S = J @ p.cov_trajectory([phase], include_noise=False)[0] @ J.T
    return np.sqrt(np.maximum(np.diag(S), 0.0))


def test_covariance_pins_the_task_point_at_the_returned_mean(robot: Robot,
                                                             promp: ProMP) -> None:
    # With the robot's limits the SQP iterates away from its start (QA: the covariance
    # of the start left a std of [4.4, 1.7, 10.3] mm at the returned mean).
    r = condition_constrained(promp, via_points=[POINT], robot=robot, steps=STEPS,
                              limits=JointLimits.from_robot(robot))
    assert r.status == "solved" and r.iterations > 1
    q = r.promp.mean_trajectory([POINT.phase])
    assert np.linalg.norm(frame_positions(robot, q)[0] - POINT.position) < 1e-6
    prior = _task_std(robot, type("R", (), {"promp": promp})(), POINT.phase)
    assert np.all(_task_std(robot, r, POINT.phase) <= 1e-6 * prior.max())


@pytest.mark.parametrize("alpha", [0.2, 0.05])
def test_chance_limits_hold_under_the_returned_covariance(robot: Robot, promp: ProMP,
                                                          alpha: float) -> None:
    r = condition_constrained(promp, via_points=[POINT], robot=robot, steps=STEPS,
                              limits=JointLimits.from_robot(robot), alpha=alpha)
    assert r.status == "solved"
    assert np.all(_task_std(robot, r, POINT.phase) <= 1e-6)
    kappa = float(norm.ppf(1 - alpha))
    grid = np.union1d(np.linspace(0, 1, STEPS), [POINT.phase])
    m, s = r.promp.mean_trajectory(grid), r.promp.std_trajectory(grid, include_noise=False)
    vm = r.promp.mean_trajectory(grid, 1)
    vs = r.promp.std_trajectory(grid, 1, include_noise=False)
    # (the tightening agrees with the returned covariance's within 1e-3 of each std)
    assert np.all(m + kappa * s * (1 - 1e-3) <= robot.q_max + 1e-6)
    assert np.all(m - kappa * s * (1 - 1e-3) >= robot.q_min - 1e-6)
    assert np.all(np.abs(vm) + kappa * vs * (1 - 1e-3) <= robot.v_max + 1e-6)


def test_a_limit_that_does_not_bind_does_not_change_the_task_optimum(robot: Robot,
                                                                     promp: ProMP) -> None:
    # QA: no limits 722.04 (the mode of the task conditioning, a worse local optimum),
    # position limits (inactive at the solution) 324.02.
    free = condition_constrained(promp, via_points=[POINT], robot=robot, steps=STEPS)
    lims = JointLimits(robot.q_min, robot.q_max)
    limited = condition_constrained(promp, via_points=[POINT], robot=robot, steps=STEPS,
                                    limits=lims)
    assert free.status == limited.status == "solved"
    Y = free.promp.mean_trajectory(np.linspace(0, 1, STEPS))
    assert np.all(robot.q_min < Y) & np.all(robot.q_max > Y)  # (the limits are inactive)
    assert free.objective == pytest.approx(limited.objective, rel=1e-6)
    np.testing.assert_allclose(free.promp.mean, limited.promp.mean, atol=1e-5)
