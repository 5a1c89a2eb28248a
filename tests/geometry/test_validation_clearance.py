"""Branch-and-bound clearance: segment distances and agreement with brute force."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene
from promplan.geometry.validation import build_simulation_model
from promplan.geometry.validation.clearance import (
    RESOLUTION,
    compute_pair_minima,
    lower_bounds,
    segment_distance,
    static_poses,
)
from promplan.geometry.validation.reference import resample_reference, waypoint_times
from promplan.geometry.validation.tracking import simulate_tracking

points = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)


@settings(max_examples=60, deadline=None)
@given(p1=points, q1=points, p2=points, q2=points, degenerate=st.integers(0, 3))
# a segment of 2e-69 m touching a 1 m one (found by hypothesis in CI)
@example(p1=[0.0, 0.0, 1.0], q1=[0.0, 0.0, 0.0], p2=[0.0, 0.0, 0.0],
         q2=[0.0, 2.342150986868969e-69, 0.0], degenerate=0)
@example(p1=[0.0, 2.3e-69, 0.0], q1=[0.0, 0.0, 0.0], p2=[0.0, 0.0, 1.0],
         q2=[0.0, 0.0, 0.0], degenerate=0)
def test_segment_distance_matches_dense_sampling(p1, q1, p2, q2, degenerate) -> None:
    p1, q1, p2, q2 = (np.array(v) for v in (p1, q1, p2, q2))
    if degenerate & 1:
        q1 = p1.copy()
    if degenerate & 2:
        q2 = p2.copy()
    got = float(segment_distance(p1, q1, p2, q2))
    s = np.linspace(0.0, 1.0, 401)
    a = p1 + s[:, None] * (q1 - p1)
    b = p2 + s[:, None] * (q2 - p2)
    brute = np.linalg.norm(a[:, None] - b[None], axis=-1).min()
    step = max(np.linalg.norm(q1 - p1), np.linalg.norm(q2 - p2)) / 400
    assert got <= brute + 1e-9  # never above a realised distance: a valid bound
    assert got >= brute - step - 1e-9


def test_segment_distance_parallel_and_broadcast() -> None:
    p1 = np.array([[0.0, 0, 0], [0, 0, 0]])
    q1 = np.array([[1.0, 0, 0], [1, 0, 0]])
    p2 = np.array([[0.5, 1, 0], [2, 0, 1]])
    q2 = np.array([[1.5, 1, 0], [3, 0, 1]])
    assert np.allclose(segment_distance(p1, q1, p2, q2), [1.0, np.sqrt(2.0)])


def _at(p: list[float], axis_angle: tuple[float, float, float] = (0.0, 0.0, 0.0)
        ) -> np.ndarray:
    """Pose at ``p`` rotated by the rotation vector ``axis_angle`` (Rodrigues)."""
    w = np.asarray(axis_angle, dtype=float)
    angle = float(np.linalg.norm(w))
    K = np.zeros((3, 3))
    if angle > 0:
        x, y, z = w / angle
        K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    T[:3, 3] = p
    return T


SCENE = Scene((
    Obstacle.sphere("ball", 0.1, _at([0.5, -0.4, 0.9])),
    Obstacle.box("crate", [0.15, 0.15, 0.1], _at([0.6, 0.5, 0.3])),
    Obstacle.cylinder("post", 0.05, 1.0, _at([-0.5, 0.3, 0.5])),
    Obstacle.capsule("bar", 0.04, 0.6, _at([0.3, 0.0, 1.3])),
    Obstacle.halfspace("floor"),
))


# A table the arm's first links pass through (penetrations) and the rest move above.
TABLE = Scene((Obstacle.box("table", [0.4, 0.6, 0.02], _at([0.3, 0.0, 0.3])),
               Obstacle.box("tilted", [0.1, 0.2, 0.05], _at([0.5, 0.3, 0.9], (0.5, 0.5, 0.2)))))


def _record(scene: Scene) -> tuple[object, object]:
    sim = build_simulation_model(load_robot("arm7"), scene)
    s = np.linspace(0.0, 1.0, 41)[:, None]
    qa = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.2, 0.0])
    qb = np.array([1.0, -0.3, 0.5, -1.0, 0.5, 0.6, 1.0])
    Q = qa + (qb - qa) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    ref = resample_reference(waypoint_times(41, 0.6), Q, 0.001)
    return sim, simulate_tracking(sim, ref)


@pytest.fixture(scope="module")
def recorded() -> tuple[object, object]:
    return _record(SCENE)


@pytest.fixture(scope="module", params=["primitives", "boxes"])
def any_recorded(request) -> tuple[object, object]:
    return _record(SCENE if request.param == "primitives" else TABLE)


def test_branch_and_bound_equals_brute_force(any_recorded) -> None:
    sim, trace = any_recorded
    m = sim.model
    cap = 2.0
    minima = compute_pair_minima(m, sim.distance_pairs, sim.monitored_geoms, trace.geom_xpos,
                                 trace.geom_xmat, cap)
    d = mujoco.MjData(m)
    K = trace.geom_xpos.shape[0]
    assert trace.geom_xpos.shape == (len(trace.t), 7, 3)  # links 1..7 only
    brute = np.empty((K, len(sim.distance_pairs)))
    for k in range(K):
        d.qpos[:] = trace.q[k]
        mujoco.mj_kinematics(m, d)
        for p, (a, b) in enumerate(sim.distance_pairs):
            brute[k, p] = mujoco.mj_geomDistance(m, d, int(a), int(b), cap, None)
    tol = RESOLUTION + 2 * m.opt.ccd_tolerance
    assert np.allclose(minima.distance, brute.min(axis=0), rtol=0.0, atol=tol)
    assert np.array_equal(brute[minima.step, np.arange(len(minima.step))], minima.distance)
    # The bound prunes most steps (a link stuck through the table, a penetration whose
    # depth the bound cannot see, is evaluated at every step).
    assert minima.evaluations < brute.size / 3
    bounds = lower_bounds(m, sim.distance_pairs, sim.monitored_geoms, trace.geom_xpos,
                          trace.geom_xmat, *static_poses(m))
    # Valid bounds, up to the accuracy of MuJoCo's convex (GJK) distances.
    assert np.all(bounds <= brute + 2 * m.opt.ccd_tolerance)


def test_capped_pairs_report_the_cap(recorded) -> None:
    sim, trace = recorded
    minima = compute_pair_minima(sim.model, sim.distance_pairs, sim.monitored_geoms,
                                 trace.geom_xpos, trace.geom_xmat, 0.05)
    assert np.all(minima.distance <= 0.05)
    assert np.any(minima.distance == 0.05)


def test_clearance_agrees_with_the_collision_module(recorded) -> None:
    """MuJoCo's clearance of the executed motion equals coal's (promplan.geometry.collision)."""
    from promplan.geometry.collision import check_trajectory
    from promplan.geometry.validation.checks import summarize_clearances

    sim, trace = recorded
    ours = {(c.link, c.obstacle): c.min_distance
            for c in summarize_clearances(sim, trace, (), 0.02, 2.0)}
    coal = check_trajectory(load_robot("arm7"), SCENE, trace.q, witnesses=False)
    theirs = dict(zip(coal.pair_names, coal.distance.min(axis=0), strict=True))
    common = sorted(set(ours) & set(theirs))
    assert len(common) == len(ours) == 35
    for key in common:
        assert ours[key] == pytest.approx(theirs[key], abs=1e-5), key


def test_chunked_bounds_and_minima_equal_one_block(any_recorded) -> None:
    """Blocks of one step (lower_bounds) and groups of one pair (compute_pair_minima) give
    the same bounds and minima as one block holding everything."""
    sim, trace = any_recorded
    m, pairs, geoms = sim.model, sim.distance_pairs, sim.monitored_geoms
    xpos, xmat = trace.geom_xpos, trace.geom_xmat
    K, P = xpos.shape[0], len(pairs)
    whole = lower_bounds(m, pairs, geoms, xpos, xmat, *static_poses(m), chunk=K * P)
    for chunk in (1, 3 * P + 1):  # one step per block; blocks that do not divide K
        split = lower_bounds(m, pairs, geoms, xpos, xmat, *static_poses(m), chunk=chunk)
        np.testing.assert_allclose(split, whole, rtol=0.0, atol=1e-12)
    one = compute_pair_minima(m, pairs, geoms, xpos, xmat, 2.0, chunk=K * P,
                              bound_elements=K * P)
    for bound_elements in (1, 3 * K):  # one pair per group; groups that do not divide P
        grouped = compute_pair_minima(m, pairs, geoms, xpos, xmat, 2.0, chunk=5 * P,
                                      bound_elements=bound_elements)
        np.testing.assert_array_equal(grouped.distance, one.distance)
        np.testing.assert_array_equal(grouped.step, one.step)
        assert grouped.evaluations == one.evaluations


def test_clearance_memory_does_not_grow_with_steps_times_pairs() -> None:
    """150 obstacles (1050 link-obstacle pairs) over 3001 steps: a (K, P, 3) float array
    alone would be 76 MB and the unchunked bounds held dozens of them; the chunked search
    peaks at the bound group (8 MB) plus block temporaries."""
    import tracemalloc

    from promplan.geometry.validation.clearance import BOUND_ELEMENTS, CHUNK_ELEMENTS

    rng = np.random.default_rng(3)
    spheres = tuple(Obstacle.sphere(f"s{i}", 0.03, _at(list(rng.uniform([-1, -1, 0],
                                                                         [1, 1, 1.5]))))
                    for i in range(150))
    sim = build_simulation_model(load_robot("arm7"), Scene(spheres))
    m, pairs, geoms = sim.model, sim.distance_pairs, sim.monitored_geoms
    K = 3001
    qa = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.2, 0.0])
    qb = np.array([1.0, -0.3, 0.5, -1.0, 0.5, 0.6, 1.0])
    d = mujoco.MjData(m)
    xpos = np.empty((K, len(geoms), 3))
    xmat = np.empty((K, len(geoms), 9))
    for k, s in enumerate(np.linspace(0.0, 1.0, K)):
        d.qpos[:] = qa + (qb - qa) * s
        mujoco.mj_kinematics(m, d)
        xpos[k], xmat[k] = d.geom_xpos[geoms], d.geom_xmat[geoms]
    assert len(pairs) == 1050 and K * len(pairs) * 3 * 8 > 75e6
    tracemalloc.start()
    try:
        minima = compute_pair_minima(m, pairs, geoms, xpos, xmat, 1.0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    budget = 8 * (BOUND_ELEMENTS + K) + 8 * 3 * 30 * CHUNK_ELEMENTS  # ~ 8 MB + 24 MB
    assert peak < budget, f"peak {peak / 1e6:.1f} MB"
    assert np.all(minima.distance <= 1.0) and np.any(minima.distance < 0.3)
