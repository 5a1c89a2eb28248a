"""Signed distances against analytic formulas; coal and python-fcl agree; meshes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from promplan.geometry.collision import CollisionChecker, check_trajectory
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene, pose_from_position_quaternion

from .collision_helpers import capsule_segments, point_segment, segment_box, segment_segment

FCL_TOL = 2e-3  # python-fcl GJK error measured up to 1.9e-3 m (architecture.md)


@pytest.fixture(scope="module")
def arm() -> object:
    return load_robot("arm7")


def _configs(arm, n: int, seed: int) -> np.ndarray:
    return arm.random_configurations(n, np.random.default_rng(seed))


def _near_link(arm, q: np.ndarray, rng: np.random.Generator, reach: float) -> np.ndarray:
    """A point at distance up to ``reach`` from the axis of a random moving link."""
    segs = capsule_segments(arm, q)
    name = rng.choice([n for n in segs if n != "link0"])
    a, b, _ = segs[name]
    p = a + rng.uniform(0.2, 0.8) * (b - a)
    v = rng.normal(size=3)
    v -= v @ (b - a) / ((b - a) @ (b - a)) * (b - a)
    return p + reach * v / np.linalg.norm(v)


def _robot_column(report, obstacle: str) -> dict[str, int]:
    return {a: k for k, (a, b) in enumerate(report.pair_names) if b == obstacle}


def test_sphere_distances_are_exact(arm) -> None:
    rng = np.random.default_rng(1)
    for q in _configs(arm, 6, 0):
        center = _near_link(arm, q, rng, rng.uniform(0.0, 0.25))
        radius = float(rng.uniform(0.02, 0.1))
        scene = Scene((Obstacle.sphere("ball", radius, pose_from_position_quaternion(center)),))
        rep = check_trajectory(arm, scene, q)
        segs = capsule_segments(arm, q)
        for link, k in _robot_column(rep, "ball").items():
            a, b, r = segs[link]
            d_axis, closest = point_segment(center, a, b)
            expected = d_axis - r - radius
            assert rep.distance[0, k] == pytest.approx(expected, abs=1e-9)
            assert rep.pair_collision[0, k] == (expected <= 0)
            # witness points on both surfaces, normal from the ball towards the link
            n = (closest - center) / d_axis
            assert np.allclose(rep.normal[0, k], n, atol=1e-6)
            assert np.allclose(rep.point_other[0, k], center + radius * n, atol=1e-6)
            assert np.allclose(rep.point_robot[0, k], closest - r * n, atol=1e-6)


def test_capsule_and_halfspace_distances_are_exact(arm) -> None:
    rng = np.random.default_rng(2)
    for q in _configs(arm, 6, 3):
        center = _near_link(arm, q, rng, rng.uniform(0.0, 0.25))
        R = pose_from_position_quaternion(center, rng.normal(size=4))
        floor = pose_from_position_quaternion([0, 0, rng.uniform(0.0, 0.6)], rng.normal(size=4))
        scene = Scene((Obstacle.capsule("rod", 0.03, 0.5, R), Obstacle.halfspace("floor", floor)))
        rep = check_trajectory(arm, scene, q)
        segs = capsule_segments(arm, q)
        axis = R[:3, 2]
        b0, b1 = center - 0.25 * axis, center + 0.25 * axis
        up, origin = floor[:3, 2], floor[:3, 3]
        for link, k in _robot_column(rep, "rod").items():
            a, b, r = segs[link]
            assert rep.distance[0, k] == pytest.approx(segment_segment(a, b, b0, b1) - r - 0.03,
                                                       abs=1e-9)
        for link, k in _robot_column(rep, "floor").items():
            a, b, r = segs[link]
            height = min((a - origin) @ up, (b - origin) @ up)
            assert rep.distance[0, k] == pytest.approx(height - r, abs=1e-9)


def test_box_distances_match_analytic(arm) -> None:
    rng = np.random.default_rng(4)
    for q in _configs(arm, 6, 5):
        center = _near_link(arm, q, rng, rng.uniform(0.15, 0.35))
        pose = pose_from_position_quaternion(center, rng.normal(size=4))
        half = rng.uniform(0.02, 0.08, size=3)
        rep = check_trajectory(arm, Scene((Obstacle.box("box", half, pose),)), q)
        segs = capsule_segments(arm, q)
        for link, k in _robot_column(rep, "box").items():
            a, b, r = segs[link]
            expected = segment_box(a, b, pose, half) - r
            if expected > 1e-6:  # the analytic formula covers separation
                assert rep.distance[0, k] == pytest.approx(expected, abs=1e-7)


def test_penetration_depth_is_signed(arm) -> None:
    q = arm.q_mid
    segs = capsule_segments(arm, q)
    a, b, r = segs["link3"]
    center = (a + b) / 2 + 0.01 * np.cross(b - a, [1.0, 0.0, 0.0]) / np.linalg.norm(b - a)
    rep = check_trajectory(arm, Scene((Obstacle.sphere("s", 0.05, pose_from_position_quaternion(
        center)),)), q)
    k = rep.pairs.index("link3", "s")
    d_axis, _ = point_segment(center, a, b)
    assert rep.distance[0, k] == pytest.approx(d_axis - r - 0.05, abs=1e-9)
    assert rep.distance[0, k] < -0.05 and rep.pair_collision[0, k] and rep.in_collision[0]


def _mixed_scene(arm, seed: int) -> tuple[Scene, np.ndarray]:
    rng = np.random.default_rng(seed)
    Q = _configs(arm, 8, seed)
    obs = []
    for i in range(8):
        c = _near_link(arm, Q[i], rng, rng.uniform(0.1, 0.3))
        T = pose_from_position_quaternion(c, rng.normal(size=4))
        obs.append([Obstacle.sphere(f"s{i}", 0.06, T), Obstacle.box(f"b{i}", [0.05, 0.04, 0.03], T),
                    Obstacle.capsule(f"c{i}", 0.03, 0.2, T),
                    Obstacle.cylinder(f"y{i}", 0.04, 0.15, T)][i % 4])
    return Scene(tuple(obs)), Q


def test_coal_and_fcl_agree_within_fcl_tolerance(arm) -> None:
    scene, Q = _mixed_scene(arm, 7)
    coal = CollisionChecker(arm, scene, backend="coal").check(Q)
    fcl = CollisionChecker(arm, scene, backend="fcl").check(Q)
    assert coal.pair_names == fcl.pair_names
    assert np.abs(coal.distance - fcl.distance).max() < FCL_TOL
    clear = np.abs(coal.distance) > FCL_TOL
    assert np.array_equal(coal.pair_collision[clear], fcl.pair_collision[clear])
    # witness points agree where the closest feature is unique (sphere obstacles)
    cols = [k for k, (_, b) in enumerate(coal.pair_names) if b.startswith("s")]
    assert np.abs(coal.point_robot[:, cols] - fcl.point_robot[:, cols]).max() < 5 * FCL_TOL
    assert np.abs(coal.point_other[:, cols] - fcl.point_other[:, cols]).max() < 5 * FCL_TOL
    ok = coal.distance[:, cols] > 0.01
    assert np.abs(coal.normal[:, cols][ok] - fcl.normal[:, cols][ok]).max() < 0.05
    yes_no = [CollisionChecker(arm, scene, backend=b).waypoint_collisions(Q) for b in
              ("coal", "fcl")]
    assert np.array_equal(yes_no[0], coal.in_collision)
    assert np.array_equal(yes_no[1], fcl.in_collision) or np.abs(coal.distance).min() < FCL_TOL


@pytest.mark.parametrize("convex", [False, True])
def test_mesh_obstacle_distances(arm, convex: bool) -> None:
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.08)
    q = arm.q_mid
    rng = np.random.default_rng(11)
    centers = [_near_link(arm, q, rng, reach) for reach in (0.2, 0.3, 0.05)]
    obs = tuple(Obstacle.mesh(f"m{i}", sphere.vertices, sphere.faces,
                              pose_from_position_quaternion(c), convex=convex)
                for i, c in enumerate(centers))
    balls = tuple(Obstacle.sphere(f"m{i}", 0.08, pose_from_position_quaternion(c))
                  for i, c in enumerate(centers))
    mesh_rep = check_trajectory(arm, Scene(obs), q)
    ball_rep = check_trajectory(arm, Scene(balls), q)
    sep = ball_rep.distance > 0
    # the inscribed polyhedron is at most 1.3 mm inside the sphere at subdivision 3
    assert np.allclose(mesh_rep.distance[sep], ball_rep.distance[sep], atol=1.5e-3)
    assert np.array_equal(mesh_rep.pair_collision[np.abs(ball_rep.distance) > 2e-3],
                          ball_rep.pair_collision[np.abs(ball_rep.distance) > 2e-3])
    if convex:  # exact signed distance of the convex hull in penetration too
        pen = ball_rep.distance < -2e-3
        assert pen.any()
        assert np.allclose(mesh_rep.distance[pen], ball_rep.distance[pen], atol=1.5e-3)
    fcl_rep = CollisionChecker(arm, Scene(obs), backend="fcl").check(q)
    sep = ball_rep.distance > 0.01
    assert np.abs(fcl_rep.distance[sep] - mesh_rep.distance[sep]).max() < FCL_TOL
    # fcl's witness points (swapped back for shape-mesh queries) lie on the right surfaces
    segs = capsule_segments(arm, q)
    for k, (link, ob) in enumerate(fcl_rep.pair_names):
        if not sep[0, k]:
            continue
        a, b, r = segs[link]
        assert point_segment(fcl_rep.point_robot[0, k], a, b)[0] == pytest.approx(r, abs=FCL_TOL)
        center = centers[int(ob[1:])]
        assert np.linalg.norm(fcl_rep.point_other[0, k] - center) == pytest.approx(0.08,
                                                                                   abs=FCL_TOL)


_SHALLOW_BOX = """
import numpy as np
from promplan.geometry.collision import check_trajectory
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene
arm = load_robot("arm7")
for depth in (6e-10, 1e-9, 2e-9, 4e-9, 8e-9, 2e-8, 1e-7, 1e-5):
    T = np.eye(4)
    T[:3, 3] = [0.15 - depth, 0.0, 0.84]  # the link4 capsule (r 0.05) in a box face
    scene = Scene((Obstacle.box("o", [0.1, 0.1, 0.05], T),))
    coal = check_trajectory(arm, scene, np.zeros((1, 7))).min_distance[0]
    fcl = check_trajectory(arm, scene, np.zeros((1, 7)), backend="fcl").min_distance[0]
    print(depth, coal, fcl)
"""


def test_fcl_nanometre_penetrations_do_not_abort_the_process() -> None:
    """python-fcl's signed-distance EPA throws an uncaught C++ exception (the process
    aborts) on penetrations of about 1e-9 m: run in a child process, which must finish
    with every depth agreeing with coal."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _SHALLOW_BOX], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [[float(v) for v in line.split()] for line in out.stdout.splitlines()]
    assert len(rows) == 8
    for depth, coal, fcl in rows:
        assert coal == pytest.approx(-depth, rel=0.05)
        assert fcl <= 0.0 and abs(fcl - coal) < FCL_TOL


@pytest.mark.parametrize("radius", [20.0, 100.0, 1e5])
def test_fcl_deep_inside_a_large_sphere_is_exact(arm, radius: float) -> None:
    """The whole arm inside a sphere centred at its base: the depth of each link is the
    radius minus its farthest point's distance from the centre (coal agrees)."""
    scene = Scene((Obstacle.sphere("ball", radius, np.eye(4)),))
    q = np.zeros((1, 7))
    coal = CollisionChecker(arm, scene, backend="coal").check(q)
    fcl = CollisionChecker(arm, scene, backend="fcl").check(q)
    np.testing.assert_allclose(fcl.distance, coal.distance, rtol=1e-9, atol=FCL_TOL)
    assert fcl.min_distance[0] <= -(radius - 2.0)  # (the arm reaches < 2 m)
    assert np.all(np.isfinite(fcl.normal)) and np.allclose(
        np.linalg.norm(fcl.normal, axis=-1), 1.0)
