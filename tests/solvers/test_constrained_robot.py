"""Constrained conditioning of a joint-space ProMP of the arm7 robot: obstacle clearance
with the collision module's distances and Jacobians, task-space via-points, infeasible
goals, sampled violation rates and the MuJoCo no-contact check."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.geometry.collision import check_trajectory
from promplan.geometry.kinematics import frame_positions
from promplan.geometry.scene import Obstacle, Scene
from promplan.solvers.constrained import (
    JointLimits,
    TaskViaPoint,
    condition_constrained,
)
from promplan.solvers.constrained.evaluation import estimate_violation_rate
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.solvers.constrained.scenarios import ArmReaching, arm_reaching

STEPS = 60
D_SAFE = 0.02


@pytest.fixture(scope="module")
def arm() -> ArmReaching:
    return arm_reaching(1, n_steps=STEPS, n_basis=10)


@pytest.fixture(scope="module")
def solved(arm: ArmReaching) -> tuple:
    phase = np.linspace(0, 1, STEPS)
    cl = RobotClearance(arm.promp, arm.robot, arm.scene, phase, d_safe=D_SAFE)
    r = condition_constrained(arm.promp, via_points=[arm.goal],
                              limits=JointLimits.from_robot(arm.robot), clearance=cl,
                              steps=STEPS)
    return r, cl


def test_obstacle_on_the_prior_mean_path_is_cleared(arm: ArmReaching, solved: tuple) -> None:
    r, _ = solved
    phase = np.linspace(0, 1, STEPS)
    prior = check_trajectory(arm.robot, arm.scene, arm.promp.mean_trajectory(phase))
    assert not prior.collision_free  # the sphere sits on the prior's mean path
    assert r.status == "solved"
    Q = r.promp.mean_trajectory(phase)
    rep = check_trajectory(arm.robot, arm.scene, Q)
    assert rep.distance.min() >= D_SAFE - 1e-6
    dense = check_trajectory(arm.robot, arm.scene,
                             r.promp.mean_trajectory(np.linspace(0, 1, 8 * STEPS)))
    r_cl = solved[1]
    # Between steps: checked and certified (swept_bound), refined where it dipped.
    assert dense.distance.min() >= D_SAFE - r_cl.swept_tolerance
    assert -r_cl.swept_tolerance <= r.residuals.swept_bound
    assert r.residuals.swept_bound <= dense.distance.min() - D_SAFE + 1e-9
    assert abs(r.residuals.swept_clearance - (dense.distance.min() - D_SAFE)) \
        <= r_cl.swept_tolerance
    np.testing.assert_allclose(Q[-1], arm.goal.value, atol=1e-9)
    assert np.all(arm.robot.q_max + 1e-9 >= Q) and np.all(arm.robot.q_min - 1e-9 <= Q)
    assert np.all(np.abs(r.promp.mean_trajectory(phase, 1)) <= arm.robot.v_max + 1e-9)


def test_warm_started_request_keeps_the_solution(arm: ArmReaching, solved: tuple) -> None:
    r, cl = solved
    again = condition_constrained(arm.promp, via_points=[arm.goal],
                                  limits=JointLimits.from_robot(arm.robot), clearance=cl,
                                  steps=STEPS, warm_start=r.warm_start)
    assert again.status == "solved"
    assert again.iterations <= 2
    np.testing.assert_allclose(again.promp.mean, r.promp.mean, atol=1e-5)


def test_mujoco_reports_no_contact(arm: ArmReaching, solved: tuple) -> None:
    validation = pytest.importorskip("promplan.geometry.validation")
    r, _ = solved
    Q = r.promp.mean_trajectory(np.linspace(0, 1, STEPS))
    report = validation.validate_trajectory(arm.robot, arm.scene, Q, arm.promp.duration,
                                            keep_trace=False)
    assert report.contacts == ()
    assert report.max_penetration <= 0.0


def test_sampled_clearance_rate_with_chance_constraint(arm: ArmReaching) -> None:
    phase = np.linspace(0, 1, 30)
    cl = RobotClearance(arm.promp, arm.robot, arm.scene, phase, d_safe=D_SAFE)
    alpha = 0.2
    r = condition_constrained(arm.promp, via_points=[arm.goal], clearance=cl, alpha=alpha,
                              steps=30)
    assert r.status == "solved"
    rep = estimate_violation_rate(r.promp, clearance=[cl], steps=30, n_samples=300,
                                  rng=np.random.default_rng(3))
    # First-order chance constraint: allow the linearisation error on top of sampling.
    assert rep.families["clearance"][0] <= alpha + 4 * rep.standard_error(alpha)
    base = estimate_violation_rate(arm.promp.condition([arm.goal]).promp, clearance=[cl],
                                   steps=30, n_samples=300)
    assert base.families["clearance"][0] > rep.families["clearance"][0]


def test_task_space_via_point(arm: ArmReaching) -> None:
    end = arm.promp.mean_trajectory([0.6])
    p = frame_positions(arm.robot, end)[0] + np.array([0.03, -0.02, 0.02])
    r = condition_constrained(arm.promp, via_points=[TaskViaPoint(0.6, p)], robot=arm.robot,
                              limits=JointLimits.from_robot(arm.robot), steps=STEPS)
    assert r.status == "solved"
    got = frame_positions(arm.robot, r.promp.mean_trajectory([0.6]))[0]
    np.testing.assert_allclose(got, p, atol=1e-6)


def test_goal_inside_an_obstacle_is_infeasible(arm: ArmReaching) -> None:
    pose = np.eye(4)
    pose[:3, 3] = frame_positions(arm.robot, arm.goal.value[None])[0]
    scene = Scene((Obstacle.sphere("at_goal", 0.05, pose),))
    cl = RobotClearance(arm.promp, arm.robot, scene, np.linspace(0, 1, STEPS), d_safe=D_SAFE)
    r = condition_constrained(arm.promp, via_points=[arm.goal], clearance=cl, steps=STEPS)
    assert r.status == "infeasible"
    names = {c.name for c in r.conflicts}
    assert "clearance" in names and "via_point[0]" in names
    pair = next(c for c in r.conflicts if c.name == "clearance")
    assert cl.pair_name(pair.item).endswith("/at_goal")


def _far_spheres(n: int) -> list[Obstacle]:
    rng = np.random.default_rng(3)
    out = []
    for i in range(n):
        pose = np.eye(4)
        c = rng.normal(size=3)
        pose[:3, 3] = c / np.linalg.norm(c) * rng.uniform(3.0, 5.0)
        out.append(Obstacle.sphere(f"far{i}", 0.05, pose))
    return out


def test_far_obstacles_change_nothing(arm: ArmReaching, solved: tuple) -> None:
    """Obstacles metres away never enter the QPs: the same solution, and the rows'
    parameter Jacobians (computed only where a pair has a gradient) are the chain rule
    ``dd/dq H_t`` of every row."""
    r, _ = solved
    scene = Scene((*arm.scene.obstacles, *_far_spheres(40)))
    phase = np.linspace(0, 1, STEPS)
    cl = RobotClearance(arm.promp, arm.robot, scene, phase, d_safe=D_SAFE)
    far = condition_constrained(arm.promp, via_points=[arm.goal],
                                limits=JointLimits.from_robot(arm.robot), clearance=cl,
                                steps=STEPS)
    assert far.status == r.status == "solved" and far.iterations == r.iterations
    np.testing.assert_allclose(far.promp.mean, r.promp.mean, atol=1e-9)
    lin, dq = cl._evaluated(far.promp.mean)
    n, P = dq.shape[:2]
    dense = np.einsum("npd,ndk->npk", dq, cl._H).reshape(n * P, -1)
    np.testing.assert_array_equal(lin.jacobian != 0, dense != 0)
    np.testing.assert_allclose(lin.jacobian, dense, rtol=1e-12, atol=1e-15)
    assert np.count_nonzero(np.any(dense != 0, axis=1)) > 0  # near pairs have rows


def test_far_obstacles_cost_no_queries_of_the_chance_tightened_rows(arm: ArmReaching) -> None:
    """QA8: the chance-tightened rows' Jacobian queries (and the near rows') ran over
    every pair; they now run against the near obstacles only (a checker of those): the
    same plan as without the far spheres."""
    phase = np.linspace(0, 1, STEPS)
    results = []
    for extra in ((), tuple(_far_spheres(30))):
        scene = Scene((*arm.scene.obstacles, *extra))
        cl = RobotClearance(arm.promp, arm.robot, scene, phase, d_safe=D_SAFE)
        results.append((condition_constrained(
            arm.promp, via_points=[arm.goal], limits=JointLimits.from_robot(arm.robot),
            clearance=cl, steps=STEPS, alpha=0.1), cl))
    (near, _), (far, cl_far) = results
    assert near.status == far.status == "solved" and near.iterations == far.iterations
    np.testing.assert_allclose(far.promp.mean, near.promp.mean, atol=1e-7)
    assert cl_far._subs  # (the near obstacles' checker was used)
