"""Regression tests of the QA5b collision findings, against independent references
(closed-form distances to a box, coal, dense sampling)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from promplan.geometry.collision import (
    CollisionChecker,
    check_trajectory,
    trajectory_in_collision,
)
from promplan.geometry.collision.jacobians import point_distance_gradients
from promplan.geometry.collision.results import DistanceArrays
from promplan.geometry.robot import load_robot, load_robot_from_file
from promplan.geometry.scene import Obstacle, Scene, pose_from_position_quaternion

from .collision_helpers import capsule_segments, point_segment, segment_box

#: The probe's chain: (body, joint, type, axis, range).
_PROBE_JOINTS = (("bx", "x", "slide", "1 0 0", "-3 3"), ("by", "y", "slide", "0 1 0", "-3 3"),
                 ("bz", "z", "slide", "0 0 1", "-3 3"),
                 ("r1", "a", "hinge", "0 0 1", "-3.1 3.1"),
                 ("r2", "b", "hinge", "0 1 0", "-3.1 3.1"),
                 ("tool", "c", "hinge", "1 0 0", "-3.1 3.1"))
_PROBE = ("""<mujoco model="probe"><compiler angle="radian"/>
<worldbody><body name="base">
""" + "\n".join(
    f' <body name="{body}"><joint name="{joint}" type="{kind}" axis="{axis}" range="{rng}"/>'
    '\n  <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>'
    for body, joint, kind, axis, rng in _PROBE_JOINTS) + """
  <geom name="probe" GEOM/><site name="ee"/>
 </body></body></body></body></body></body>
</body></worldbody></mujoco>""")

HALF = np.array([0.3, 0.25, 0.2])  # the mesh box's half extents [m]
BOX_POSE = pose_from_position_quaternion([1.0, 2.0, 0.5], [0.9, 0.1, 0.2, 0.3])


def _probe(tmp_path: Path, geom: str) -> object:
    """A 6-DoF probe (x, y, z slides, then three hinges) carrying one geometry."""
    path = tmp_path / "probe.xml"
    path.write_text(_PROBE.replace("GEOM", geom))
    return load_robot_from_file(path)


def _box_mesh_scene() -> Scene:
    box = trimesh.creation.box(extents=2 * HALF)  # closed, non-convex model (a BVH)
    return Scene((Obstacle.mesh("m", box.vertices, box.faces, BOX_POSE),))


def _surface_point(local: np.ndarray) -> np.ndarray:
    """Closest point of the box's SURFACE to ``local`` (box frame), inside or out."""
    out = np.clip(local, -HALF, HALF)
    if np.all(np.abs(local) < HALF):  # inside: project onto the nearest face
        i = int(np.argmin(HALF - np.abs(local)))
        out[i] = np.sign(local[i]) * HALF[i]
    return out


@pytest.fixture(scope="module")
def arm() -> object:
    return load_robot("arm7")


# -- 1: fcl, a robot sphere against a non-convex mesh ------------------------------------

@pytest.fixture(scope="module")
def sphere_probe(tmp_path_factory: pytest.TempPathFactory) -> object:
    return _probe(tmp_path_factory.mktemp("probe"), 'type="sphere" size="0.1"')


def _sphere_centres(n: int, seed: int) -> np.ndarray:
    """World centres whose r = 0.1 sphere is apart from the box or crosses its surface
    (not wholly inside: that is the containment's case)."""
    rng = np.random.default_rng(seed)
    local = rng.uniform(-(HALF + 0.2), HALF + 0.2, size=(4 * n, 3))
    inside_depth = np.min(HALF - np.abs(local), axis=1)
    local = local[inside_depth < 0.08][:n]
    return local @ BOX_POSE[:3, :3].T + BOX_POSE[:3, 3]


@pytest.mark.parametrize("backend", ["coal", "fcl"])
def test_sphere_against_a_mesh_is_the_exact_distance(sphere_probe, backend: str) -> None:
    """python-fcl 0.7's sphere-vs-BVH distance gave 8e-323 in penetration (free, while
    the yes/no path said collision) and nearest points in local frames when apart (2.7 m
    off, NaN normal, zero Jacobian); coal's penetration depth was up to 4e-4 m off.
    Both backends now give the closed-form distance ``|c - surface| - r``, its
    witnesses and normal, and the yes/no paths agree."""
    scene = _box_mesh_scene()
    centres = _sphere_centres(60, seed=5)
    Q = np.zeros((len(centres), 6))
    Q[:, :3] = centres
    Q[:, 3:] = np.random.default_rng(1).uniform(-3, 3, size=(len(Q), 3))  # the hinges
    checker = CollisionChecker(sphere_probe, scene, backend=backend)
    rep = checker.check(Q)
    R, t = BOX_POSE[:3, :3], BOX_POSE[:3, 3]
    surface = np.array([R @ _surface_point(R.T @ (c - t)) + t for c in centres])
    gap = np.linalg.norm(centres - surface, axis=1)
    normal = (centres - surface) / gap[:, None]
    truth = gap - 0.1
    crossing = truth < 0
    assert crossing.sum() > 10 and (~crossing).sum() > 10
    np.testing.assert_allclose(rep.distance[:, 0], truth, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rep.normal[:, 0], normal, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rep.point_other[:, 0], surface, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rep.point_robot[:, 0], centres - 0.1 * normal, rtol=0,
                               atol=1e-12)
    # the yes/no paths equal distance <= 0
    assert np.array_equal(rep.in_collision, crossing)
    assert np.array_equal(checker.waypoint_collisions(Q), crossing)
    assert np.array_equal(checker.check(Q, distances=False).in_collision, crossing)
    assert [checker.in_collision(q[None]) for q in Q] == crossing.tolist()
    # d distance / d(x, y, z) is the normal (the slides translate the sphere)
    jac = checker.distance_jacobians(Q).jacobian[:, 0]
    np.testing.assert_allclose(jac[:, :3], normal, rtol=0, atol=1e-9)
    np.testing.assert_allclose(jac[:, 3:], 0.0, atol=1e-12)  # hinges turn it in place


def test_fcl_sphere_centred_on_a_mesh_vertex_is_a_penetration(sphere_probe) -> None:
    """A centre exactly on a vertex (python-fcl 0.7's point query returns 6e-323 there):
    a penetration of depth r with a finite normal, as on coal."""
    scene = _box_mesh_scene()
    q = np.zeros((1, 6))
    q[0, :3] = BOX_POSE[:3, :3] @ HALF + BOX_POSE[:3, 3]
    for backend in ("coal", "fcl"):
        rep = check_trajectory(sphere_probe, scene, q, backend=backend)
        assert rep.distance[0, 0] == pytest.approx(-0.1, abs=1e-3), backend
        assert rep.in_collision[0] and trajectory_in_collision(sphere_probe, scene, q,
                                                               backend=backend)
        assert np.all(np.isfinite(rep.normal)), backend


# -- 1b: fcl, arm7 capsules penetrating a non-convex mesh --------------------------------

def test_fcl_capsules_penetrating_a_mesh_have_normals_and_gradients(arm) -> None:
    """127 of 150 penetrating entries had a NaN normal and an all-zero Jacobian row
    (python-fcl's signed-distance EPA returns two equal witness points against a BVH).
    Now every penetrating entry has a unit normal, consistent witnesses, coal's distance,
    and (links crossing the surface) a Jacobian equal to central differences."""
    box = trimesh.creation.box(extents=[0.6, 0.5, 0.4])
    scene = Scene((Obstacle.mesh("m", box.vertices, box.faces, pose_from_position_quaternion(
        [0.5, 0.1, 0.5], [0.9, 0.1, 0.2, 0.3])),))
    Q = arm.random_configurations(40, np.random.default_rng(1))
    checker = CollisionChecker(arm, scene, backend="fcl")
    rep = checker.check(Q)
    pen = rep.distance < 0
    assert pen.sum() > 20
    normal = rep.normal[pen]
    assert np.all(np.isfinite(normal))
    np.testing.assert_allclose(np.linalg.norm(normal, axis=-1), 1.0, atol=1e-9)
    np.testing.assert_allclose(rep.point_other[pen], rep.point_robot[pen]
                               - rep.distance[pen][:, None] * normal, atol=1e-12)
    coal = check_trajectory(arm, scene, Q, witnesses=False)
    np.testing.assert_allclose(rep.distance[pen], coal.distance[pen], rtol=0, atol=1e-9)
    jac = checker.distance_jacobians(Q, select="all").jacobian
    assert not np.any(np.all(jac[pen] == 0.0, axis=-1))


@pytest.mark.parametrize("backend", ["coal", "fcl"])
def test_penetration_jacobians_in_a_closed_mesh_match_central_differences(
        arm, backend: str) -> None:
    """Links crossing a closed box mesh and links wholly inside it (the containment's
    depth -(g + w_u)): the Jacobian equals central differences of the distance. The
    contained links' witness point was p_s + d u, off the link by up to 0.08 m, and
    their Jacobians up to 0.06 off; it is now the link's deepest point (its support
    point along -u), on the capsule's surface."""
    box = trimesh.creation.box(extents=[0.6, 0.5, 0.4])
    scene = Scene((Obstacle.mesh("m", box.vertices, box.faces, pose_from_position_quaternion(
        [0.5, 0.1, 0.5], [0.9, 0.1, 0.2, 0.3])),))
    Q = arm.random_configurations(40, np.random.default_rng(1))
    checker = CollisionChecker(arm, scene, backend=backend)
    rep = checker.check(Q)
    jac = checker.distance_jacobians(Q, select="all").jacobian
    pen = rep.distance < 0
    interiors = checker.backend.interiors
    assert interiors is not None
    contained = np.zeros_like(pen)
    contained[:, interiors.columns] = interiors.contained(Q)
    assert (pen & contained).sum() >= 10 and (pen & ~contained).sum() >= 10
    rng = np.random.default_rng(0)
    h = 1e-5
    for i, k in zip(*np.nonzero(pen), strict=True):
        a, b, r = capsule_segments(arm, Q[i])[rep.pair_names[k][0]]
        assert point_segment(rep.point_robot[i, k], a, b)[0] == pytest.approx(r, abs=1e-6)
        v = rng.normal(size=7)
        v /= np.linalg.norm(v)
        ends = checker.check(np.array([Q[i] + h * v, Q[i] - h * v]), witnesses=False)
        slope = (ends.distance[0, k] - ends.distance[1, k]) / (2 * h)
        assert jac[i, k] @ v == pytest.approx(slope, abs=1e-6), (i, k, contained[i, k])


def test_an_undefined_normal_gives_a_nan_gradient_not_zero(arm) -> None:
    """A NaN normal (fcl: an exactly touching pair without a contact point) was turned
    into a zero gradient by nan_to_num; it is now a NaN row, the others unchanged."""
    q = np.zeros((1, 7))
    rep = check_trajectory(arm, Scene((Obstacle.sphere("s", 0.1, pose_from_position_quaternion(
        [0.4, 0.0, 0.6])),)), q)
    cols = np.arange(len(rep.pairs))[None, :]
    normal = np.array(rep.normal)
    normal[0, 2] = np.nan
    arrays = DistanceArrays(rep.distance, rep.point_robot, rep.point_other, normal)
    grad = point_distance_gradients(arm, q, rep.pairs, arrays, cols)
    good = point_distance_gradients(arm, q, rep.pairs, DistanceArrays(
        rep.distance, rep.point_robot, rep.point_other, rep.normal), cols)
    moved = np.flatnonzero(np.any(good[0] != 0.0, axis=-1))
    assert 2 in moved  # (link3's gradient is not trivially zero)
    assert np.all(np.isnan(grad[0, 2, good[0, 2] != 0.0]))
    keep = np.arange(len(rep.pairs)) != 2
    assert np.array_equal(grad[0, keep], good[0, keep])


# -- 10: closest_pair of a report without pairs -----------------------------------------

@pytest.mark.parametrize("backend", ["coal", "fcl"])
def test_closest_pair_without_pairs_is_a_promplan_error(arm, backend: str) -> None:
    """It raised numpy's ``argmin of an empty sequence`` ValueError."""
    from promplan.errors import InvalidInputError

    rep = check_trajectory(arm, Scene(), np.zeros((3, 7)), backend=backend)
    assert len(rep.pairs) == 0
    assert np.all(rep.min_distance == np.inf)
    with pytest.raises(InvalidInputError, match="no pairs") as err:
        _ = rep.closest_pair
    assert err.value.argument == "pairs"


# -- 6: select="per_geometry" with self pairs --------------------------------------------

def test_per_geometry_is_each_moving_geometrys_closest_pair_with_self_pairs() -> None:
    """Grouped by ``pairs.first`` only, 12 moving bimanual14 geometries got a wrong pair
    (their closest self pair had them second) and the fixed torso / link0s got entries.
    Reference: the minimum over every pair naming the geometry, from the distances."""
    bim = load_robot("bimanual14")
    scene = Scene((Obstacle.sphere("s", 0.1, pose_from_position_quaternion([0.5, 0.2, 2.5])),))
    checker = CollisionChecker(bim, scene, self_collision=True)
    Q = bim.random_configurations(20, np.random.default_rng(0))
    checker.check(Q, witnesses=False)
    every = checker.distance_jacobians(Q, select="all")
    checker.check(Q, witnesses=False)  # (the same preceding query: bitwise entries)
    per = checker.distance_jacobians(Q, select="per_geometry")
    names = [o.name for o in bim.collision_model.geometryObjects]
    fixed = set(bim.base_links) | {o.name for o in bim.collision_model.geometryObjects
                                   if int(o.parentJoint) == 0}
    owners = [names[int(g)] for g in checker.pairs.per_geometry]
    assert fixed and not set(owners) & fixed
    assert set(owners) == {n for n in names if n not in fixed}
    assert per.distance.shape == (20, len(owners))
    for c, name in enumerate(owners):
        member = [k for k, pair in enumerate(checker.pairs.names) if name in pair]
        truth = every.distance[:, member].min(axis=1)
        assert np.array_equal(per.distance[:, c], truth), name
        chosen = per.pair_index[:, c]
        assert all(name in checker.pairs.names[k] for k in chosen), name
        np.testing.assert_array_equal(per.jacobian[:, c], every.jacobian[np.arange(20), chosen])


# -- 2: swept checks with an unlimited (or overrun) prismatic joint -----------------------

_TELESCOPE = """<mujoco model="tele"><compiler angle="radian" autolimits="true"/>
<worldbody><body name="base">
 <body name="turn"><joint name="yaw" type="hinge" axis="0 0 1" range="-3 3"/>
  <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
  <body name="ext"><joint name="reach" type="slide" axis="1 0 0" LIMIT/>
   <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
   <geom name="tip" type="sphere" size="0.05"/><site name="ee"/>
  </body></body></body></worldbody></mujoco>"""


@pytest.mark.parametrize(("limit", "reach"), [("", 2.0), ('range="-1 1"', 3.0)])
def test_swept_checks_do_not_tunnel_with_an_unlimited_or_overrun_slide(
        tmp_path: Path, limit: str, reach: float) -> None:
    """A hinge carrying a slide at ``reach`` swings the r = 0.05 tip through a 4 mm wall
    at x = reach. The bound took an unlimited slide's travel as 0 (and a limited one's
    as its limit, below ``reach``): the Cartesian check took 2 sub-steps for a 1.56 m
    swing and missed the wall, and conservative advancement stopped after 1 step."""
    from promplan.geometry.collision import SweptResolution
    from promplan.geometry.collision.swept import motion_bounds, segment_levers

    path = tmp_path / "tele.xml"
    path.write_text(_TELESCOPE.replace("LIMIT", limit))
    robot = load_robot_from_file(path)
    wall = Scene((Obstacle.box("wall", [0.5, 0.002, 0.5],
                               pose_from_position_quaternion([reach, 0.0, 0.0])),))
    Q = np.array([[-0.3, reach], [0.5, reach]])
    dense = check_trajectory(robot, wall, Q, distances=False,
                             swept_resolution=SweptResolution(max_joint_step=1e-4))
    assert dense.swept is not None and dense.swept.collision[0]  # the reference
    assert not check_trajectory(robot, wall, Q).in_collision.any()  # waypoints are free
    for res in (SweptResolution(max_cartesian_step=0.05),
                SweptResolution(contact_tolerance=1e-4)):
        for backend in ("coal", "fcl"):
            rep = check_trajectory(robot, wall, Q, backend=backend, swept_resolution=res)
            assert rep.swept is not None and rep.swept.collision[0], (res, backend)
            assert trajectory_in_collision(robot, wall, Q, backend=backend,
                                           swept_resolution=res), (res, backend)
    # the bound holds on random segments: the path of the tip's surface points (dense FK)
    import pinocchio as pin

    rng = np.random.default_rng(2)
    bound = motion_bounds(robot)
    data = robot.model.createData()
    gdata = pin.GeometryData(robot.collision_model)
    surface = rng.normal(size=(20, 3))
    surface *= 0.05 / np.linalg.norm(surface, axis=1, keepdims=True)
    for _ in range(10):
        seg = np.column_stack([rng.uniform(-3, 3, 2), rng.uniform(-4, 4, 2)])
        pts = []
        for s in np.linspace(0, 1, 400):
            pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata,
                                         seg[0] + s * (seg[1] - seg[0]))
            M = gdata.oMg[0]
            pts.append(surface @ M.rotation.T + M.translation)
        length = np.linalg.norm(np.diff(np.array(pts), axis=0), axis=-1).sum(axis=0).max()
        B = segment_levers(bound, seg)[0, 0] @ np.abs(seg[1] - seg[0])
        assert length <= B * (1 + 1e-9)


def test_motion_bound_matrix_needs_configurations_for_an_unlimited_slide(
        tmp_path: Path) -> None:
    """Without configurations there is no finite bound: a ModelError naming the joint
    (it was silently 0 travel); with them, the bound covers their extension."""
    from promplan.errors import ModelError
    from promplan.geometry.collision import motion_bound_matrix

    path = tmp_path / "tele.xml"
    path.write_text(_TELESCOPE.replace("LIMIT", ""))
    robot = load_robot_from_file(path)
    with pytest.raises(ModelError, match="'reach'"):
        motion_bound_matrix(robot)
    R = motion_bound_matrix(robot, [[0.0, -2.5], [1.0, 1.0]])
    assert R[0, 1] == 1.0
    at_zero = motion_bound_matrix(robot, np.zeros((1, 2)))
    assert R[0, 0] - at_zero[0, 0] == pytest.approx(2.5)  # + the largest |q_reach|


# -- 7: coal's GJK tolerance: a distance does not depend on the query before it ----------

_TORUS = trimesh.creation.torus(major_radius=0.25, minor_radius=0.06)

@pytest.mark.parametrize("obstacle", [
    Obstacle.box("o", [0.4, 0.3, 0.02], pose_from_position_quaternion(
        [0.6, 0.0, 0.3], [0.95, 0.1, 0.2, 0.0])),
    Obstacle.mesh("o", _TORUS.vertices, _TORUS.faces,
                  pose_from_position_quaternion([0.4, 0.1, 0.6], [0.9, 0.1, 0.2, 0.3]),
                  convex=True),
])
def test_coal_distance_is_the_same_after_a_nearby_query(arm, obstacle: Obstacle) -> None:
    """With coal's default gjk_tolerance 1e-6, the distance at q after a query 1e-6 rad
    away (GJK's warm start) differed from a cold query by up to 6.6e-7 m (arm7 vs a
    box); now to round-off. Separated capsule-box distances also equal the closed form."""
    scene = Scene((obstacle,))
    warm = CollisionChecker(arm, scene)
    rng = np.random.default_rng(0)
    for q in arm.random_configurations(40, rng):
        cold = CollisionChecker(arm, scene).check(q, witnesses=False).distance[0]
        for j in range(7):
            e = np.zeros(7)
            e[j] = 1e-6
            warm.check(q + e, witnesses=False)
            again = warm.check(q, witnesses=False).distance[0]
            np.testing.assert_allclose(again, cold, rtol=0, atol=1e-13)
        if obstacle.shape == "box":
            segs = capsule_segments(arm, q)
            for k, (link, _) in enumerate(warm.pairs.names):
                a, b, r = segs[link]
                truth = segment_box(a, b, obstacle.pose, np.asarray(obstacle.half_extents)) - r
                if truth > 1e-3:
                    assert cold[k] == pytest.approx(truth, abs=1e-9)
