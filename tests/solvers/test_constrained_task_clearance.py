"""Task via-points the obstacle clearance forbids: proven infeasible before the SQP
(``promplan.solvers.constrained.task_clearance``), and the bound behind the proof."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.geometry.collision import check_trajectory
from promplan.geometry.kinematics import frame_positions
from promplan.geometry.scene import Obstacle, Scene
from promplan.solvers.constrained import JointLimits, TaskViaPoint, condition_constrained
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.solvers.constrained.scenarios import ArmReaching, arm_reaching
from promplan.solvers.constrained.task_clearance import proven_task_clearance_conflicts
from promplan.solvers.constrained.viapoints import TaskViaPointConstraint

STEPS = 60
D_SAFE = 0.02
RADIUS = 0.08


@pytest.fixture(scope="module")
def arm() -> ArmReaching:
    return arm_reaching(1, n_steps=STEPS, n_basis=10)


def _goal(arm: ArmReaching) -> np.ndarray:
    """A reachable end-effector position near the prior's end."""
    end = frame_positions(arm.robot, arm.promp.mean_trajectory([1.0]))[0]
    return np.asarray(end + np.array([0.05, 0.0, 0.0]))


def _solve(arm: ArmReaching, centre: np.ndarray, goal: np.ndarray, shape: str = "sphere"
           ) -> tuple:
    pose = np.eye(4)
    pose[:3, 3] = centre
    ob = (Obstacle.sphere("ball", RADIUS, pose) if shape == "sphere"
          else Obstacle.box("ball", np.full(3, RADIUS), pose))
    scene = Scene((*arm.scene.obstacles, ob))
    cl = RobotClearance(arm.promp, arm.robot, scene, np.linspace(0, 1, STEPS), d_safe=D_SAFE)
    r = condition_constrained(arm.promp, via_points=[TaskViaPoint(1.0, goal)],
                              robot=arm.robot, limits=JointLimits.from_robot(arm.robot),
                              clearance=cl, steps=STEPS)
    return r, cl, scene


@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_goal_inside_an_obstacle_is_infeasible_at_once(arm: ArmReaching, shape: str) -> None:
    goal = _goal(arm)
    r, cl, _ = _solve(arm, goal, goal, shape)
    assert r.status == "infeasible" and r.iterations == 0
    names = {(c.name, c.side) for c in r.conflicts}
    assert names == {("task_via_point", "equal"), ("clearance", "lower")}
    pair = next(c.item for c in r.conflicts if c.name == "clearance")
    assert cl.pair_name(pair).endswith("/ball")
    assert "ball" in r.message and "clearance" in r.message
    assert all(c.phases == (1.0,) and c.weight > RADIUS for c in r.conflicts)


def test_goal_closer_than_the_clearance_is_infeasible(arm: ArmReaching) -> None:
    goal = _goal(arm)  # 0.01 m outside the sphere, d_safe 0.02 m
    r, _, _ = _solve(arm, goal + np.array([RADIUS + 0.01, 0.0, 0.0]), goal)
    assert r.status == "infeasible" and r.iterations == 0


def test_goal_clear_of_the_obstacle_is_solved_with_its_clearance(arm: ArmReaching) -> None:
    goal = _goal(arm)
    r, _, scene = _solve(arm, goal + np.array([0.2, 0.0, 0.0]), goal)
    assert r.status == "solved" and r.conflicts == ()
    q = r.promp.mean_trajectory(np.linspace(0, 1, STEPS))
    np.testing.assert_allclose(frame_positions(arm.robot, q[-1:])[0], goal, atol=1e-6)
    assert check_trajectory(arm.robot, scene, q).distance.min() >= D_SAFE - 1e-6


def test_the_bound_holds_at_random_configurations(arm: ArmReaching) -> None:
    """The proof's inequality: for the end-effector's own position p = p_f(q) as the
    goal (tolerance 0), every pair's signed distance is at most the proven bound."""
    from promplan.solvers.constrained.task_clearance import _closest_pair_bound

    rng = np.random.default_rng(5)
    centres = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 0.9], size=(6, 3))
    obstacles = []
    for i, c in enumerate(centres):
        pose = np.eye(4)
        pose[:3, 3] = c
        obstacles.append(Obstacle.sphere(f"s{i}", 0.05, pose) if i % 2 else
                         Obstacle.box(f"b{i}", [0.04, 0.06, 0.05], pose))
    scene = Scene(tuple(obstacles))
    cl = RobotClearance(arm.promp, arm.robot, scene, np.linspace(0, 1, 5), d_safe=D_SAFE)
    Q = arm.robot.random_configurations(40, rng)
    P = frame_positions(arm.robot, Q)
    D = check_trajectory(arm.robot, scene, Q).distance  # (40, pairs)
    checked = 0
    for q_i, p, d in zip(Q, P, D, strict=True):
        found = _closest_pair_bound(cl, None, p, 0.0)
        assert found is not None, q_i
        pair, bound = found
        assert d[pair] <= bound + 1e-9
        checked += 1
    assert checked == 40


def test_non_convex_mesh_obstacles_prove_nothing(arm: ArmReaching) -> None:
    import trimesh

    goal = _goal(arm)
    box = trimesh.creation.box([0.2, 0.2, 0.2])
    pose = np.eye(4)
    pose[:3, 3] = goal
    mesh = Obstacle.mesh("hull", box.vertices, box.faces, pose, convex=False)
    cl = RobotClearance(arm.promp, arm.robot, Scene((mesh,)), np.linspace(0, 1, 5),
                        d_safe=D_SAFE)
    task = TaskViaPointConstraint(arm.promp, arm.robot, [TaskViaPoint(1.0, goal)])
    assert proven_task_clearance_conflicts([task, cl], 1e-6) == ((), "")


def test_a_goal_outside_the_clearance_grid_is_left_to_the_sqp(arm: ArmReaching) -> None:
    """A clearance enforced on phases [0, 0.9] says nothing at phase 1: no proof there
    (the goal inside the ball is then the SQP's to judge, not an infeasibility)."""
    goal = _goal(arm)
    pose = np.eye(4)
    pose[:3, 3] = goal
    scene = Scene((Obstacle.sphere("ball", RADIUS, pose),))
    cl = RobotClearance(arm.promp, arm.robot, scene, np.linspace(0, 0.9, 10), d_safe=D_SAFE)
    task = TaskViaPointConstraint(arm.promp, arm.robot, [TaskViaPoint(1.0, goal)])
    assert proven_task_clearance_conflicts([task, cl], 1e-6) == ((), "")
    inside = TaskViaPointConstraint(arm.promp, arm.robot, [TaskViaPoint(0.9, goal)])
    assert proven_task_clearance_conflicts([inside, cl], 1e-6)[0]
