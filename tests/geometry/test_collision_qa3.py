"""Regression tests of the QA2 collision findings (yes/no paths, fcl half-spaces, fcl
witness points, containment in watertight non-convex meshes)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.geometry.collision import CollisionChecker, check_trajectory
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene, pose_from_position_quaternion

from .collision_helpers import capsule_segments, point_segment

BACKENDS = ("coal", "fcl")


@pytest.fixture(scope="module")
def arm() -> object:
    return load_robot("arm7")


def _yes_no_paths(checker: CollisionChecker, Q: np.ndarray) -> dict[str, np.ndarray]:
    """Every yes/no answer of a checker for Q, per waypoint where it has one."""
    flags = checker.check(Q, distances=False).in_collision
    resting = np.repeat(Q[:1], 3, axis=0)  # a segment resting at Q[0]: swept interiors
    swept = checker.check(resting, distances=False, swept_resolution=1e-3).swept
    assert swept is not None
    return {"waypoint_collisions": checker.waypoint_collisions(Q),
            "check(distances=False)": flags,
            "in_collision": np.array([checker.in_collision(q[None]) for q in Q]),
            "swept interior": np.repeat(swept.collision[0], len(Q))}


# -- 2: the yes/no paths equal the distance path on deep capsule-box penetrations --------

@pytest.mark.parametrize("backend", BACKENDS)
def test_yes_no_sees_capsule_deep_in_a_slab_box(arm, backend: str) -> None:
    """link1 stands vertically in a slab whose centre axis is the base axis: coal's
    boolean-only collide (enable_contact=False) missed it at 31 of 50 random q."""
    slab = Scene((Obstacle.box("slab", [0.5, 0.5, 0.1],
                               pose_from_position_quaternion([0, 0, 0.1])),))
    Q = arm.random_configurations(50, np.random.default_rng(0))[[5, 7, 8, 12, 14, 18, 21]]
    checker = CollisionChecker(arm, slab, backend=backend)
    truth = checker.check(Q, witnesses=False)
    assert truth.distance is not None
    assert np.all(truth.distance.min(axis=1) < -0.1)  # 0.1075 m deep
    assert truth.in_collision.all()
    for path, flags in _yes_no_paths(checker, Q).items():
        assert np.array_equal(flags, truth.in_collision), path
    assert np.array_equal(checker.check(Q, distances=False).pair_collision,
                          truth.pair_collision)


@pytest.mark.parametrize("height", [0.45, 0.7, 1.0])
def test_yes_no_sees_arm_through_a_centred_plate(arm, height: float) -> None:
    """The straight-up arm yawed through a plate centred on the base axis (at z = 0.45
    the yes/no path said 37 of 73 configurations collide; all 73 do)."""
    Q = np.zeros((73, 7))
    Q[:, 0] = np.linspace(-2.9, 2.9, 73)
    plate = Scene((Obstacle.box("plate", [0.3, 0.3, 0.03],
                                pose_from_position_quaternion([0, 0, height])),))
    for backend in BACKENDS:
        checker = CollisionChecker(arm, plate, backend=backend)
        truth = checker.check(Q, witnesses=False).in_collision
        assert truth.all()
        assert np.array_equal(checker.waypoint_collisions(Q), truth), backend
        assert np.array_equal(checker.check(Q, distances=False).in_collision, truth), backend
        assert checker.in_collision(Q), backend


def test_yes_no_equals_distance_flags_on_random_primitive_scenes(arm) -> None:
    """Seeded scenes of boxes, spheres, capsules and cylinders, random and axis-aligned q:
    the pair flags of the collision path equal ``distance <= 0``."""
    rng = np.random.default_rng(3)
    for _ in range(4):
        obs = []
        for k in range(4):
            pose = pose_from_position_quaternion(rng.uniform([-0.4, -0.4, 0.1], [0.4, 0.4, 1.2]))
            obs.append([Obstacle.box(f"b{k}", rng.uniform(0.02, 0.3, 3), pose),
                        Obstacle.sphere(f"s{k}", float(rng.uniform(0.05, 0.2)), pose),
                        Obstacle.cylinder(f"c{k}", float(rng.uniform(0.05, 0.2)),
                                          float(rng.uniform(0.05, 0.4)), pose),
                        Obstacle.capsule(f"p{k}", float(rng.uniform(0.05, 0.2)),
                                         float(rng.uniform(0.05, 0.4)), pose)][k])
        obs.append(Obstacle.box("centred", rng.uniform(0.05, 0.4, 3),
                                pose_from_position_quaternion([0, 0, rng.uniform(0.1, 1.2)])))
        checker = CollisionChecker(arm, Scene(tuple(obs)))
        Q = np.vstack([arm.random_configurations(20, rng), np.zeros((10, 7))])
        Q[20:, 0] = rng.uniform(-3.0, 3.0, 10)
        truth = checker.check(Q, witnesses=False)
        assert np.array_equal(checker.check(Q, distances=False).pair_collision,
                              truth.pair_collision)
        assert np.array_equal(checker.waypoint_collisions(Q), truth.in_collision)


# -- 3: fcl with a half-space and other obstacles must not kill the process ---------------

_FCL_HALFSPACE_CHILD = """
import json, sys
import numpy as np
from promplan.geometry.collision import CollisionChecker, check_trajectory
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene, pose_from_position_quaternion

arm = load_robot("arm7")
floor = Obstacle.halfspace("floor")
wall = Obstacle.halfspace("wall", pose_from_position_quaternion(
    [0.5, 0.0, 0.0], [0.7071068, 0.0, -0.7071068, 0.0]))
ball = Obstacle.sphere("ball", 0.1, pose_from_position_quaternion([0.4, 0.0, 0.6]))
box = Obstacle.box("box", [0.1, 0.1, 0.1], pose_from_position_quaternion([-0.4, 0.0, 0.6]))
Q = arm.random_configurations(40, np.random.default_rng(2))
out = {}
for name, obs in {"floor+ball": (floor, ball), "ball+floor": (ball, floor),
                  "ball+floor+box": (ball, floor, box), "floor+wall": (floor, wall),
                  "box+wall+ball+floor": (box, wall, ball, floor)}.items():
    scene = Scene(obs)
    fcl = CollisionChecker(arm, scene, backend="fcl")
    truth = CollisionChecker(arm, scene).check(Q, witnesses=False)
    out[name] = {"truth": truth.in_collision.tolist(),
                 "pairs_truth": truth.pair_collision.tolist(),
                 "waypoints": fcl.waypoint_collisions(Q).tolist(),
                 "pairs": fcl.check(Q, distances=False).pair_collision.tolist(),
                 "any": fcl.in_collision(Q)}
json.dump(out, sys.stdout)
"""


def test_fcl_halfspace_with_other_obstacles_does_not_crash() -> None:
    """python-fcl 0.7 segfaulted in DynamicAABBTreeCollisionManager.setup() with a
    half-space and any other obstacle; run in a child so a crash fails this test only."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.run([sys.executable, "-c", _FCL_HALFSPACE_CHILD], capture_output=True,
                          text=True, timeout=120, env=env, check=False)
    assert proc.returncode == 0, f"child exited with {proc.returncode}: {proc.stderr[-2000:]}"
    out = json.loads(proc.stdout)
    assert len(out) == 5
    for name, res in out.items():
        assert any(res["truth"]) and not all(res["truth"]), name  # a real mix
        assert res["waypoints"] == res["truth"], name
        assert res["pairs"] == res["pairs_truth"], name
        assert res["any"] == any(res["truth"]), name


# -- 4: fcl witness points of penetrating sphere pairs ---------------------------------

@pytest.mark.parametrize(("radius", "depth"), [(0.1, 0.02), (0.1, 0.06), (0.3, 0.02),
                                               (0.05, 0.08)])
def test_fcl_sphere_penetration_witnesses_are_exact(arm, radius: float, depth: float) -> None:
    """A sphere pressed into link4 perpendicular to its axis: the closed-form witnesses
    (fcl's were shifted along the normal by 0.02 to 0.04 m), on both backends."""
    q = np.zeros(7)
    q[1], q[3] = 1.0, -1.0
    a, b, rad = capsule_segments(arm, q)["link4"]
    mid = 0.5 * (a + b)
    axis = (b - a) / np.linalg.norm(b - a)
    perp = np.cross(axis, np.eye(3)[np.argmin(np.abs(axis))])
    perp /= np.linalg.norm(perp)
    centre = mid + perp * (rad + radius - depth)
    scene = Scene((Obstacle.sphere("s", radius, pose_from_position_quaternion(centre)),))
    n_true = -perp
    for backend in BACKENDS:
        rep = check_trajectory(arm, scene, q[None], backend=backend)
        assert rep.distance is not None and rep.point_robot is not None
        assert rep.point_other is not None and rep.normal is not None
        k = rep.pairs.index("link4", "s")
        assert rep.distance[0, k] == pytest.approx(-depth, abs=1e-9), backend
        np.testing.assert_allclose(rep.normal[0, k], n_true, atol=1e-9, err_msg=backend)
        np.testing.assert_allclose(rep.point_robot[0, k], mid - rad * n_true, atol=1e-9,
                                   err_msg=backend)
        np.testing.assert_allclose(rep.point_other[0, k], centre + radius * n_true,
                                   atol=1e-9, err_msg=backend)


def test_fcl_sphere_witnesses_lie_on_both_surfaces(arm) -> None:
    """Random spheres around random configurations: every penetrating sphere pair's
    witnesses satisfy ``p_other = p_robot - d n``, p_other on the sphere and p_robot on
    the robot capsule."""
    rng = np.random.default_rng(11)
    Q = arm.random_configurations(12, rng)
    n_pen = 0
    for q in Q:
        segs = capsule_segments(arm, q)
        a, b, _ = segs["link5"]
        centre = a + rng.uniform(0, 1) * (b - a) + rng.normal(size=3) * 0.05
        R = float(rng.uniform(0.04, 0.15))
        scene = Scene((Obstacle.sphere("s", R, pose_from_position_quaternion(centre)),))
        rep = check_trajectory(arm, scene, q[None], backend="fcl")
        assert rep.distance is not None and rep.point_robot is not None
        assert rep.point_other is not None and rep.normal is not None
        for k, (link, _) in enumerate(rep.pair_names):
            d = rep.distance[0, k]
            if d >= 0 or not np.all(np.isfinite(rep.normal[0, k])):
                continue
            n_pen += 1
            pr, po, n = rep.point_robot[0, k], rep.point_other[0, k], rep.normal[0, k]
            np.testing.assert_allclose(po, pr - d * n, atol=1e-12)
            assert np.linalg.norm(po - centre) == pytest.approx(R, abs=1e-9)
            sa, sb, srad = segs[link]
            off, _ = point_segment(pr, sa, sb)
            assert off == pytest.approx(srad, abs=1e-6), link
    assert n_pen >= 10


# -- 1: a robot geometry inside a closed non-convex mesh is in collision -----------------

_BALL_ARM = """
<mujoco model="ball_arm"><compiler angle="radian"/>
  <worldbody><body name="base">
    <geom name="base" type="capsule" fromto="0 0 0 0 0 0.1" size="0.05"/>
    <body name="l1" pos="0 0 0.1"><joint name="j1" axis="0 1 0" range="-1 1"/>
      <geom name="tip" type="sphere" pos="0.5 0 0" size="0.03" mass="1"/>
    </body></body></worldbody>
  <actuator><motor joint="j1" ctrlrange="-10 10"/></actuator>
</mujoco>"""

#: A thick washer (closed, non-convex): radii 0.02 to 0.25 m, 0.16 m high, centred 0.12 m
#: from the tip sphere (radius 0.03 m) at q = 0: the sphere is wholly inside the solid.
_WASHER_POSE = pose_from_position_quaternion([0.38, 0.0, 0.1])


@pytest.fixture(scope="module")
def ball_arm(tmp_path_factory: pytest.TempPathFactory) -> object:
    from promplan.geometry.robot import load_robot_from_file

    path = tmp_path_factory.mktemp("ball_arm") / "ball_arm.xml"
    path.write_text(_BALL_ARM)
    return load_robot_from_file(path)


def _washer() -> trimesh.Trimesh:
    return trimesh.creation.annulus(r_min=0.02, r_max=0.25, height=0.16)


@pytest.mark.parametrize("backend", BACKENDS)
def test_sphere_inside_a_closed_nonconvex_mesh_penetrates(ball_arm, backend: str) -> None:
    """Both backends said +0.05 m (the clearance to the surface) and free; the true
    depth through the nearest (planar) face is 0.11 m at q = 0 and 0.11 - 0.5 sin(q) for
    q > 0 (the sphere's centre 0.5 sin(q) below mid-height, nearest the bottom face); the
    convex hull and MuJoCo give the same at q = 0."""
    washer = _washer()
    scene = Scene((Obstacle.mesh("washer", washer.vertices, washer.faces, _WASHER_POSE),))
    q = np.array([[0.0], [0.05], [0.1]])
    checker = CollisionChecker(ball_arm, scene, backend=backend)
    rep = checker.check(q)
    assert rep.distance is not None and rep.normal is not None
    assert rep.point_robot is not None and rep.point_other is not None
    k = rep.pairs.index("tip", "washer")
    expected = -(0.11 - 0.5 * np.sin(q[:, 0]))
    np.testing.assert_allclose(rep.distance[:, k], expected, atol=1e-9)
    assert rep.in_collision.all() and rep.pair_collision[:, k].all()
    # the normal points the way out (down through the bottom face for q > 0) and the
    # witnesses satisfy p_other = p_robot - d n, p_other on the bottom face
    np.testing.assert_allclose(rep.normal[1:, k], [[0.0, 0.0, -1.0]] * 2, atol=1e-9)
    np.testing.assert_allclose(rep.point_other[:, k],
                               rep.point_robot[:, k] - rep.distance[:, k, None]
                               * rep.normal[:, k], atol=1e-12)
    np.testing.assert_allclose(rep.point_other[1:, k, 2], 0.1 - 0.08, atol=1e-9)
    for path, flags in _yes_no_paths(checker, q).items():
        assert flags.all(), path
    assert np.array_equal(checker.check(q, distances=False).pair_collision,
                          rep.pair_collision)
    # the gradient pushes out: d/dq of -(0.11 - 0.5 sin q) is 0.5 cos q
    jac = checker.distance_jacobians(q[1:], select="all")
    np.testing.assert_allclose(jac.jacobian[:, k, 0], 0.5 * np.cos(q[1:, 0]), atol=1e-9)
    hull = Scene((Obstacle.mesh("washer", washer.vertices, washer.faces, _WASHER_POSE,
                                convex=True),))
    d_hull = check_trajectory(ball_arm, hull, q[:1], backend=backend).distance
    assert d_hull is not None
    assert rep.distance[0, k] == pytest.approx(d_hull[0, 0], abs=2e-3)


def test_open_mesh_stays_a_surface(ball_arm, tmp_path) -> None:
    """A mesh with a hole has no inside: the sphere in the (open) washer keeps its
    positive clearance; the closed washer read from an STL file (vertices repeated per
    face) is a solid."""
    washer = _washer()
    open_faces = washer.faces[1:]
    scene = Scene((Obstacle.mesh("washer", washer.vertices, open_faces, _WASHER_POSE),))
    q = np.zeros((1, 1))
    for backend in BACKENDS:
        rep = check_trajectory(ball_arm, scene, q, backend=backend)
        assert rep.distance is not None
        assert rep.distance[0, 0] == pytest.approx(0.05, abs=2e-3)
        assert not rep.in_collision[0]
    path = tmp_path / "washer.stl"
    washer.export(path)
    solid = Scene((Obstacle.mesh_file("washer", path, _WASHER_POSE),))
    assert len(solid.obstacle("washer").vertices) == 3 * len(washer.faces)
    rep = check_trajectory(ball_arm, solid, q)
    assert rep.distance is not None
    assert rep.distance[0, 0] == pytest.approx(-0.11, abs=1e-6)  # float32 STL vertices


@pytest.mark.parametrize("backend", BACKENDS)
def test_arm_through_a_closed_ring_all_paths_agree(arm, backend: str) -> None:
    """arm7 moving in and out of a thick closed ring (inside, crossing and outside
    states): every yes/no path equals the distance path, and contained links have
    negative distances with witnesses p_other = p_robot - d n."""
    ring = trimesh.creation.annulus(r_min=0.05, r_max=0.6, height=0.6)
    scene = Scene((Obstacle.mesh("ring", ring.vertices, ring.faces,
                                 pose_from_position_quaternion([-0.3, 0.0, 1.31])),))
    Q = np.zeros((25, 7))
    Q[:, 1] = np.linspace(-1.2, 1.2, 25)
    checker = CollisionChecker(arm, scene, backend=backend)
    rep = checker.check(Q)
    assert rep.distance is not None and rep.normal is not None
    assert rep.point_robot is not None and rep.point_other is not None
    assert rep.in_collision.any() and not rep.in_collision.all()
    interiors = checker.backend.interiors
    assert interiors is not None
    contained = interiors.contained(Q)
    assert contained.any()
    cols = interiors.columns
    assert np.all(rep.distance[:, cols][contained] < 0)
    finite = np.all(np.isfinite(rep.normal), axis=-1)
    assert finite.all()  # (fcl had NaN normals for mesh contacts before QA5b)
    np.testing.assert_allclose(rep.point_other[finite], (rep.point_robot - rep.distance[
        ..., None] * rep.normal)[finite], atol=1e-6)
    assert np.array_equal(checker.waypoint_collisions(Q), rep.in_collision)
    assert np.array_equal(checker.check(Q, distances=False).pair_collision,
                          rep.pair_collision)
    assert checker.in_collision(Q[rep.in_collision][:1])
    assert not checker.in_collision(Q[~rep.in_collision])


def test_conservative_advancement_sees_the_inside(ball_arm) -> None:
    """A segment resting inside the washer is a contact for the swept checks too."""
    from promplan.geometry.collision import SweptResolution

    washer = _washer()
    scene = Scene((Obstacle.mesh("washer", washer.vertices, washer.faces, _WASHER_POSE),))
    Q = np.array([[0.05], [0.06]])
    for res in (SweptResolution(contact_tolerance=1e-3), SweptResolution(max_joint_step=1e-3)):
        sw = check_trajectory(ball_arm, scene, Q, distances=False, swept_resolution=res).swept
        assert sw is not None and sw.collision[0]


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3))
def test_winding_number_of_a_box(point: list[float]) -> None:
    """+-1 inside a closed box mesh, 0 outside (away from the surface)."""
    from promplan.geometry.collision.containment import winding_numbers

    box = trimesh.creation.box([0.4, 0.2, 0.3])
    p = np.asarray(point)
    margin = np.abs(p) - np.array([0.2, 0.1, 0.15])
    if np.abs(margin).min() < 1e-6:
        return
    w = winding_numbers(np.asarray(box.triangles), p[None])[0]
    assert abs(w) == pytest.approx(1.0 if np.all(margin < 0) else 0.0, abs=1e-9)


def test_closed_box_mesh_against_its_hull(arm) -> None:
    """A box given as a non-convex mesh vs the same box as its hull (exact depth), 150
    random arm7 configurations: the same collision flags everywhere, the same separated
    distances, and a wholly-inside link's depth never below the true one (leaving through
    the nearest face is a way out: an upper bound in a convex solid), often equal."""
    box = trimesh.creation.box([0.8, 0.8, 0.5])
    pose = pose_from_position_quaternion([0.3, 0.0, 0.9])
    Q = arm.random_configurations(150, np.random.default_rng(0))
    mesh = CollisionChecker(arm, Scene((Obstacle.mesh("b", box.vertices, box.faces, pose),)))
    hull = CollisionChecker(arm, Scene((Obstacle.mesh("b", box.vertices, box.faces, pose,
                                                      convex=True),)))
    d_mesh = mesh.check(Q, witnesses=False).distance
    d_hull = hull.check(Q, witnesses=False).distance
    assert d_mesh is not None and d_hull is not None
    assert np.array_equal(d_mesh <= 0, d_hull <= 0)
    apart = d_hull > 0
    np.testing.assert_allclose(d_mesh[apart], d_hull[apart], atol=1e-12)
    interiors = mesh.backend.interiors
    assert interiors is not None
    inside = np.zeros(d_mesh.shape, dtype=bool)
    inside[:, interiors.columns] = interiors.contained(Q)
    wholly = inside & (d_mesh < 0) & (mesh.backend._distances(Q, witnesses=False).distance > 0)
    assert wholly.sum() >= 20
    assert np.all(d_mesh[wholly] <= d_hull[wholly] + 1e-9)
    assert np.sum(np.abs(d_mesh[wholly] - d_hull[wholly]) < 1e-9) >= wholly.sum() // 2
    assert np.array_equal(mesh.waypoint_collisions(Q), hull.waypoint_collisions(Q))
