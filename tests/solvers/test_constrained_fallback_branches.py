"""The fallback start of task via-points under limits, one per IK branch: when every
regular start ends "not_converged", the SQP runs from the cheapest limit-feasible
starts through distinct IK configurations of the task point (before: through the one
closest to the prior, which on arm7 could be 37 times dearer to reach within the
velocity limits than another branch), within the request's deadline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from promplan.deadline import Deadline
from promplan.errors import DeadlineReached, InvalidInputError
from promplan.geometry.kinematics import frame_positions
from promplan.geometry.robot import Robot, load_robot_from_file
from promplan.solvers.constrained import (
    JointLimits,
    TaskViaPoint,
    condition_constrained,
)
from promplan.solvers.constrained.conditioning import _budget_before
from promplan.solvers.constrained.limits import LIMIT_TOLERANCE
from promplan.solvers.constrained.result import ConstrainedResult
from promplan.solvers.constrained.scenarios import ArmReaching, arm_reaching
from promplan.solvers.constrained.task_start import (
    BRANCH_TOLERANCE,
    joint_target_candidates,
    joint_targets,
)
from promplan.solvers.constrained.viapoints import TaskViaPointConstraint
from promplan.solvers.promp import ProMP, fit_promp

from ..deadline_helpers import ExpiresAtStage

STEPS = 60
#: arm7 goal at 31 % of its reach (seeded scan of goals at 25-40 %): the regular starts
#: end "not_converged"; through the closest IK configuration the plan is 37 times
#: dearer than through another one.
GOAL = np.array([0.1203, 0.1265, 0.5766])

PLANAR = """<mujoco model="planar"><compiler angle="radian" autolimits="true"/>
<worldbody><body name="base">
 <body name="upper"><joint name="shoulder" type="hinge" axis="0 0 1" range="-3 3"/>
  <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
  <body name="fore" pos="0.5 0 0">
   <joint name="elbow" type="hinge" axis="0 0 1" range="{elbow}"/>
   <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
   <site name="ee" pos="0.4 0 0"/>
  </body></body></body></worldbody></mujoco>"""


@pytest.fixture(scope="module")
def arm() -> ArmReaching:
    return arm_reaching(1, n_steps=STEPS, n_basis=10)


def _request(promp: ProMP, robot: Robot, goal: np.ndarray, limits: JointLimits,
             **kw: object) -> ConstrainedResult:
    return condition_constrained(promp, via_points=[TaskViaPoint(1.0, goal)], robot=robot,
                                 limits=limits, steps=STEPS, **kw)  # type: ignore[arg-type]


def _assert_plan_meets(result: ConstrainedResult, robot: Robot, goal: np.ndarray,
                       limits: JointLimits) -> None:
    """Solved, exact at the goal, within the position and velocity limits on 4001
    phases up to ``LIMIT_TOLERANCE`` (the limits hold along the path, not only on the
    grid)."""
    assert result.status == "solved", (result.status, result.iterations, result.message)
    x = np.linspace(0, 1, 4001)
    Q, V = result.promp.mean_trajectory(x), result.promp.mean_trajectory(x, 1)
    np.testing.assert_allclose(frame_positions(robot, Q[-1:])[0], goal, atol=1e-6)
    lo, hi, v_max = limits.position_min, limits.position_max, limits.velocity_max
    assert lo is not None and hi is not None and v_max is not None
    assert np.all(Q - hi <= LIMIT_TOLERANCE * np.maximum(1.0, np.abs(hi)))
    assert np.all(lo - Q <= LIMIT_TOLERANCE * np.maximum(1.0, np.abs(lo)))
    assert np.all(np.abs(V) <= v_max + LIMIT_TOLERANCE * np.maximum(1.0, v_max))


def test_another_ik_branch_gives_a_far_cheaper_plan(arm: ArmReaching) -> None:
    """The 31 % goal: the regular starts end "not_converged" (fallback_starts=0); the
    fallback through the closest IK configuration only (its screening stopped at the
    second branch by the deadline) gave 43030, the branches' fallback 1158.7, on
    another branch, with the goal and every limit met."""
    robot, limits = arm.robot, JointLimits.from_robot(arm.robot)
    regular = _request(arm.promp, robot, GOAL, limits, fallback_starts=0)
    assert regular.status == "not_converged"
    closest_only = ExpiresAtStage(stage="fallback screening 2")
    one = _request(arm.promp, robot, GOAL, limits, deadline=closest_only)
    assert "fallback screening 2" in closest_only.seen  # (the fallback ran)
    _assert_plan_meets(one, robot, GOAL, limits)
    clock = ExpiresAtStage(stage="no such stage")
    best = _request(arm.promp, robot, GOAL, limits, deadline=clock)
    assert "fallback start 1" in clock.seen
    _assert_plan_meets(best, robot, GOAL, limits)
    assert best.objective < 0.1 * one.objective, (best.objective, one.objective)
    # on another IK branch than the closest configuration's (and the single branch's plan)
    task = TaskViaPointConstraint(arm.promp, robot, [TaskViaPoint(1.0, GOAL)])
    closest = joint_targets(task, arm.promp.mean, arm.promp.cov, robot.q_min, robot.q_max)
    assert closest is not None
    end = best.promp.mean_trajectory([1.0])[0]
    assert np.abs(end - closest[0]).max() > 0.5
    assert np.abs(end - one.promp.mean_trajectory([1.0])[0]).max() > 0.5


def test_later_starts_stop_at_the_deadline_and_more_starts_find_lower_plans(
        arm: ArmReaching) -> None:
    """An arm7 goal at 39 % of its reach: the cheapest limit-feasible start ends at
    1772 (its IK branch's plan, also the closest configuration's), the second at 621.
    A deadline reached at the second start stops the fallback there with the first
    start's plan (no DeadlineReached); without it the lower plan is returned."""
    robot, limits = arm.robot, JointLimits.from_robot(arm.robot)
    goal = np.array([0.1355, 0.3221, 0.4695])
    clock = ExpiresAtStage(stage="fallback start 2")
    first = _request(arm.promp, robot, goal, limits, deadline=clock)
    assert "fallback start 2" in clock.seen
    _assert_plan_meets(first, robot, goal, limits)
    best = _request(arm.promp, robot, goal, limits)
    _assert_plan_meets(best, robot, goal, limits)
    assert best.objective < 0.5 * first.objective, (best.objective, first.objective)


def test_branch_candidates_are_distinct_configurations_on_the_points(
        arm: ArmReaching) -> None:
    """One point and two: every candidate puts the frame on each point within the
    range, the first is joint_targets' answer, a point's configurations are distinct
    branches (at least BRANCH_TOLERANCE apart)."""
    robot, mean, cov = arm.robot, arm.promp.mean, arm.promp.cov
    lo, hi = robot.q_min, robot.q_max
    second = frame_positions(robot, arm.promp.mean_trajectory([0.5]))[0] + [0.1, 0.0, -0.1]
    for points in ([TaskViaPoint(1.0, GOAL)],
                   [TaskViaPoint(0.5, second), TaskViaPoint(1.0, GOAL)]):
        task = TaskViaPointConstraint(arm.promp, robot, points)
        cands = joint_target_candidates(task, mean, cov, lo, hi)
        assert len(cands) >= 2
        np.testing.assert_array_equal(cands[0], joint_targets(task, mean, cov, lo, hi))
        for Q in cands:
            assert Q.shape == (len(points), 7)
            assert np.all(lo <= Q) and np.all(hi >= Q)
            for k, pt in enumerate(points):
                assert np.abs(frame_positions(robot, Q[k:k + 1])[0] - pt.position).max() \
                    <= 1e-9
        last = np.array([Q[-1] for Q in cands])  # (the goal's: the most branches)
        gaps = np.abs(last[:, None] - last[None]).max(-1)
        assert np.all(gaps[~np.eye(len(last), dtype=bool)] > BRANCH_TOLERANCE)
    # no configuration in a range that excludes every solution: none
    assert joint_target_candidates(task, mean, cov, np.full(7, -1e-3),
                                   np.full(7, 1e-3)) == []


@pytest.fixture(scope="module")
def planar_prior() -> ProMP:
    """A planar two-link arm's prior: shoulder 0 -> 0.2 rad, elbow near 1 rad, in 2 s."""
    t = np.linspace(0, 1, 60)
    demos = [np.stack([0.2 * t + 0.03 * k, 1.0 + 0.1 * t + 0.02 * k * np.sin(np.pi * t)], 1)
             for k in range(-3, 4)]
    return fit_promp(demos, n_basis=8, duration=2.0).promp


def _planar(tmp_path: Path, elbow: str) -> Robot:
    path = tmp_path / "planar.xml"
    path.write_text(PLANAR.format(elbow=elbow))
    return load_robot_from_file(path)


def test_a_single_ik_branch_is_the_fallbacks_only_start(tmp_path: Path,
                                                         planar_prior: ProMP) -> None:
    """A planar two-link arm: a point has two IK configurations (the elbow mirrored),
    one when the elbow's range excludes the other; with that one the regular starts
    end "not_converged" (velocity limits binding: the shoulder turns 2.2 rad in 2 s
    at 1.5 rad/s) and the fallback from the single branch solves the request."""
    q_goal = np.array([2.4, 1.2])
    free = _planar(tmp_path, "-3 3")
    goal = frame_positions(free, q_goal[None])[0]
    task = TaskViaPointConstraint(planar_prior, free, [TaskViaPoint(1.0, goal)])
    both = joint_target_candidates(task, planar_prior.mean, planar_prior.cov,
                                   free.q_min, free.q_max)
    elbows = sorted(float(Q[0, 1]) for Q in both)
    np.testing.assert_allclose(elbows, [-1.2, 1.2], atol=1e-6)
    robot = _planar(tmp_path, "0.05 3")
    task = TaskViaPointConstraint(planar_prior, robot, [TaskViaPoint(1.0, goal)])
    one = joint_target_candidates(task, planar_prior.mean, planar_prior.cov, robot.q_min,
                                  robot.q_max)
    assert len(one) == 1
    np.testing.assert_allclose(one[0][0], q_goal, atol=1e-6)
    limits = JointLimits(robot.q_min, robot.q_max, np.array([1.5, 1.5]))
    regular = _request(planar_prior, robot, goal, limits, fallback_starts=0)
    assert regular.status == "not_converged"
    clock = ExpiresAtStage(stage="no such stage")
    r = _request(planar_prior, robot, goal, limits, deadline=clock)
    assert "fallback screening 1" in clock.seen and "fallback screening 2" not in clock.seen
    _assert_plan_meets(r, robot, goal, limits)


@pytest.mark.parametrize("stage", ["fallback screening 1", "fallback start 1"])
def test_the_first_branch_and_start_raise_at_the_deadline(arm: ArmReaching,
                                                          stage: str) -> None:
    """The fallback's first branch and first start run under the request's deadline
    (DeadlineReached naming the stage, as every other stage); the later ones stop
    there instead (test_another_ik_branch_gives_a_far_cheaper_plan)."""
    with pytest.raises(DeadlineReached, match=stage):
        _request(arm.promp, arm.robot, GOAL, JointLimits.from_robot(arm.robot),
                 deadline=ExpiresAtStage(stage=stage))


def test_a_passed_deadline_raises(arm: ArmReaching) -> None:
    with pytest.raises(DeadlineReached):
        _request(arm.promp, arm.robot, GOAL, JointLimits.from_robot(arm.robot),
                 deadline=Deadline.after(0.0))


def test_budget_of_the_later_starts_is_the_deadline_moved_earlier() -> None:
    deadline = Deadline(1000.0)
    assert _budget_before(deadline, 2.5) == Deadline(997.5)
    assert _budget_before(None, 2.5) is None
    clock = ExpiresAtStage(stage="fallback start 2")
    moved = _budget_before(clock, 1.0)
    assert isinstance(moved, ExpiresAtStage) and moved.stage == clock.stage


@pytest.mark.parametrize("bad", [-1, 17, 2.5, True, "4"])
def test_fallback_starts_is_validated(arm: ArmReaching, bad: object) -> None:
    with pytest.raises(InvalidInputError, match="fallback_starts"):
        _request(arm.promp, arm.robot, GOAL, JointLimits.from_robot(arm.robot),
                 fallback_starts=bad)


def test_the_task_ik_checks_the_deadline_before_every_point(arm: ArmReaching) -> None:
    """The IK of several task points stops at the deadline (QA9: 20 points took 0.95 s
    without a check), in joint_targets, joint_target_candidates and a request."""
    robot, mean, cov = arm.robot, arm.promp.mean, arm.promp.cov
    second = frame_positions(robot, arm.promp.mean_trajectory([0.5]))[0] + [0.1, 0.0, -0.1]
    task = TaskViaPointConstraint(arm.promp, robot, [TaskViaPoint(0.5, second),
                                                     TaskViaPoint(1.0, GOAL)])
    for ik in (joint_targets, joint_target_candidates):
        clock = ExpiresAtStage(stage="task IK point 2")
        with pytest.raises(DeadlineReached):
            ik(task, mean, cov, robot.q_min, robot.q_max, deadline=clock)
        assert clock.seen == ["task IK point 1", "task IK point 2"]
    clock = ExpiresAtStage(stage="task IK point 2")
    with pytest.raises(DeadlineReached) as err:
        condition_constrained(arm.promp, via_points=list(task.points), robot=robot,
                              limits=JointLimits.from_robot(robot), steps=STEPS,
                              deadline=clock)
    assert err.value.stage == "task IK point 2"
