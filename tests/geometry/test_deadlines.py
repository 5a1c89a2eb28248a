"""``deadline=`` in the geometry loops: MuJoCo validation (every 250 simulation steps and
per clearance pair), trajectory collision checks (per chunk of 256 waypoints, swept
checks, conservative advancement), distance Jacobians and CLIK trajectories.

For each: an already-passed deadline raises DeadlineReached naming the first stage; a
deadline that passes mid-run stops early (the stage names a step / waypoint far below the
end of a run >= 20x longer than the budget); a generous deadline gives results identical
to no deadline (chunked backend calls join to the single-call arrays).
"""

from __future__ import annotations

import re
import time
from typing import Any

import numpy as np
import pytest

from promplan.deadline import Deadline
from promplan.errors import DeadlineReached
from promplan.geometry.clik import solve_clik_trajectory
from promplan.geometry.collision import (
    CollisionChecker,
    SweptResolution,
    check_trajectory,
    distance_jacobians,
    trajectory_in_collision,
)
from promplan.geometry.collision.batching import CHUNK
from promplan.geometry.kinematics import frame_poses
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene, pose_from_position_quaternion
from promplan.geometry.validation import validate_trajectory
from promplan.geometry.validation.tracking import CHECK_EVERY

from ..deadline_helpers import ExpiresAtStage

PASSED = -1.0
GENEROUS = 3600.0
QA = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.2, 0.0])
QB = np.array([1.0, -0.3, 0.5, -1.0, 0.5, 0.6, 1.0])


def _number(exc: DeadlineReached, prefix: str) -> int:
    m = re.fullmatch(rf"{prefix} (\d+)", exc.stage)
    assert m, exc.stage
    return int(m.group(1))


@pytest.fixture(scope="module")
def arm() -> Any:
    return load_robot("arm7")


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene((
        Obstacle.sphere("ball", 0.1, pose_from_position_quaternion([0.4, 0.2, 0.6])),
        Obstacle.box("shelf", [0.2, 0.3, 0.02], pose_from_position_quaternion([0.0, 0.5, 0.4])),
    ))


def _min_jerk(n: int = 101) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    return QA + (QB - QA) * (10 * s**3 - 15 * s**4 + 6 * s**5)


# -- MuJoCo validation --------------------------------------------------------------------

def test_validation_passed_deadline_raises_before_the_build(arm: Any, scene: Scene) -> None:
    with pytest.raises(DeadlineReached) as info:
        validate_trajectory(arm, scene, _min_jerk(), 2.0, deadline=Deadline.after(PASSED))
    assert info.value.stage == "MuJoCo model build"


def test_validation_deadline_stops_a_long_simulation(arm: Any) -> None:
    # 200 s at 1 kHz: 200,000 steps (2 to 5 s of simulation), stopped 0.02 s into it.
    n_steps = 200_000
    kw: dict[str, Any] = {"distances": False, "keep_trace": False}
    setup = 0.0
    for _ in range(2):  # the set-up's cost, warm (the first call also pays one-off costs)
        t0 = time.perf_counter()
        with pytest.raises(DeadlineReached, match="at simulation step 0 "):
            validate_trajectory(arm, None, _min_jerk(), n_steps * 0.001, **kw,
                                deadline=ExpiresAtStage(stage="simulation step 0"))
        setup = time.perf_counter() - t0
    with pytest.raises(DeadlineReached) as info:
        validate_trajectory(arm, None, _min_jerk(), n_steps * 0.001, **kw,
                            deadline=Deadline.after(setup + 0.02))
    k = _number(info.value, "simulation step")
    assert k % CHECK_EVERY == 0 and k < n_steps // 5


def test_validation_generous_deadline_gives_an_identical_report(arm: Any,
                                                                scene: Scene) -> None:
    Q = _min_jerk()
    plain = validate_trajectory(arm, scene, Q, 2.0)
    clock = ExpiresAtStage(stage="never")
    timed = validate_trajectory(arm, scene, Q, 2.0, deadline=clock)
    assert plain.to_dict() == timed.to_dict() and plain.clearances
    assert plain.trace is not None and timed.trace is not None
    for a, b in zip(plain.trace, timed.trace, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    # checked before the build, every CHECK_EVERY steps, and before every pair's search
    steps = [s for s in clock.seen if s.startswith("simulation step")]
    assert clock.seen[0] == "MuJoCo model build"
    assert steps == [f"simulation step {k}" for k in range(0, plain.n_steps + 1, CHECK_EVERY)]
    pairs = [s for s in clock.seen if s.startswith("clearance pair")]
    assert pairs and pairs[-1].endswith(f"of {len(pairs)}")
    again = validate_trajectory(arm, scene, Q, 2.0, deadline=Deadline.after(GENEROUS))
    assert again.to_dict() == plain.to_dict()


def test_validation_clearance_search_checks_every_pair(arm: Any, scene: Scene) -> None:
    with pytest.raises(DeadlineReached, match="clearance pair 2 of"):
        validate_trajectory(arm, scene, _min_jerk(), 2.0,
                            deadline=ExpiresAtStage(stage="clearance pair 2"))


# -- collision checks -------------------------------------------------------------------

def _random_path(arm: Any, n: int, seed: int = 0) -> np.ndarray:
    return arm.random_configurations(n, np.random.default_rng(seed))


def test_collision_passed_deadline_raises_at_the_first_chunk(arm: Any, scene: Scene) -> None:
    Q = _random_path(arm, 10)
    for call in (lambda d: check_trajectory(arm, scene, Q, deadline=d),
                 lambda d: check_trajectory(arm, scene, Q, distances=False, deadline=d),
                 lambda d: trajectory_in_collision(arm, scene, Q, deadline=d),
                 lambda d: CollisionChecker(arm, scene).waypoint_collisions(Q, deadline=d)):
        with pytest.raises(DeadlineReached) as info:
            call(Deadline.after(PASSED))
        assert info.value.stage == "collision check waypoint 0"
    with pytest.raises(DeadlineReached, match="distance Jacobians waypoint 0"):
        distance_jacobians(arm, scene, Q, deadline=Deadline.after(PASSED))


def test_collision_deadline_stops_a_long_check_mid_run(arm: Any, scene: Scene) -> None:
    # 400,000 waypoints with signed distances: 2 to 4 s in one backend call.
    n = 400_000
    Q = _random_path(arm, n)
    with pytest.raises(DeadlineReached) as info:
        check_trajectory(arm, scene, Q, witnesses=False, deadline=Deadline.after(0.02))
    i = _number(info.value, "collision check waypoint")
    assert i % CHUNK == 0 and i < n // 20


def test_chunked_checks_are_identical_to_one_batch(arm: Any, scene: Scene) -> None:
    Q = _random_path(arm, 3 * CHUNK + 17, seed=1)
    swept = 0.3
    for backend in ("coal", "fcl"):
        plain = check_trajectory(arm, scene, Q, backend=backend, swept_resolution=swept)
        clock = ExpiresAtStage(stage="never")
        timed = check_trajectory(arm, scene, Q, backend=backend, swept_resolution=swept,
                                 deadline=clock)
        assert plain.in_collision.any() and not plain.in_collision.all()
        for name in ("in_collision", "pair_collision", "distance"):
            assert np.array_equal(getattr(plain, name), getattr(timed, name)), name
        # coal's witness points and normals depend at round-off on the query before
        # (GJK warm start), whether the batch is split or not: equal to 1e-15
        for name in ("point_robot", "point_other", "normal"):
            np.testing.assert_allclose(getattr(plain, name), getattr(timed, name), rtol=0,
                                       atol=1e-14, err_msg=name)
        assert plain.swept is not None and timed.swept is not None
        assert np.array_equal(plain.swept.pair_collision, timed.swept.pair_collision)
        assert np.array_equal(plain.swept.first_contact, timed.swept.first_contact,
                              equal_nan=True)
        starts = [int(s.rsplit(" ", 1)[1]) for s in clock.seen
                  if s.startswith("collision check waypoint")]
        assert starts == list(range(0, len(Q), CHUNK))
        assert any(s.startswith("swept collision check waypoint") for s in clock.seen)
    flags = check_trajectory(arm, scene, Q, distances=False)
    flags_timed = check_trajectory(arm, scene, Q, distances=False,
                                   deadline=Deadline.after(GENEROUS))
    assert np.array_equal(flags.pair_collision, flags_timed.pair_collision)
    assert trajectory_in_collision(arm, scene, Q) == trajectory_in_collision(
        arm, scene, Q, deadline=Deadline.after(GENEROUS))
    jac = distance_jacobians(arm, scene, Q, select="per_geometry")
    jac_timed = distance_jacobians(arm, scene, Q, select="per_geometry",
                                   deadline=Deadline.after(GENEROUS))
    assert np.array_equal(jac.distance, jac_timed.distance)
    assert np.array_equal(jac.pair_index, jac_timed.pair_index)
    np.testing.assert_allclose(jac.jacobian, jac_timed.jacobian, rtol=0, atol=1e-14)


def test_conservative_advancement_checks_every_step(arm: Any, scene: Scene) -> None:
    Q = _min_jerk(6)
    res = SweptResolution(contact_tolerance=1e-3)
    plain = check_trajectory(arm, scene, Q, swept_resolution=res)
    clock = ExpiresAtStage(stage="never")
    timed = check_trajectory(arm, scene, Q, swept_resolution=res, deadline=clock)
    assert plain.swept is not None and timed.swept is not None
    assert np.array_equal(plain.swept.n_samples, timed.swept.n_samples)
    n_steps = sum(s.startswith("conservative advancement step") for s in clock.seen)
    assert n_steps == int(plain.swept.n_samples.max()) > 1
    with pytest.raises(DeadlineReached, match="conservative advancement step 2"):
        trajectory_in_collision(arm, scene, Q, swept_resolution=res,
                                deadline=ExpiresAtStage(stage="conservative advancement step 2"))


# -- CLIK ---------------------------------------------------------------------------------

def _targets(arm: Any, n: int) -> np.ndarray:
    t = np.linspace(0, 1, n)
    Q_ref = arm.q_mid + 0.4 * np.sin(np.pi * t)[:, None] * np.linspace(0.3, 1.0, 7)
    return frame_poses(arm, Q_ref)


def test_clik_trajectory_checks_every_waypoint(arm: Any) -> None:
    T = _targets(arm, 30)
    with pytest.raises(DeadlineReached) as info:
        solve_clik_trajectory(arm, T[:, :3, 3], T[:, :3, :3], deadline=Deadline.after(PASSED))
    assert info.value.stage == "CLIK waypoint 0"
    plain = solve_clik_trajectory(arm, T[:, :3, 3], T[:, :3, :3])
    timed = solve_clik_trajectory(arm, T[:, :3, 3], T[:, :3, :3],
                                  deadline=Deadline.after(GENEROUS))
    for a, b in zip(plain, timed, strict=True):
        assert np.array_equal(a, b)
    with pytest.raises(DeadlineReached, match="CLIK waypoint 7"):
        solve_clik_trajectory(arm, T[:, :3, 3], T[:, :3, :3],
                              deadline=ExpiresAtStage(stage="CLIK waypoint 7"))
