"""Trajectory reports: layout, fast path, self-collision, swept checks, errors."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from promplan.errors import InvalidInputError
from promplan.geometry.collision import (
    CollisionChecker,
    SweptResolution,
    available_backends,
    check_trajectory,
    distance_jacobians,
    motion_bound_matrix,
    trajectory_in_collision,
)
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene, pose_from_position_quaternion

from .collision_helpers import capsule_segments, segment_segment

BACKENDS = ("coal", "fcl")


@pytest.fixture(scope="module")
def arm() -> object:
    return load_robot("arm7")


@pytest.fixture(scope="module")
def bimanual() -> object:
    return load_robot("bimanual14")


def _scene() -> Scene:
    return Scene((
        Obstacle.halfspace("floor"),
        Obstacle.sphere("ball", 0.1, pose_from_position_quaternion([0.5, 0.0, 0.6])),
        Obstacle.box("shelf", [0.2, 0.3, 0.02], pose_from_position_quaternion([0.0, 0.5, 0.4])),
    ))


def test_layout_and_static_base(arm) -> None:
    scene = _scene()
    Q = arm.random_configurations(5, np.random.default_rng(0))
    rep = check_trajectory(arm, scene, Q)
    moving = [o.name for o in arm.collision_model.geometryObjects if o.name not in arm.base_links]
    assert rep.pair_names == tuple((g, o) for g in moving for o in scene.names)
    assert rep.pairs.n_obstacle_pairs == len(rep.pair_names)
    N, P = 5, len(rep.pair_names)
    assert rep.distance.shape == (N, P) and rep.pair_collision.shape == (N, P)
    assert rep.point_robot.shape == rep.point_other.shape == rep.normal.shape == (N, P, 3)
    assert np.allclose(np.linalg.norm(rep.normal, axis=-1), 1.0)
    # witness geometry: p_other = p_robot - d n
    assert np.allclose(rep.point_other, rep.point_robot - rep.distance[..., None] * rep.normal)
    assert np.array_equal(rep.min_distance, rep.distance.min(axis=1))
    assert np.array_equal(rep.in_collision, rep.pair_collision.any(axis=1))
    assert rep.swept is None
    with pytest.raises(ValueError):
        rep.distance[0, 0] = 1.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_fast_path_and_flags_agree_with_distances(arm, backend: str) -> None:
    scene = Scene(_scene().obstacles[1:])  # fcl gives no half-space distances
    Q = arm.random_configurations(40, np.random.default_rng(1))
    checker = CollisionChecker(arm, scene, backend=backend)
    full = checker.check(Q)
    flags = checker.check(Q, distances=False)
    assert flags.distance is None and flags.normal is None
    clear = np.abs(full.distance) > 2e-3
    assert np.array_equal(flags.pair_collision[clear], full.pair_collision[clear])
    yes_no = checker.waypoint_collisions(Q)
    assert np.array_equal(yes_no, flags.in_collision)
    assert full.in_collision.any() and not full.in_collision.all()  # the test can fail
    assert checker.in_collision(Q) == bool(yes_no.any())
    free = Q[~yes_no]
    assert not trajectory_in_collision(arm, scene, free, backend=backend)
    assert check_trajectory(arm, scene, free, backend=backend).collision_free


def test_halfspace_with_fcl_is_a_clear_error(arm) -> None:
    from promplan.errors import InvalidInputError

    with pytest.raises(InvalidInputError, match=r"backend.*half-space"):
        check_trajectory(arm, _scene(), arm.q_mid, backend="fcl")
    # yes/no with a half-space works on fcl and agrees with coal
    Q = arm.random_configurations(30, np.random.default_rng(2))
    a = CollisionChecker(arm, _scene(), backend="fcl").waypoint_collisions(Q)
    b = CollisionChecker(arm, _scene(), backend="coal").waypoint_collisions(Q)
    assert np.array_equal(a, b)


def test_self_collision_pairs_and_distances(bimanual) -> None:
    checker = CollisionChecker(bimanual, Scene(), self_collision=True)
    names = checker.pairs.names
    adjacent = {frozenset(p) for p in bimanual.adjacent_pairs}
    assert names and all(frozenset(p) not in adjacent for p in names)
    assert ("left_link7", "right_link7") in names
    assert all(not (a in bimanual.base_links and b in bimanual.base_links) for a, b in names)
    rng = np.random.default_rng(3)
    Q = bimanual.random_configurations(30, rng)
    rep = checker.check(Q)
    for i in range(0, 30, 6):
        segs = capsule_segments(bimanual, Q[i])
        for k, (a, b) in enumerate(names):
            (a0, a1, ra), (b0, b1, rb) = segs[a], segs[b]
            assert rep.distance[i, k] == pytest.approx(segment_segment(a0, a1, b0, b1) - ra - rb,
                                                       abs=1e-8)
    fcl_checker = CollisionChecker(bimanual, Scene(), backend="fcl", self_collision=True)
    fcl = fcl_checker.check(Q)
    assert np.abs(fcl.distance - rep.distance).max() < 2e-3
    clear = np.abs(rep.distance).min(axis=1) > 2e-3
    assert np.array_equal(fcl_checker.waypoint_collisions(Q)[clear], rep.in_collision[clear])
    assert rep.in_collision.any()  # random bimanual configurations do self-collide
    # the yes/no path (broadphase-culled or plain pair loop) agrees with the pair flags
    for broadphase in (True, False):
        checker.backend.broadphase = broadphase  # type: ignore[attr-defined]
        assert np.array_equal(checker.waypoint_collisions(Q), rep.in_collision)
    assert not CollisionChecker(bimanual, Scene()).check(Q).pairs.names  # no pairs without it


def _wall_case(arm) -> tuple[Scene, np.ndarray]:
    """Two free waypoints, the arm swinging through a 2 mm wall in between."""
    q0 = np.zeros(arm.n_dofs)
    q0[1] = 1.4
    Q = np.array([q0, q0])
    Q[0, 0], Q[1, 0] = -1.0, 1.0
    shoulder = capsule_segments(arm, q0)["link2"][0]
    wall = Obstacle.box("wall", [0.3, 0.001, 0.3],
                        pose_from_position_quaternion([0.6, 0.0, shoulder[2]]))
    return Scene((wall,)), Q


@pytest.mark.parametrize("backend", BACKENDS)
def test_thin_wall_caught_by_swept_check(arm, backend: str) -> None:
    scene, Q = _wall_case(arm)
    checker = CollisionChecker(arm, scene, backend=backend)
    plain = checker.check(Q, distances=False)
    assert not plain.in_collision.any() and plain.collision_free  # missed without the sweep
    coarse = checker.check(Q, distances=False, swept_resolution=2.5)  # one step: still missed
    assert coarse.swept.n_samples.tolist() == [1] and coarse.collision_free
    for res in (0.05, SweptResolution(max_cartesian_step=0.02)):
        rep = checker.check(Q, distances=False, swept_resolution=res)
        assert rep.swept.collision.tolist() == [True] and not rep.collision_free
        assert 0.3 < rep.swept.first_contact[0] < 0.5  # wall crossed just before q1 = 0
        hit = {rep.pair_names[k][0] for k in np.flatnonzero(rep.swept.pair_collision[0])}
        assert hit and all(b == "wall" for _, b in rep.pair_names)
        assert checker.in_collision(Q, swept_resolution=res)
    assert not checker.in_collision(Q)


def test_cartesian_bound_holds(arm) -> None:
    R = motion_bound_matrix(arm)
    rng = np.random.default_rng(4)
    data = arm.model.createData()
    gdata = pin.GeometryData(arm.collision_model)
    objs = list(arm.collision_model.geometryObjects)

    def surface_points(q: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(arm.model, data, q)
        pin.updateGeometryPlacements(arm.model, data, arm.collision_model, gdata)
        pts = []
        for g, o in enumerate(objs):
            M = gdata.oMg[g]
            h, r = o.geometry.halfLength, o.geometry.radius
            local = np.array([[r, 0, h + r], [0, -r, -h - r], [-r, 0, 0.3 * h]])
            pts.append(local @ M.rotation.T + M.translation)
        return np.array(pts)  # (G, 3, 3)

    for _ in range(20):
        q0 = arm.random_configurations(1, rng)[0]
        q1 = np.clip(q0 + rng.normal(scale=0.3, size=arm.n_dofs), arm.q_min, arm.q_max)
        bound = R @ np.abs(q1 - q0)
        p0 = surface_points(q0)
        for s in (0.5, 1.0):
            moved = np.linalg.norm(surface_points(q0 + s * (q1 - q0)) - p0, axis=-1).max(axis=1)
            assert np.all(moved <= s * bound + 1e-12)
    # the subdivision honours the requested Cartesian step
    Q = arm.random_configurations(4, rng)
    rep = check_trajectory(arm, Scene(), Q, swept_resolution=SweptResolution(
        max_cartesian_step=0.05))
    need = (np.abs(np.diff(Q, axis=0)) @ R.T).max(axis=1)
    assert np.all(need / rep.swept.n_samples <= 0.05 + 1e-12)


def test_bad_inputs_are_clear_errors(arm) -> None:
    scene = _scene()
    with pytest.raises(InvalidInputError) as info:
        check_trajectory(arm, scene, np.zeros((3, 7)), backend="bullet")
    for name in available_backends():
        assert repr(name) in str(info.value)
    Q = np.zeros((3, 7))
    Q[1, 2] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        check_trajectory(arm, scene, Q)
    with pytest.raises(InvalidInputError, match=r"\(\*, 7\)"):
        check_trajectory(arm, scene, np.zeros((3, 6)))
    with pytest.raises(InvalidInputError, match="scene"):
        check_trajectory(arm, {"obstacles": []}, np.zeros((3, 7)))  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="swept_resolution"):
        check_trajectory(arm, scene, np.zeros((3, 7)), swept_resolution=0.0)
    with pytest.raises(InvalidInputError, match="exactly one"):
        SweptResolution(max_joint_step=0.1, max_cartesian_step=0.1)
    with pytest.raises(InvalidInputError, match="swept_resolution"):
        check_trajectory(arm, scene, np.array([np.zeros(7), np.full(7, 2.0)]),
                         swept_resolution=1e-9)
    single = check_trajectory(arm, scene, arm.q_mid)
    assert single.distance.shape[0] == 1


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("n_waypoints", [0, 1, 2])
def test_degenerate_sizes(arm, backend: str, n_waypoints: int) -> None:
    ball = Scene((Obstacle.sphere("s", 0.1, pose_from_position_quaternion([0.5, 0.5, 1.2])),))
    for scene in (ball, Scene()):
        Q = np.zeros((n_waypoints, 7))
        rep = check_trajectory(arm, scene, Q, backend=backend,
                               swept_resolution=SweptResolution(contact_tolerance=1e-3))
        P = len(rep.pair_names)
        assert rep.distance.shape == (n_waypoints, P)
        assert rep.normal.shape == (n_waypoints, P, 3)
        assert rep.swept.collision.shape == (max(n_waypoints - 1, 0),)
        jac = distance_jacobians(arm, scene, Q, backend=backend, select="per_geometry")
        assert jac.jacobian.shape == (n_waypoints, 7 if P else 0, 7)
        assert rep.collision_free
        assert not trajectory_in_collision(arm, scene, Q, backend=backend, swept_resolution=0.1)


def test_conservative_advancement_never_tunnels(arm) -> None:
    _, Q = _wall_case(arm)
    q0 = Q[0]
    shoulder = capsule_segments(arm, q0)["link2"][0]
    sheet = Scene((Obstacle.box("sheet", [0.3, 1e-6, 0.3],  # 2 micrometres thick
                                pose_from_position_quaternion([0.6, 0.0, shoulder[2]])),))
    ca = SweptResolution(contact_tolerance=1e-3)
    rep = check_trajectory(arm, sheet, Q, swept_resolution=ca)
    assert rep.swept.mode == "conservative" and rep.swept.collision.tolist() == [True]
    fine = check_trajectory(arm, sheet, Q, distances=False,
                            swept_resolution=SweptResolution(max_cartesian_step=2e-3))
    assert fine.swept.collision.tolist() == [True]
    # CA stops at (or just before) the first sampled contact
    assert fine.swept.first_contact[0] - 0.01 < rep.swept.first_contact[0] \
        <= fine.swept.first_contact[0]
    s = rep.swept.first_contact[0]
    at = check_trajectory(arm, sheet, Q[0] + s * (Q[1] - Q[0]))
    assert at.min_distance[0] <= 1e-3
    assert trajectory_in_collision(arm, sheet, Q, swept_resolution=ca)
    assert not trajectory_in_collision(arm, sheet, Q)


def test_conservative_advancement_is_sound(arm) -> None:
    rng = np.random.default_rng(7)
    scene = Scene(tuple(
        Obstacle.sphere(f"s{i}", 0.08, pose_from_position_quaternion(
            rng.uniform([-0.6, -0.6, 0.3], [0.6, 0.6, 1.1]))) for i in range(6)))
    Q = arm.random_configurations(12, rng)
    checker = CollisionChecker(arm, scene)
    ca = checker.check(Q, distances=False,
                       swept_resolution=SweptResolution(contact_tolerance=1e-3)).swept
    fine = checker.check(Q, distances=False,
                         swept_resolution=SweptResolution(max_cartesian_step=0.01)).swept
    assert fine.collision.any() and not fine.collision.all()  # a test that can fail
    # every sampled collision is found, and nothing reported free by CA collides
    assert np.all(ca.collision[fine.collision])
    assert np.all(ca.pair_collision[fine.pair_collision])
    assert np.all(ca.first_contact[fine.collision] <= fine.first_contact[fine.collision])


def test_conservative_advancement_self_pairs(bimanual) -> None:
    rng = np.random.default_rng(8)
    checker = CollisionChecker(bimanual, Scene(), self_collision=True)
    C = bimanual.random_configurations(200, rng)
    hits = C[checker.waypoint_collisions(C)]  # self-colliding configurations
    segments = []
    for c in hits:  # free endpoints a, b whose segment passes through c at s = 0.5
        for _ in range(30):
            delta = rng.normal(size=bimanual.n_dofs)
            delta *= rng.uniform(0.2, 1.0) / np.linalg.norm(delta)
            ends = np.array([c - delta, c + delta])
            if not checker.waypoint_collisions(ends).any():
                segments.append(ends)
                break
    assert len(segments) >= 2
    Q = np.concatenate(segments[:3])
    ca = checker.check(Q, distances=False,
                       swept_resolution=SweptResolution(contact_tolerance=1e-3)).swept
    fine = checker.check(Q, distances=False,
                         swept_resolution=SweptResolution(max_cartesian_step=0.01)).swept
    assert fine.pair_collision.any()
    assert np.all(ca.pair_collision[fine.pair_collision])
    assert np.all(ca.collision[fine.collision])


def test_checker_cache(arm) -> None:
    import threading

    from promplan.geometry.collision import get_checker

    scene = _scene()
    a = get_checker(arm, scene)
    assert get_checker(arm, scene) is a
    assert get_checker(arm, scene, backend="fcl") is not a
    assert get_checker(arm, Scene(scene.obstacles)) is not a
    other: list[object] = []
    t = threading.Thread(target=lambda: other.append(get_checker(arm, scene)))
    t.start()
    t.join()
    assert other[0] is not a  # one cache per thread
