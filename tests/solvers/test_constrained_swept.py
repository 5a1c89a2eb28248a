"""Clearance between the grid phases: the certified check (swept.certify_between), the
local refinement of the clearance grid and its report in the residuals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.errors import InvalidInputError
from promplan.geometry.collision import SweptResolution, check_trajectory
from promplan.geometry.kinematics import frame_positions
from promplan.geometry.scene import Obstacle, Scene
from promplan.solvers.constrained import (
    JointLimits,
    PointClearance,
    SQPOptions,
    condition_constrained,
)
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.solvers.constrained.scenarios import ArmReaching, arm_reaching
from promplan.solvers.constrained.swept import certify_between

D_SAFE = 0.02
STEPS = 60
COARSE = np.linspace(0, 1, 10)  # clearance phases 0.444 and 0.556 straddle the sphere


# -- the certified check on an analytic path -------------------------------------------

def _parabola(a: float, b: float) -> tuple:
    """A 2D point path q(x) = (2x - 1, a + b (2x - 1)^2) past a point obstacle at 0."""
    def positions(x: np.ndarray) -> np.ndarray:
        u = 2 * x - 1
        return np.stack([u, a + b * u**2], axis=1)

    def curvature(x: np.ndarray) -> np.ndarray:
        return np.tile([0.0, abs(8 * b)], (x.size, 1))

    def distances(Q: np.ndarray) -> np.ndarray:
        return np.linalg.norm(Q, axis=1, keepdims=True)

    return positions, curvature, distances


@settings(max_examples=40, deadline=None)
@given(a=st.floats(0.02, 0.3), b=st.floats(-0.5, 0.5), lower=st.floats(0.0, 0.3),
       n=st.integers(2, 12))
def test_certified_bound_and_violations_are_true(a: float, b: float, lower: float,
                                                  n: int) -> None:
    positions, curvature, distances = _parabola(a, b)
    grid = np.linspace(0, 1, n)
    tol = 1e-3
    check = certify_between(grid, positions, curvature, distances, np.ones((1, 2)), lower,
                            tol, step=0.2)
    x = np.linspace(0, 1, 20001)
    true = distances(positions(x))[:, 0]
    assert check.lower_bound <= true.min() - lower + 1e-12  # a lower bound
    assert check.min_sampled >= true.min() - lower - 1e-6   # sampled: above the minimum
    inside = (x > grid[0]) & (x < grid[-1])
    between = true[inside].min() - lower
    if check.ok:
        assert between >= -tol - 1e-12
    for p in check.violations:  # every reported phase really dips below lower - tol
        assert distances(positions(np.array([p])))[0, 0] < lower - tol
    if between < -tol - 1e-9 and not np.isin(x[inside][np.argmin(true[inside])], grid):
        assert not check.ok


def test_violation_found_between_grid_phases() -> None:
    positions, curvature, distances = _parabola(0.05, 0.0)  # closest (0.05) at x = 0.5
    grid = np.linspace(0, 1, 4)                             # no grid phase there
    assert distances(positions(grid)).min() > 0.3
    check = certify_between(grid, positions, curvature, distances, np.ones((1, 2)), 0.1,
                            1e-3, step=0.2)
    assert not check.ok and check.violations.size == 1
    assert abs(check.violations[0] - 0.5) < 0.02
    assert check.min_sampled < 0.1 - 0.05 + 0.01
    ok = certify_between(grid, positions, curvature, distances, np.ones((1, 2)), 0.04,
                         1e-3, step=0.2)
    assert ok.ok and ok.violations.size == 0 and -1e-3 <= ok.lower_bound <= 0.01
    # Without bisections the bound cannot settle: not ok, and a phase is proposed.
    rough = certify_between(grid, positions, curvature, distances, np.ones((1, 2)), 0.04,
                            1e-3, step=0.2, max_depth=0)
    assert not rough.ok and not rough.certified and rough.violations.size >= 1


# -- the arm: a coarse clearance grid ---------------------------------------------------

@pytest.fixture(scope="module")
def arm() -> ArmReaching:
    return arm_reaching(1, n_steps=STEPS, n_basis=10)


@pytest.fixture(scope="module")
def coarse(arm: ArmReaching) -> tuple:
    """A sphere on the goal-conditioned mean path at phase 0.5, between two of the 10
    clearance phases."""
    cond = arm.promp.condition([arm.goal]).promp
    pose = np.eye(4)
    pose[:3, 3] = frame_positions(arm.robot, cond.mean_trajectory([0.5]))[0]
    scene = Scene((Obstacle.sphere("ball", 0.03, pose),))
    cl = RobotClearance(arm.promp, arm.robot, scene, COARSE, d_safe=D_SAFE)
    return scene, cl


def _solve(arm: ArmReaching, cl: RobotClearance, **kw: object) -> object:
    return condition_constrained(arm.promp, via_points=[arm.goal],
                                 limits=JointLimits.from_robot(arm.robot), clearance=cl,
                                 steps=STEPS, **kw)


def _dense_distance(arm: ArmReaching, scene: Scene, r: object, n: int = 4000) -> np.ndarray:
    Q = r.promp.mean_trajectory(np.linspace(0, 1, n))  # type: ignore[attr-defined]
    return check_trajectory(arm.robot, scene, Q, witnesses=False).distance.min(axis=1)


def test_unrefined_plan_cuts_through_between_grid_phases(arm: ArmReaching,
                                                         coarse: tuple) -> None:
    scene, cl = coarse
    r = _solve(arm, cl, options=SQPOptions(refinement_rounds=0))
    grid = check_trajectory(arm.robot, scene, r.promp.mean_trajectory(COARSE)).distance
    assert grid.min() >= D_SAFE - 1e-6          # the grid check alone is satisfied ...
    dense = _dense_distance(arm, scene, r)
    assert dense.min() < 0.0                     # ... but the plan goes through the sphere
    assert r.status == "not_converged" and not r.ok
    assert "between grid phases" in r.message
    assert r.residuals.swept_clearance < -D_SAFE
    assert r.residuals.swept_bound <= dense.min() - D_SAFE + 1e-9
    assert r.residuals.swept_clearance == pytest.approx(dense.min() - D_SAFE, abs=5e-3)
    swept = check_trajectory(arm.robot, scene,
                             r.promp.mean_trajectory(np.linspace(0, 1, 200)),
                             distances=False,
                             swept_resolution=SweptResolution(contact_tolerance=1e-3)).swept
    assert swept is not None and swept.collision.any()


def test_refined_plan_clears_by_d_safe_everywhere(arm: ArmReaching, coarse: tuple) -> None:
    scene, cl = coarse
    r = _solve(arm, cl)
    assert r.status == "solved", r.message
    tol = cl.swept_tolerance
    dense = _dense_distance(arm, scene, r, n=8000)
    assert dense.min() >= D_SAFE - tol
    assert r.residuals.swept_bound >= -tol
    assert r.residuals.swept_bound <= dense.min() - D_SAFE + 1e-9
    assert r.residuals.swept_clearance == pytest.approx(dense.min() - D_SAFE, abs=5e-4)
    assert r.residuals.min_clearance >= -1e-6      # on the (refined) grid
    # The collision module's swept check (conservative advancement) between dense
    # waypoints of the plan: no contact; the plan still hits the goal and the limits.
    Q = r.promp.mean_trajectory(np.linspace(0, 1, 200))
    rep = check_trajectory(arm.robot, scene, Q,
                           swept_resolution=SweptResolution(contact_tolerance=1e-3))
    assert rep.collision_free and rep.distance.min() >= D_SAFE - tol
    np.testing.assert_allclose(Q[-1], arm.goal.value, atol=1e-9)
    assert np.all(arm.robot.q_max + 1e-9 >= Q) and np.all(arm.robot.q_min - 1e-9 <= Q)
    added = r.warm_start.active["refined_phases"][0]
    assert added.size >= 1 and np.all((added > COARSE[3]) & (added < COARSE[5]))
    # A warm-started repeat starts from the refined grid: no new refinement needed.
    again = _solve(arm, cl, warm_start=r.warm_start)
    assert again.status == "solved" and again.iterations <= 2
    np.testing.assert_allclose(again.promp.mean, r.promp.mean, atol=1e-5)


def test_with_phases_adds_rows_and_validates(arm: ArmReaching, coarse: tuple) -> None:
    _, cl = coarse
    finer = cl.with_phases([0.5, COARSE[2]])  # a grid phase already there is ignored
    assert finer.phase.size == cl.phase.size + 1 and finer.checker is cl.checker
    v = arm.promp.mean
    np.testing.assert_allclose(finer.joints(v)[-1], arm.promp.mean_trajectory([0.5])[0],
                               atol=1e-12)
    assert cl.phase.size == COARSE.size  # the original is unchanged
    with pytest.raises(InvalidInputError, match="phases"):
        cl.with_phases([1.5])
    with pytest.raises(InvalidInputError, match="swept_tolerance"):
        RobotClearance(arm.promp, arm.robot, cl.checker.scene, COARSE, swept_tolerance=0.0)


def test_point_clearance_reports_no_swept_check() -> None:
    from promplan.solvers.constrained.scenarios import frank_2d

    s = frank_2d(1)
    phase = np.linspace(0, 1, s.steps)
    center = s.promp.mean_trajectory([0.5])[0]
    cl = PointClearance(s.promp, center[None], [0.4], phase, d_safe=0.05)
    r = condition_constrained(s.promp, via_points=s.via_points, clearance=cl, steps=s.steps)
    assert r.ok and r.residuals.swept_clearance == np.inf == r.residuals.swept_bound


def _reduced(promp: object, r_dim: int = 20) -> object:
    from promplan.solvers.promp import ProMP

    vals, vecs = np.linalg.eigh(promp.weight_cov())  # type: ignore[attr-defined]
    return ProMP(promp.basis, 7, np.zeros(r_dim), np.diag(vals[-r_dim:]),  # type: ignore[attr-defined]
                 promp.noise_cov, projection=vecs[:, -r_dim:],  # type: ignore[attr-defined]
                 offset=promp.weight_mean(), duration=promp.duration)  # type: ignore[attr-defined]


@pytest.mark.parametrize("reduced", [False, True])
def test_check_between_matches_dense_distances(arm: ArmReaching, coarse: tuple,
                                               reduced: bool) -> None:
    scene, _ = coarse
    promp = _reduced(arm.promp) if reduced else arm.promp
    cl = RobotClearance(promp, arm.robot, scene, COARSE, d_safe=D_SAFE)
    rng = np.random.default_rng(1)
    for _ in range(3):
        v = promp.sample_params(1, rng)[0]
        check = cl.check_between(v)
        x = np.linspace(0, 1, 20001)
        Q = promp.with_params(v, promp.cov).mean_trajectory(x)
        true = check_trajectory(arm.robot, scene, Q, witnesses=False).distance.min() - D_SAFE
        assert check.lower_bound <= true + 1e-9
        assert true <= check.min_sampled + 1e-6
        if check.violations.size == 0:
            assert true >= -cl.swept_tolerance
    if reduced:  # the refinement also works through Omega
        r = condition_constrained(promp, via_points=[arm.goal], clearance=cl, steps=STEPS)
        assert r.status == "solved", r.message
        dense = _dense_distance(arm, scene, r)
        assert dense.min() >= D_SAFE - cl.swept_tolerance
