"""An infeasible linearisation proves nothing: the SQP takes a restoration (elastic) step
and goes on; "infeasible" only with a proof (linear rows alone, or nonlinear rows no step
can change). Task-space via-points are SQP equalities in the metric of the
joint-conditioned covariance (QA finding 5)."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.geometry.collision import check_trajectory
from promplan.geometry.kinematics import frame_positions
from promplan.geometry.scene import Obstacle, Scene
from promplan.solvers.constrained import (
    JointLimits,
    Linearization,
    SQPOptions,
    TaskViaPoint,
    condition_constrained,
)
from promplan.solvers.constrained.conditioning import phase_grid
from promplan.solvers.constrained.ipopt import solve_ipopt
from promplan.solvers.constrained.limits import limit_blocks
from promplan.solvers.constrained.problem import ConstrainedProblem, whitening_factor
from promplan.solvers.constrained.qp import WhitenedQP, solve_whitened_qp
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.solvers.constrained.scenarios import ArmReaching, arm_reaching
from promplan.solvers.constrained.sqp import elastic_qp, solve_constrained_problem
from promplan.solvers.constrained.viapoints import via_point_blocks
from promplan.solvers.promp import Observation

STEPS = 60


@pytest.fixture(scope="module")
def arm() -> ArmReaching:
    return arm_reaching(1, n_steps=STEPS, n_basis=10)


def _ball(arm: ArmReaching, phase: float, radius: float = 0.05) -> Scene:
    """A ball on the goal-conditioned mean path at ``phase``."""
    cond = arm.promp.condition([arm.goal]).promp
    pose = np.eye(4)
    pose[:3, 3] = frame_positions(arm.robot, cond.mean_trajectory([phase]))[0]
    return Scene((Obstacle.sphere("ball", radius, pose),))


def test_infeasible_first_linearisation_is_not_infeasible(arm: ArmReaching) -> None:
    """QA's reproducer: the first linearisation (a path through the ball's centre) is
    infeasible, the problem is not; the SQP reaches IPOPT's optimum."""
    clear = RobotClearance(arm.promp, arm.robot, _ball(arm, 0.7), np.linspace(0, 1, STEPS),
                           d_safe=0.02)
    limits = JointLimits.from_robot(arm.robot)
    r = condition_constrained(arm.promp, via_points=[arm.goal], limits=limits,
                              clearance=clear, steps=STEPS)
    assert r.status == "solved", r.message
    assert not r.conflicts
    phase = np.linspace(0, 1, STEPS)
    Q = r.promp.mean_trajectory(phase)
    d = check_trajectory(arm.robot, clear.checker.scene, Q, witnesses=False).distance
    assert d.min() >= 0.02 - 1e-6
    # IPOPT on the same problem (same grid, refined phases included).
    refined = r.warm_start.active.get("refined_phases", {}).get(0)
    grid = clear if refined is None else clear.with_phases(refined)
    lims = limits.validated(7)
    cond = arm.promp.condition([arm.goal]).promp
    blocks = (*via_point_blocks(arm.promp, [arm.goal]),
              *limit_blocks(arm.promp, lims, np.union1d(phase_grid(STEPS), [1.0])))
    ip = solve_ipopt(ConstrainedProblem(np.array(cond.mean), whitening_factor(cond.cov),
                                        blocks, (grid,)))
    assert ip.status == "solved"
    assert r.objective <= ip.z @ ip.z * (1 + 1e-3)


def test_obstacle_early_on_the_path_default_options(arm: ArmReaching) -> None:
    """QA finding 8: a ball at phase 0.35 was not_converged after 30 iterations (the
    unboxed fallback's first step went to |z|^2 = 4e8)."""
    clear = RobotClearance(arm.promp, arm.robot, _ball(arm, 0.35), np.linspace(0, 1, STEPS),
                           d_safe=0.02)
    r = condition_constrained(arm.promp, via_points=[arm.goal],
                              limits=JointLimits.from_robot(arm.robot), clearance=clear,
                              steps=STEPS, options=SQPOptions(verbose=False))
    assert r.status == "solved", r.message
    assert r.iterations <= 30  # the old default budget: the restoration step, not a larger one
    assert r.objective < 10.0


def test_task_via_point_far_from_prior_with_limits(arm: ArmReaching) -> None:
    """A reachable task point 0.6 of the way (the prior's end effector is far from it)
    with the robot's joint limits: solved, on the point, inside the limits (it was
    "infeasible": the covariance conditioned on one linearisation tied the mean to its
    tangent space, where the limits cannot hold)."""
    target = np.array([0.3, 0.2, 0.4])
    limits = JointLimits.from_robot(arm.robot)
    r = condition_constrained(arm.promp, via_points=[TaskViaPoint(0.6, target)],
                              robot=arm.robot, limits=limits, steps=STEPS)
    assert r.status == "solved", r.message
    q = r.promp.mean_trajectory([0.6])
    assert np.abs(frame_positions(arm.robot, q)[0] - target).max() <= 1e-6
    Q = r.promp.mean_trajectory(np.linspace(0, 1, STEPS))
    assert (Q - limits.position_min).min() >= -1e-6
    assert (limits.position_max - Q).min() >= -1e-6


def test_task_via_point_near_prior_is_the_conditioned_mode(arm: ArmReaching) -> None:
    p0 = frame_positions(arm.robot, arm.promp.mean_trajectory([0.6]))[0]
    target = p0 + np.array([0.05, -0.04, 0.03])
    r = condition_constrained(arm.promp, via_points=[TaskViaPoint(0.6, target)],
                              robot=arm.robot, steps=STEPS)
    assert r.status == "solved" and r.iterations <= 2
    q = r.promp.mean_trajectory([0.6])
    assert np.abs(frame_positions(arm.robot, q)[0] - target).max() <= 1e-8
    # The task-conditioned covariance leaves no variance at the task point (linearised).
    from promplan.geometry.kinematics import frame_jacobians
    J = frame_jacobians(arm.robot, q)[0][:3] @ r.promp.design([0.6])
    assert np.abs(J @ r.promp.cov @ J.T).max() <= 1e-9 * np.abs(r.promp.cov).max()


def test_task_point_beyond_reach_is_proven_infeasible(arm: ArmReaching) -> None:
    """5 m away, farther than the arm's links reach: "infeasible" before any SQP
    iteration (it took 100 restoration steps to "not_converged"), the conflict naming
    the point and by how much it is out of reach."""
    from promplan.geometry.kinematics import compute_reach

    target = np.array([5.0, 0.0, 0.5])
    excess = compute_reach(arm.robot).excess(target)
    assert excess > 4.0
    r = condition_constrained(arm.promp, via_points=[arm.goal, TaskViaPoint(0.6, target)],
                              robot=arm.robot, limits=JointLimits.from_robot(arm.robot),
                              steps=STEPS)
    assert r.status == "infeasible" and r.iterations == 0, r.message
    assert [(c.name, c.side, c.item, c.phases) for c in r.conflicts] == [
        ("task_via_point", "equal", 0, (0.6,))]
    assert r.conflicts[0].weight == pytest.approx(excess)
    assert "reach" in r.message
    # the ProMP conditioned on the joint-space via-point only
    expected = arm.promp.condition([arm.goal]).promp
    np.testing.assert_allclose(r.promp.mean, expected.mean, atol=1e-12)


def test_task_point_within_reach_is_not_proven_infeasible(arm: ArmReaching) -> None:
    """Inside the reach ball (no proof from the lengths) and far from the prior: never
    "infeasible", however few iterations it gets."""
    from promplan.geometry.kinematics import compute_reach

    reach = compute_reach(arm.robot)
    target = reach.center + np.array([0.0, -0.97 * reach.radius, 0.0])
    r = condition_constrained(arm.promp, via_points=[TaskViaPoint(0.6, target)],
                              robot=arm.robot, limits=JointLimits.from_robot(arm.robot),
                              steps=STEPS, options=SQPOptions(max_iterations=15))
    assert r.status in ("solved", "not_converged") and not r.conflicts


def test_linear_rows_infeasible_with_clearance_is_proven(arm: ArmReaching) -> None:
    """A via-point outside a limit, and an obstacle: infeasible, with the certificate of
    the linear rows alone (the clearance takes no part)."""
    clear = RobotClearance(arm.promp, arm.robot, _ball(arm, 0.7), np.linspace(0, 1, STEPS),
                           d_safe=0.02)
    lim = JointLimits(np.full(7, -2.5), np.full(7, 2.5))
    bad = Observation(0.5, np.array([2.8]), dofs=(3,))
    r = condition_constrained(arm.promp, via_points=[arm.goal, bad], limits=lim,
                              clearance=clear, steps=STEPS)
    assert r.status == "infeasible", r.message
    assert {c.name for c in r.conflicts} == {"via_point[1]", "position_limit"}


class _Circle:
    """g(v) = |v - c|^2 >= 1 in 2 parameters (outside the unit circle around c)."""

    name = "circle"
    chance = False

    def __init__(self, c: np.ndarray) -> None:
        self.c = c

    def linearize(self, v: np.ndarray) -> Linearization:
        d = v - self.c
        return Linearization(np.array([d @ d]), 2 * d[None, :], np.array([1.0]),
                             np.zeros(1), np.zeros(1, dtype=np.int64))

    evaluate = linearize


def test_restoration_from_an_infeasible_linearisation() -> None:
    """Start exactly at a circle's centre with a tiny trust region: the linearisation
    (gradient 0, value 0 >= 1) is infeasible; restoration leaves the centre."""
    c = np.array([0.3, 0.0])
    prob = ConstrainedProblem(np.zeros(2), np.eye(2), (), (_Circle(c),), start=c.copy())
    out = solve_constrained_problem(prob, options=SQPOptions(trust_radius=0.1))
    assert out.status == "solved", out.message
    assert np.linalg.norm(out.v - c) >= 1 - 1e-6
    assert out.v @ out.v == pytest.approx(0.7 ** 2, rel=1e-4)  # the nearest point to 0


@pytest.mark.parametrize("max_slacks", [None, 1, 0])
def test_elastic_qp_is_feasible_at_the_start_point(max_slacks: int | None) -> None:
    """Own slacks for the most violated rows, one shared slack for the rest."""
    rng = np.random.default_rng(1)
    C = rng.standard_normal((6, 3))
    C /= np.linalg.norm(C, axis=1, keepdims=True)
    lo = np.concatenate([np.full(3, 2.0), np.full(3, -np.inf)])
    hi = np.concatenate([np.full(3, np.inf), np.full(3, -2.0)])
    qp = WhitenedQP(C, lo, hi, np.ones(6))
    z = np.zeros(3)
    eqp, x0, box = elastic_qp(qp, z, radius=0.5, max_slacks=max_slacks)
    n_bad = int((qp.violation(z) > 0).sum())
    assert x0.size == 3 + (n_bad if max_slacks is None else max_slacks + 1)
    assert eqp.violation(x0).max() <= 1e-12
    assert np.all(x0 >= box[0]) and np.all(x0 <= box[1])
    sol = solve_whitened_qp(eqp, z0=x0, box=box)
    assert sol.status == "solved"
    # The step reduces the violation of the original rows.
    assert qp.violation(sol.z[:3]).sum() < qp.violation(z).sum()


def test_two_task_points_of_one_frame_at_one_phase_apart_are_proven_infeasible(
        arm: ArmReaching) -> None:
    """Two end-effector points 3 cm apart at phase 0.7: one configuration puts the
    frame at one place. It came back "not_converged" after 113 iterations, no conflict
    named (QA); now "infeasible" before any iteration, both points named. The same two
    points at different phases, or equal points at one phase, are solved."""
    q = arm.promp.mean_trajectory([0.7])[0]
    p = frame_positions(arm.robot, q[None])[0]
    apart = [TaskViaPoint(0.7, p + np.array([0.02, 0.02, 0.0])),
             TaskViaPoint(0.7, p + np.array([0.05, 0.02, 0.0]))]
    r = condition_constrained(arm.promp, via_points=apart, robot=arm.robot, steps=STEPS)
    assert r.status == "infeasible" and r.iterations == 0, r.message
    assert [(c.name, c.item, c.phases) for c in r.conflicts] == [
        ("task_via_point", 0, (0.7,)), ("task_via_point", 1, (0.7,))]
    assert r.conflicts[0].weight == pytest.approx(0.03)
    assert "points 0 and 1" in r.message and "same phase 0.7" in r.message
    same = [apart[0], TaskViaPoint(0.7, apart[0].position)]
    assert condition_constrained(arm.promp, via_points=same, robot=arm.robot,
                                 steps=STEPS).status == "solved"
    staggered = [apart[0], TaskViaPoint(0.75, apart[1].position)]
    assert condition_constrained(arm.promp, via_points=staggered, robot=arm.robot,
                                 steps=STEPS).status == "solved"
