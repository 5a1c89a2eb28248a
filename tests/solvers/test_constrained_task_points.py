"""Task-space via-points: constraint curvature in the SQP, the limit-aware IK start,
the task-conditioned covariance, and optional arguments given as None."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.errors import InvalidInputError
from promplan.geometry.kinematics import frame_jacobians, frame_positions
from promplan.geometry.robot import load_robot
from promplan.solvers.constrained import (
    JointLimits,
    SQPOptions,
    TaskViaPoint,
    condition_constrained,
)
from promplan.solvers.constrained.scenarios import ArmReaching, arm_reaching
from promplan.solvers.constrained.task_start import joint_targets
from promplan.solvers.constrained.viapoints import (
    TaskViaPointConstraint,
    condition_task_via_points,
)
from promplan.solvers.promp import ProMP, fit_promp

STEPS = 60


@pytest.fixture(scope="module")
def arm() -> ArmReaching:
    return arm_reaching(1, n_steps=STEPS, n_basis=10)


@pytest.fixture(scope="module")
def narrow() -> ProMP:
    """Five nearly identical straight demos: a prior with 4 directions of variance (the
    others at the fit's floor), so any far task point leaves its span."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 50)[:, None]
    demos = [t * (0.5 + 0.05 * rng.standard_normal(7)) for _ in range(5)]
    return fit_promp(demos, n_basis=10, duration=2.0).promp


def _stationarity(promp: ProMP, robot: object, result: object, phase: float) -> float:
    """Relative residual of ``z + J^T lambda = 0`` (least squares over lambda) at an
    unconstrained-but-for-the-task-point optimum, in the prior's whitened metric."""
    from promplan.solvers.constrained.problem import whitening_factor

    L = whitening_factor(promp.cov, reference=float(np.linalg.eigvalsh(promp.cov)[-1]))
    v = result.promp.mean  # type: ignore[attr-defined]
    z = np.linalg.lstsq(L, v - promp.mean, rcond=None)[0]
    q = result.promp.mean_trajectory([phase])  # type: ignore[attr-defined]
    J = frame_jacobians(robot, q)[0, :3] @ promp.design([phase]) @ L  # type: ignore[arg-type]
    lam = np.linalg.lstsq(J.T, -z, rcond=None)[0]
    return float(np.linalg.norm(z + J.T @ lam) / np.linalg.norm(z))


def test_curvature_is_the_second_derivative_of_the_rows(arm: ArmReaching) -> None:
    points = [TaskViaPoint(0.6, np.array([0.3, 0.2, 0.4])),
              TaskViaPoint(1.0, np.array([0.2, 0.1, 0.5]))]
    task = TaskViaPointConstraint(arm.promp, arm.robot, points)
    rng = np.random.default_rng(0)
    v = arm.promp.mean + 0.1 * rng.standard_normal(arm.promp.mean.size)
    lam = rng.standard_normal(6)
    B = task.curvature(v, lam)
    np.testing.assert_allclose(B, B.T, atol=1e-12)
    d = rng.standard_normal(v.size)
    h = 1e-5

    def grad(x: np.ndarray) -> np.ndarray:
        return task.linearize(x).jacobian.T @ lam

    fd = (grad(v + h * d) - grad(v - h * d)) / (2 * h)
    assert np.abs(B @ d - fd).max() <= 1e-8 * np.abs(fd).max()


def test_far_task_point_converges_in_few_iterations(arm: ArmReaching) -> None:
    """26 standard deviations away, no limits: the Gauss-Newton SQP took 99 iterations
    (linear convergence); with the rows' curvature a handful, at a KKT point."""
    target = np.array([0.3, 0.2, 0.4])
    r = condition_constrained(arm.promp, via_points=[TaskViaPoint(0.6, target)],
                              robot=arm.robot, steps=STEPS)
    assert r.status == "solved" and r.iterations <= 10, (r.status, r.iterations)
    q = r.promp.mean_trajectory([0.6])
    assert np.abs(frame_positions(arm.robot, q)[0] - target).max() <= 1e-6
    assert _stationarity(arm.promp, arm.robot, r, 0.6) <= 1e-5


def test_task_point_that_needs_other_ik_branch_under_limits(narrow: ProMP) -> None:
    """Targets reached at 80 % of random configurations of the range, from a narrow
    prior whose unconstrained mode leaves the range: "not_converged" for 11 of 12
    (restoration from that mode stalled); solved from the limit-aware IK start, on the
    point and inside the position limits."""
    robot = load_robot("arm7")
    limits = JointLimits.from_robot(robot, velocity=False)
    Q = 0.8 * robot.random_configurations(12, np.random.default_rng(5))
    targets = frame_positions(robot, Q)
    solved = 0
    for target in targets[[1, 3, 7, 10]]:
        r = condition_constrained(narrow, via_points=[TaskViaPoint(1.0, target)],
                                  robot=robot, limits=limits, steps=100)
        if r.status != "solved":
            continue
        solved += 1
        Y = r.promp.mean_trajectory(np.linspace(0, 1, 100))
        assert np.all(limits.position_min - 1e-6 <= Y)
        assert np.all(limits.position_max + 1e-6 >= Y)
        end = frame_positions(robot, r.promp.mean_trajectory([1.0]))[0]
        assert np.abs(end - target).max() <= 1e-6
    assert solved == 4


def test_joint_targets_are_on_the_point_inside_the_range(narrow: ProMP) -> None:
    robot = load_robot("arm7")
    lo, hi = robot.q_min, robot.q_max
    q_true = 0.8 * robot.random_configurations(1, np.random.default_rng(5))[0]
    target = frame_positions(robot, q_true[None])[0]
    task = TaskViaPointConstraint(narrow, robot, [TaskViaPoint(1.0, target)])
    Q = joint_targets(task, narrow.mean, narrow.cov, lo, hi)
    assert Q is not None and Q.shape == (1, 7)
    assert np.all(lo <= Q) and np.all(hi >= Q)
    assert np.abs(frame_positions(robot, Q)[0] - target).max() <= 1e-9
    # no configuration in a range that excludes every solution: None
    assert joint_targets(task, narrow.mean, narrow.cov, np.full(7, -1e-3),
                         np.full(7, 1e-3)) is None


def test_task_covariance_is_conditioned_when_the_mean_is_already_on_the_point(
        arm: ArmReaching) -> None:
    """A task point exactly at the prior's end-effector position: no mean change, but
    the variance along the task rows is gone (it was returned unconditioned)."""
    p0 = frame_positions(arm.robot, arm.promp.mean_trajectory([0.6]))[0]
    task = TaskViaPointConstraint(arm.promp, arm.robot, [TaskViaPoint(0.6, p0)])
    mean, cov, resid = condition_task_via_points(arm.promp.mean, arm.promp.cov, task)
    assert resid <= 1e-12
    np.testing.assert_allclose(mean, arm.promp.mean, atol=1e-12)
    J = task.linearize(mean).jacobian
    assert np.abs(J @ cov @ J.T).max() <= 1e-9 * np.abs(J @ arm.promp.cov @ J.T).max()


def test_optional_constraint_arguments_may_be_none(arm: ArmReaching) -> None:
    r = condition_constrained(arm.promp, via_points=None, walls=None, clearance=None,
                              steps=STEPS)
    assert r.status == "solved"
    np.testing.assert_allclose(r.promp.mean, arm.promp.mean, atol=1e-12)
    with pytest.raises(InvalidInputError, match="clearance"):
        condition_constrained(arm.promp, clearance=3.0, steps=STEPS)  # type: ignore[arg-type]


def test_far_task_point_with_limits_and_sqp_options(arm: ArmReaching) -> None:
    """The IK start is used only when the unconstrained mode leaves the range; either
    way a reachable point with limits is solved within the iteration budget."""
    target = np.array([0.3, 0.2, 0.4])
    r = condition_constrained(arm.promp, via_points=[TaskViaPoint(0.6, target)],
                              robot=arm.robot, limits=JointLimits.from_robot(arm.robot),
                              steps=STEPS, options=SQPOptions(max_iterations=30))
    assert r.status == "solved", r.message
    q = r.promp.mean_trajectory([0.6])
    assert np.abs(frame_positions(arm.robot, q)[0] - target).max() <= 1e-6


def test_pinned_violation_names_the_pinned_row_and_its_via_point(arm: ArmReaching) -> None:
    """Self-clearance d_safe above what link5-link7 can ever reach (0.03 m on the arm):
    infeasible, proven at the goal phase that the exact goal pins. The conflicts were a
    linearisation's row at phase 0.73, where every joint still varies (QA)."""
    from promplan.geometry.scene import Scene
    from promplan.solvers.constrained.robot_clearance import RobotClearance

    clear = RobotClearance(arm.promp, arm.robot, Scene(), np.linspace(0, 1, STEPS),
                           d_safe=0.05, self_collision=True)
    r = condition_constrained(arm.promp, via_points=[arm.goal], clearance=clear,
                              limits=JointLimits.from_robot(arm.robot), steps=STEPS)
    assert r.status == "infeasible"
    rows = [c for c in r.conflicts if c.name == "clearance"]
    assert rows and all(c.phases == (1.0,) for c in rows)
    assert ("link5", "link7") in {tuple(clear.pair_name(c.item).split("/")) for c in rows}
    pinning = [c for c in r.conflicts if c.name == "via_point[0]"]
    assert sorted(c.item for c in pinning) == list(range(7))
    assert all(c.phases == (1.0,) for c in pinning)


def _solves_within_limits(arm: ArmReaching, target: list[float]) -> None:
    """The request of a task goal at phase 1 with the robot's limits: solved, exact at
    the goal, within the position and velocity limits on 4001 phases."""
    goal = np.array(target)
    robot = arm.robot
    r = condition_constrained(arm.promp, via_points=[TaskViaPoint(1.0, goal)], robot=robot,
                              limits=JointLimits.from_robot(robot), steps=STEPS)
    assert r.status == "solved", (r.status, r.iterations, r.message)
    x = np.linspace(0, 1, 4001)
    Q, V = r.promp.mean_trajectory(x), r.promp.mean_trajectory(x, 1)
    np.testing.assert_allclose(frame_positions(robot, Q[-1:])[0], goal, atol=1e-6)
    assert (robot.q_max - Q).min() >= -1e-6 and (Q - robot.q_min).min() >= -1e-6
    assert np.all(np.abs(V) <= robot.v_max * (1 + 1e-6) + 1e-6)


@pytest.mark.parametrize("target", [[0.6658, -0.3241, 0.5113], [0.0229, 0.9361, 0.4281]])
def test_far_reachable_goal_under_velocity_limits_is_solved(arm: ArmReaching,
                                                            target: list[float]) -> None:
    """Goals at 80 % and 99 % of the arm's reach, 1.5-1.75 rad of joint travel from the
    prior's end in its 2 s: the starts from the task mode and the IK configuration
    ended ``not_converged`` (100-200 iterations of restoration with the velocity limits
    binding); the fallback start through the IK configuration under the limits (a QP)
    solves them, the plan exact at the goal and within every limit along the path."""
    _solves_within_limits(arm, target)


def test_second_order_correction_lets_a_curved_task_row_take_full_steps(
        arm: ArmReaching) -> None:
    """An arm7 goal at 99 % of its reach under velocity limits: from the limit-feasible
    start the full steps broke the end-effector row by its curvature and were halved
    every other iteration, 100 iterations short of the optimum ("not_converged"); the
    second-order correction keeps the full steps and the request is solved."""
    _solves_within_limits(arm, [0.5392, -0.3143, 1.0436])
