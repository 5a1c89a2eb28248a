"""``deadline=`` inside the solvers' loops: EM fits, constrained conditioning (SQP,
refinement, covariance scaling, task via-points, violation sampling), IPOPT, policy
search.

For every entry point: an already-passed deadline raises DeadlineReached naming the
first stage; a deadline that passes mid-run stops the loop early (the stage names an
iteration far below the iteration limit of a run that would otherwise take >= 20x the
budget); a generous deadline gives results identical to no deadline. Stages that only a
particular schedule reaches (a refinement round, a bisection step) are checked with a
deadline whose clock ticks in stages (:class:`ExpiresAtStage`).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from promplan.deadline import Deadline
from promplan.errors import DeadlineReached
from promplan.solvers.constrained import (
    JointLimits,
    PointClearance,
    SQPOptions,
    condition_constrained,
    condition_contextual_constrained,
    estimate_violation_rate,
    solve_constrained_problem,
)
from promplan.solvers.constrained.ipopt import solve_frank, solve_ipopt
from promplan.solvers.constrained.limits import wall_blocks
from promplan.solvers.constrained.problem import ConstrainedProblem, whitening_factor
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.solvers.constrained.scenarios import arm_reaching, frank_2d, reaching_demos
from promplan.solvers.constrained.viapoints import TaskViaPoint, via_point_blocks
from promplan.solvers.contextual_promp import fit_contextual_promp
from promplan.solvers.policy_search import PolicySearchOptimizer
from promplan.solvers.promp import fit_promp
from promplan.solvers.reduction import (
    fit_joint_space_promp,
    fit_reduced_promp,
    select_latent_size_em,
)

from ..deadline_helpers import ExpiresAtStage

PASSED = -1.0  # seconds: a deadline one second ago
GENEROUS = 3600.0


def _stage_number(exc: DeadlineReached, prefix: str) -> int:
    m = re.fullmatch(rf"{prefix} (\d+)( \(.*\))?", exc.stage)
    assert m, exc.stage
    return int(m.group(1))


def _demos(n: int = 5, d: int = 2, steps: int = 50, seed: int = 0) -> list[np.ndarray]:
    """Few noisy demos: the EM keeps improving (tol=0) for thousands of iterations."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, steps)
    return [np.stack([np.sin(2 * np.pi * t * (1 + 0.1 * k)) * (1 + 0.2 * rng.standard_normal())
                      + 0.05 * rng.standard_normal(steps) for k in range(d)], axis=1)
            for _ in range(n)]


DEMOS = _demos()

EM_FITS: dict[str, Callable[..., Any]] = {
    "fit_promp_em": lambda **kw: fit_promp(DEMOS, 10, method="em", **kw),
    "fit_reduced_promp": lambda **kw: fit_reduced_promp(DEMOS, 4, basis=10, **kw),
    "fit_joint_space_promp": lambda **kw: fit_joint_space_promp(DEMOS, 1, basis=10, **kw),
}


def _fit_arrays(result: Any) -> list[np.ndarray]:
    p = result.promp
    return [np.asarray(a) for a in (p.mean, p.cov, p.noise_cov, result.log_likelihood,
                                    result.n_iter)]


# -- EM ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", EM_FITS)
def test_em_passed_deadline_raises_at_the_first_iteration(name: str) -> None:
    with pytest.raises(DeadlineReached) as info:
        EM_FITS[name](max_iter=50, deadline=Deadline.after(PASSED))
    assert info.value.stage == "EM iteration 1"
    assert info.value.late >= 0.9


@pytest.mark.parametrize("name", EM_FITS)
def test_em_deadline_stops_a_long_fit_mid_run(name: str) -> None:
    # tol=0 and 100,000 iterations: tens of seconds without a deadline (~0.25 ms per
    # iteration, the fit does not converge), stopped after 50 ms.
    max_iter = 100_000
    with pytest.raises(DeadlineReached) as info:
        EM_FITS[name](max_iter=max_iter, tol=0.0, deadline=Deadline.after(0.05))
    k = _stage_number(info.value, "EM iteration")
    assert 1 <= k < max_iter // 20
    # the same fit, limited by iterations instead, really runs past k iterations
    assert EM_FITS[name](max_iter=k + 5, tol=0.0).n_iter == k + 5


@pytest.mark.parametrize("name", EM_FITS)
def test_em_generous_deadline_gives_identical_results(name: str) -> None:
    plain = EM_FITS[name](max_iter=40, tol=0.0)
    timed = EM_FITS[name](max_iter=40, tol=0.0, deadline=Deadline.after(GENEROUS))
    for a, b in zip(_fit_arrays(plain), _fit_arrays(timed), strict=True):
        assert np.array_equal(a, b)


def test_ridge_fit_is_closed_form_and_does_not_check() -> None:
    plain = fit_promp(DEMOS, 10)
    timed = fit_promp(DEMOS, 10, deadline=Deadline.after(PASSED))
    for a, b in zip(_fit_arrays(plain), _fit_arrays(timed), strict=True):
        assert np.array_equal(a, b)


def test_latent_size_selection_passes_the_deadline_to_every_fit() -> None:
    with pytest.raises(DeadlineReached, match="EM iteration 1"):
        select_latent_size_em(DEMOS, [1, 2], basis=10, deadline=Deadline.after(PASSED))
    clock = ExpiresAtStage(stage="EM iteration 3")
    with pytest.raises(DeadlineReached):
        select_latent_size_em(DEMOS, [1, 2], basis=10, deadline=clock)
    assert clock.seen == ["EM iteration 1", "EM iteration 2", "EM iteration 3"]


# -- constrained conditioning: QP / SQP ----------------------------------------------------

@pytest.fixture(scope="module")
def plane() -> Any:
    return frank_2d(3)


def _plane_kwargs(s: Any) -> dict[str, Any]:
    cl = PointClearance(s.promp, s.centers, s.radii, np.linspace(0, 1, s.steps), d_safe=0.05)
    return {"via_points": s.via_points, "walls": s.walls, "clearance": cl, "alpha": 0.1,
            "steps": s.steps}


def test_sqp_passed_deadline_raises_at_the_first_iteration(plane: Any) -> None:
    with pytest.raises(DeadlineReached) as info:
        condition_constrained(plane.promp, **_plane_kwargs(plane),
                              deadline=Deadline.after(PASSED))
    assert info.value.stage == "SQP iteration 1"
    # a purely linear problem (one QP) checks it too
    with pytest.raises(DeadlineReached, match="SQP iteration 1"):
        condition_constrained(plane.promp, via_points=plane.via_points, walls=plane.walls,
                              steps=plane.steps, deadline=Deadline.after(PASSED))


def test_sqp_generous_deadline_gives_identical_results(plane: Any) -> None:
    kw = _plane_kwargs(plane)
    plain = condition_constrained(plane.promp, **kw)
    timed = condition_constrained(plane.promp, **kw, deadline=Deadline.after(GENEROUS))
    assert plain.status == timed.status == "solved"
    assert plain.iterations == timed.iterations > 1
    assert np.array_equal(plain.promp.mean, timed.promp.mean)
    assert np.array_equal(plain.promp.cov, timed.promp.cov)
    assert plain.objective == timed.objective


def _plane_problem(s: Any, chance: bool = False) -> tuple[ConstrainedProblem, PointClearance]:
    phase = np.linspace(0, 1, s.steps)
    cl = PointClearance(s.promp, s.centers, s.radii, phase, d_safe=0.05, chance=chance)
    cond = s.promp.condition(s.via_points).promp
    blocks = (*via_point_blocks(s.promp, s.via_points), *wall_blocks(s.promp, s.walls, phase))
    return ConstrainedProblem(np.array(cond.mean), whitening_factor(cond.cov), blocks,
                              (cl,), 0.0), cl


def test_solve_constrained_problem_checks_every_iteration(plane: Any) -> None:
    prob, _ = _plane_problem(plane)
    plain = solve_constrained_problem(prob)
    assert plain.iterations >= 2
    clock = ExpiresAtStage(stage="SQP iteration 2")
    with pytest.raises(DeadlineReached, match="SQP iteration 2"):
        solve_constrained_problem(prob, deadline=clock)
    assert clock.seen == ["SQP iteration 1", "SQP iteration 2"]


@pytest.fixture(scope="module")
def arm() -> Any:
    return arm_reaching(1)


def test_sqp_deadline_stops_a_long_solve_mid_run(arm: Any) -> None:
    # The arm's clearance at alpha 0.05 does not settle: 600 iterations of 7 to 20 ms
    # (several seconds) without a deadline.
    cl = RobotClearance(arm.promp, arm.robot, arm.scene, np.linspace(0, 1, 40), d_safe=0.02)
    opts = SQPOptions(max_iterations=600)
    kw: dict[str, Any] = {"via_points": [arm.goal], "limits": JointLimits.from_robot(arm.robot),
                          "clearance": cl, "steps": arm.steps, "alpha": 0.05, "options": opts}
    with pytest.raises(DeadlineReached) as info:
        condition_constrained(arm.promp, **kw, deadline=Deadline.after(0.04))
    k = _stage_number(info.value, "SQP iteration")
    assert 1 <= k < opts.max_iterations // 20
    few = condition_constrained(arm.promp, **{**kw, "options": SQPOptions(max_iterations=k + 2)})
    assert few.iterations == k + 2  # without the deadline it runs on


def test_refinement_rounds_check_the_deadline(arm: Any) -> None:
    # A sphere between two of 10 clearance phases: the first plan cuts through it between
    # grid phases and the grid is refined (as in test_constrained_swept).
    from promplan.geometry.kinematics import frame_positions
    from promplan.geometry.scene import Obstacle, Scene

    cond = arm.promp.condition([arm.goal]).promp
    pose = np.eye(4)
    pose[:3, 3] = frame_positions(arm.robot, cond.mean_trajectory([0.5]))[0]
    scene = Scene((Obstacle.sphere("ball", 0.03, pose),))
    cl = RobotClearance(arm.promp, arm.robot, scene, np.linspace(0, 1, 10), d_safe=0.02)
    kw: dict[str, Any] = {"via_points": [arm.goal], "limits": JointLimits.from_robot(arm.robot),
                          "clearance": cl, "steps": 60}
    clock = ExpiresAtStage(stage="clearance refinement round 1")
    with pytest.raises(DeadlineReached, match="clearance refinement round 1"):
        condition_constrained(arm.promp, **kw, deadline=clock)
    assert clock.seen[0] == "SQP iteration 1" and clock.seen[-2].startswith("SQP iteration")
    plain = condition_constrained(arm.promp, **kw)
    timed = condition_constrained(arm.promp, **kw, deadline=Deadline.after(GENEROUS))
    assert plain.status == timed.status == "solved"
    assert np.array_equal(plain.promp.mean, timed.promp.mean)


def test_covariance_scaling_steps_check_the_deadline() -> None:
    promp = fit_promp(reaching_demos(n_demos=20, n_steps=60), 10, duration=2.0).promp
    phase = np.linspace(0, 1, 60)
    m = promp.mean_trajectory(phase)
    # a position band narrower than the chance margin: infeasible with Sigma', so the
    # covariance is shrunk by bisection
    sd = promp.std_trajectory(phase, include_noise=False)
    lim = JointLimits(m.min(axis=0) - 0.2 * sd.min(axis=0), m.max(axis=0) + 0.2 * sd.min(axis=0))
    kw: dict[str, Any] = {"limits": lim, "alpha": 0.05, "steps": 60, "covariance": "scale"}
    plain = condition_constrained(promp, **kw)
    assert plain.cov_scale < 1.0
    clock = ExpiresAtStage(stage="covariance scale step 2")
    with pytest.raises(DeadlineReached, match="covariance scale step 2"):
        condition_constrained(promp, **kw, deadline=clock)
    assert "covariance scale step 1" in clock.seen
    timed = condition_constrained(promp, **kw, deadline=Deadline.after(GENEROUS))
    assert timed.cov_scale == plain.cov_scale
    assert np.array_equal(timed.promp.cov, plain.promp.cov)


def test_task_via_points_check_the_deadline(arm: Any) -> None:
    from promplan.geometry.kinematics import frame_positions

    end = frame_positions(arm.robot, arm.promp.mean_trajectory([1.0]))[0]
    via = [TaskViaPoint(1.0, end + np.array([0.03, -0.02, 0.02]))]
    with pytest.raises(DeadlineReached) as info:
        condition_constrained(arm.promp, via_points=via, robot=arm.robot, steps=20,
                              deadline=Deadline.after(PASSED))
    assert info.value.stage == "task via-point iteration 1"
    plain = condition_constrained(arm.promp, via_points=via, robot=arm.robot, steps=20)
    timed = condition_constrained(arm.promp, via_points=via, robot=arm.robot, steps=20,
                                  deadline=Deadline.after(GENEROUS))
    assert np.array_equal(plain.promp.mean, timed.promp.mean)


def test_contextual_constrained_passes_the_deadline() -> None:
    from promplan.solvers.constrained.scenarios import point_demos

    rng = np.random.default_rng(5)
    demos = point_demos(n_demos=30, n_steps=51, seed=5)
    goals = rng.uniform(-0.5, 0.5, 30)
    demos[:, :, 1] += goals[:, None] * np.linspace(0, 1, 51)[None, :]
    model = fit_contextual_promp(demos, goals, 10).model
    cl = PointClearance(model.promp, np.array([[1.5, 0.1]]), [0.3], np.linspace(0, 1, 51),
                        d_safe=0.05)
    with pytest.raises(DeadlineReached, match="SQP iteration 1"):
        condition_contextual_constrained(model, [0.3], clearance=cl, steps=51,
                                         deadline=Deadline.after(PASSED))


def test_violation_sampling_checks_every_batch(plane: Any) -> None:
    cl = _plane_kwargs(plane)["clearance"]
    with pytest.raises(DeadlineReached) as info:
        estimate_violation_rate(plane.promp, clearance=[cl], deadline=Deadline.after(PASSED))
    assert info.value.stage == "violation sampling sample 0"
    n = 10_000_000  # minutes of sampling; stopped after 50 ms
    with pytest.raises(DeadlineReached) as info:
        estimate_violation_rate(plane.promp, clearance=[cl], n_samples=n, chunk=500,
                                deadline=Deadline.after(0.05))
    assert _stage_number(info.value, "violation sampling sample") < n // 20
    plain = estimate_violation_rate(plane.promp, clearance=[cl], n_samples=3000, chunk=1000)
    timed = estimate_violation_rate(plane.promp, clearance=[cl], n_samples=3000, chunk=1000,
                                    deadline=Deadline.after(GENEROUS))
    assert plain == timed


# -- IPOPT --------------------------------------------------------------------------------

def test_ipopt_passed_deadline_raises_before_the_build(plane: Any) -> None:
    prob, _ = _plane_problem(plane)
    with pytest.raises(DeadlineReached, match="IPOPT problem build"):
        solve_ipopt(prob, deadline=Deadline.after(PASSED))


def test_ipopt_generous_deadline_gives_identical_results(plane: Any) -> None:
    prob, _ = _plane_problem(plane)
    plain = solve_ipopt(prob)
    timed = solve_ipopt(prob, deadline=Deadline.after(GENEROUS))
    assert plain.status == timed.status == "solved"
    assert plain.iterations == timed.iterations
    assert np.array_equal(plain.z, timed.z)


def test_ipopt_time_limit_becomes_deadline_reached() -> None:
    # Frank et al.'s objective on a small 2D problem: a fast set-up, then ~1 ms per L-BFGS
    # iteration; 100,000 iterations (tol 1e-30: no convergence) would take minutes.
    s = frank_2d(1, n_basis=5, n_steps=11)
    cl = PointClearance(s.promp, s.centers, s.radii, np.linspace(0, 1, 11), d_safe=0.05)
    prior = s.promp.condition(s.via_points).promp
    args = (np.array(prior.mean), np.array(prior.cov), [cl])
    max_iter = 100_000
    with pytest.raises(DeadlineReached) as info:
        solve_frank(*args, alpha=0.1, max_iter=max_iter, tol=1e-30,
                    deadline=Deadline.after(1.0))
    k = _stage_number(info.value, "IPOPT iteration")
    assert k < max_iter // 20
    assert "User_Requested_Stop" in info.value.stage or "WallTime" in info.value.stage
    with pytest.raises(DeadlineReached, match="IPOPT problem build"):
        solve_frank(*args, deadline=Deadline.after(PASSED))


# -- policy search ----------------------------------------------------------------------

def _objective(theta: np.ndarray) -> np.ndarray:
    return -np.sum((theta - 1.0) ** 2, axis=1)


def _optimizer() -> PolicySearchOptimizer:
    # the search distribution collapses after many updates: that is not the point here
    return PolicySearchOptimizer(np.zeros(3), np.eye(3), n_samples=20, epsilon=0.5, seed=0,
                                 on_collapse="ignore")


def test_policy_search_run_checks_every_iteration() -> None:
    opt = _optimizer()
    with pytest.raises(DeadlineReached, match="policy search iteration 1"):
        opt.run(_objective, 5, deadline=Deadline.after(PASSED))
    assert opt.history == ()
    n = 1_000_000
    with pytest.raises(DeadlineReached) as info:
        opt.run(_objective, n, deadline=Deadline.after(0.05))
    k = _stage_number(info.value, "policy search iteration")
    assert 1 <= k < n // 20
    assert len(opt.history) == k - 1  # the updates told before the deadline are kept
    a, b = _optimizer(), _optimizer()
    a.run(_objective, 5)
    b.run(_objective, 5, deadline=Deadline.after(GENEROUS))
    assert np.array_equal(a.mean, b.mean) and np.array_equal(a.cov, b.cov)
