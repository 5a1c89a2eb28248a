"""Scene obstacles in the MuJoCo model: every shape, its pose, distances and contacts."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from promplan.errors import InvalidInputError, SceneError
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene
from promplan.geometry.validation import build_simulation_model, validate_trajectory
from promplan.geometry.validation.scene_model import OBSTACLE_PREFIX

# With q = 0 the arm stands straight up the world z axis; link4's capsule is the
# segment z in [0.74, 0.94] on the z axis with radius 0.05.
Q_UP = np.zeros((2, 7))
LINK4_Z = 0.84
LINK4_R = 0.05


@pytest.fixture(scope="module")
def arm() -> object:
    return load_robot("arm7")


def pose(p: list[float], R: np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    if R is not None:
        T[:3, :3] = R
    return T


ROT_X90 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # local z -> world -y
# Half-space whose solid is x >= 0.3: local z (outward normal) -> world -x.
FACE_MINUS_X = np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])


def cube_mesh(lo: list[float], hi: list[float]) -> tuple[np.ndarray, np.ndarray]:
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return corners, faces


def obstacle_at(shape: str, gap: float) -> Obstacle:
    """An obstacle whose surface nearest to link4's axis is the plane x = gap + 0.05."""
    x = gap + LINK4_R  # surface position
    if shape == "box":
        return Obstacle.box("ob", [0.1, 0.1, 0.05], pose([x + 0.1, 0.0, LINK4_Z]))
    if shape == "sphere":
        return Obstacle.sphere("ob", 0.1, pose([x + 0.1, 0.0, LINK4_Z]))
    if shape == "capsule":
        return Obstacle.capsule("ob", 0.05, 0.1, pose([x + 0.05, 0.0, LINK4_Z]))
    if shape == "cylinder":  # lying along world y: tests the pose rotation
        return Obstacle.cylinder("ob", 0.05, 0.4, pose([x + 0.05, 0.0, LINK4_Z], ROT_X90))
    if shape == "halfspace":
        return Obstacle.halfspace("ob", pose([x, 0.0, 0.0], FACE_MINUS_X))
    if shape == "mesh":
        V, F = cube_mesh([-0.1, -0.1, -0.05], [0.1, 0.1, 0.05])
        return Obstacle.mesh("ob", V, F, pose([x + 0.1, 0.0, LINK4_Z]))
    raise AssertionError(shape)


SHAPES = ("box", "sphere", "capsule", "cylinder", "halfspace", "mesh")


@pytest.mark.parametrize("shape", SHAPES)
def test_clearance_of_each_shape_matches_geometry(arm, shape) -> None:
    gap = 0.25
    report = validate_trajectory(arm, Scene((obstacle_at(shape, gap),)), Q_UP, 0.05,
                                 keep_trace=False, clearance_threshold=0.3)
    assert report.success, report.reasons
    c = {(c.link, c.obstacle): c for c in report.clearances}[("link4", "ob")]
    assert c.min_distance == pytest.approx(gap, abs=1e-4)
    assert c.near_miss
    assert report.notes == ()


@pytest.mark.parametrize("shape", SHAPES)
def test_penetration_of_each_shape_is_a_contact(arm, shape) -> None:
    depth = 0.01
    report = validate_trajectory(arm, Scene((obstacle_at(shape, -depth),)), Q_UP, 0.05,
                                 keep_trace=False)
    assert not report.success
    assert ("link4", "ob") in report.contact_pairs
    contact = {(c.link, c.other): c for c in report.contacts}[("link4", "ob")]
    # Deepest at the start, before the contact force pushes the arm out.
    assert contact.max_penetration == pytest.approx(depth, abs=1e-3)
    assert contact.first_time == 0.0


def test_scene_geoms_types_sizes_and_collision_bits(arm) -> None:
    scene = Scene(tuple(dataclasses.replace(obstacle_at(s, 0.25), name=s) for s in SHAPES))
    sim = build_simulation_model(arm, scene)
    m = sim.model
    assert sim.obstacle_names == SHAPES
    expected = {"box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
                "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
                "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
                "halfspace": mujoco.mjtGeom.mjGEOM_PLANE, "mesh": mujoco.mjtGeom.mjGEOM_MESH}
    for name, kind in expected.items():
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, OBSTACLE_PREFIX + name)
        assert g >= 0 and m.geom_type[g] == kind
        assert m.geom_bodyid[g] == 0
        assert sim.geom_obstacle[g] == SHAPES.index(name) and sim.geom_link[g] == -1
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, OBSTACLE_PREFIX + "capsule")
    assert np.allclose(m.geom_size[g][:2], [0.05, 0.05])  # radius, half length
    # Links 1..7 (link0 is welded to the world) against every obstacle.
    assert len(sim.distance_pairs) == 7 * len(SHAPES)
    assert sim.link_names == tuple(f"link{i}" for i in range(8))
    assert m.opt.timestep == 0.001 and m.nu == 7


def test_non_convex_mesh_is_noted(arm) -> None:
    # An L-shaped prism (non-convex) far from the arm.
    outline = np.array([[0, 0], [0.2, 0], [0.2, 0.05], [0.05, 0.05], [0.05, 0.2], [0, 0.2]])
    V = np.vstack([np.c_[outline, np.zeros(6)], np.c_[outline, np.full(6, 0.1)]])
    F = np.array([[0, 2, 1], [0, 3, 2], [0, 5, 3], [3, 5, 4],
                  [6, 7, 8], [6, 8, 9], [6, 9, 11], [9, 10, 11],
                  [0, 1, 7], [0, 7, 6], [1, 2, 8], [1, 8, 7], [2, 3, 9], [2, 9, 8],
                  [3, 4, 10], [3, 10, 9], [4, 5, 11], [4, 11, 10], [5, 0, 6], [5, 6, 11]])
    scene = Scene((Obstacle.mesh("ell", V, F, pose([1.0, 1.0, 0.0])),
                   Obstacle.mesh("cube", *cube_mesh([0, 0, 0], [0.1, 0.1, 0.1]),
                                 pose([-1.0, 1.0, 0.0]))))
    report = validate_trajectory(arm, scene, Q_UP, 0.02, keep_trace=False)
    assert report.success
    assert len(report.notes) == 1 and "'ell'" in report.notes[0]


def test_robot_world_geoms_count_as_obstacles(arm, tmp_path) -> None:
    """A floor written in the robot's own MJCF is an obstacle named after its geom."""
    text = arm.mjcf_path.read_text().replace(
        "<worldbody>", '<worldbody>\n    <geom name="mjcf_floor" type="plane" size="0 0 1" '
        'pos="0 0 0.5"/>', 1)
    path = tmp_path / "arm_floor.xml"
    path.write_text(text)
    robot = dataclasses.replace(arm, mjcf_path=path)
    scene = Scene((Obstacle.sphere("ball", 0.05, pose([1.0, 0.0, 1.0])),))
    sim = build_simulation_model(robot, scene)
    assert sim.obstacle_names == ("ball", "mjcf_floor")
    report = validate_trajectory(robot, scene, Q_UP, 0.02, keep_trace=False)
    assert ("link1", "mjcf_floor") in report.contact_pairs  # link1 spans z 0.16..0.34


def test_duplicate_obstacle_names_are_rejected(arm) -> None:
    class Loose:  # a scene-like object that skipped Scene's own validation
        obstacles = (obstacle_at("sphere", 0.2), obstacle_at("box", 0.2))

    with pytest.raises(InvalidInputError, match="Loose") as err:
        build_simulation_model(arm, Loose())  # only a Scene (or None) is a scene
    assert err.value.argument == "scene"
    twins = Scene((obstacle_at("sphere", 0.2),)).to_dict(inline_meshes=True)
    twins["obstacles"] = twins["obstacles"] * 2
    with pytest.raises(SceneError, match="duplicate obstacle name"):
        validate_trajectory(arm, twins, Q_UP, 0.05)


def test_flat_mesh_is_a_scene_error(arm) -> None:
    flat = Obstacle.mesh("sheet", [[0, 0, 0], [0.2, 0, 0], [0, 0.2, 0], [0.2, 0.2, 0]],
                         [[0, 1, 2], [1, 3, 2]], pose([0.5, 0.0, 0.5]))
    with pytest.raises(SceneError, match="flat") as err:
        validate_trajectory(arm, Scene((flat,)), Q_UP, 0.05)
    assert err.value.field == "scene.obstacles[0].vertices"


def test_bimanual_robot_holds_still_among_obstacles() -> None:
    robot = load_robot("bimanual14")
    scene = Scene((Obstacle.halfspace("floor"),
                   Obstacle.box("table", [0.3, 0.5, 0.02], pose([0.8, 0.0, 0.6]))))
    report = validate_trajectory(robot, scene, np.zeros((2, 14)), 0.1)
    assert report.success, report.reasons
    assert report.tracking.worst < 1e-6
    # 14 moving links (torso and both link0 are welded to the world) x 2 obstacles.
    assert len(report.clearances) == 28
    assert {c.obstacle for c in report.clearances} == {"floor", "table"}


def test_missing_adjacent_excludes_are_added(tmp_path) -> None:
    """A user MJCF without <contact><exclude> gets the robot's adjacent pairs excluded."""
    import re

    robot = load_robot("bimanual14")
    text = re.sub(r"<contact>.*?</contact>", "", robot.mjcf_path.read_text(), flags=re.S)
    path = tmp_path / "no_excludes.xml"
    path.write_text(text)
    bare = dataclasses.replace(robot, mjcf_path=path)
    m = build_simulation_model(bare, None).model
    excluded = {frozenset((mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, s >> 16),
                           mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, s & 0xFFFF)))
                for s in m.exclude_signature}
    wanted = {frozenset(p) for p in robot.adjacent_pairs}
    assert excluded == wanted
    report = validate_trajectory(bare, None, np.zeros((2, 14)), 0.05, keep_trace=False)
    assert report.self_contacts == ()


def test_position_servo_gains_scale_with_the_joint_inertia(arm) -> None:
    """kp = M_jj w^2, kv = 2 zeta w M_jj with M from Pinocchio's CRBA at q0."""
    import pinocchio as pin

    q0 = np.array([0.3, -0.4, 0.2, -1.2, 0.1, 0.8, 0.0])
    sim = build_simulation_model(arm, None, controller="position", q0=q0,
                                 servo_frequency=20.0, servo_damping_ratio=0.7)
    M = pin.crba(arm.model, pin.Data(arm.model), q0)
    inertia = np.diag(M) + sim.model.dof_armature
    assert np.allclose(sim.kp, inertia * 20.0**2, rtol=1e-9)
    assert np.allclose(sim.kv, 2 * 0.7 * 20.0 * inertia, rtol=1e-9)
    m = sim.model
    assert np.allclose(m.actuator_gainprm[:, 0], sim.kp)
    assert np.allclose(m.actuator_biasprm[:, 1:3], -np.c_[sim.kp, sim.kv])
    assert np.all(m.jnt_actgravcomp == 1) and np.allclose(m.jnt_actfrcrange[:, 1], arm.tau_max)


TWO_LINK = """
<mujoco model="two_link">
  <worldbody>
    <body name="base">
      <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.05"/>
      <body {l1} pos="0 0 0.1">
        <joint name="j1" axis="0 0 1" range="-90 90"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.04" mass="1"/>
        <site name="tool" pos="0.3 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


@pytest.mark.parametrize("l1", ['name="l1"', ""])
def test_adjacent_excludes_for_unnamed_geoms_and_bodies(tmp_path, l1) -> None:
    """docs/robot.md's two-link MJCF names no geom (Pinocchio calls them baseGeom_0,
    l1Geom_0) and, in the second case, not the moving body either (Pinocchio: baseBis):
    the base (welded to the world, so MuJoCo's parent filter does not apply) and l1
    overlap by 9 cm at the joint and must still be excluded."""
    from promplan.geometry.robot import load_robot_from_file

    path = tmp_path / "two_link.xml"
    path.write_text(TWO_LINK.format(l1=l1))
    robot = load_robot_from_file(path, end_effector="tool")
    link = "l1" if l1 else "baseBis"
    assert robot.adjacent_pairs == (("baseGeom_0", f"{link}Geom_0"),)
    sim = build_simulation_model(robot, None)
    m = sim.model
    excluded = {frozenset((mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, s >> 16),
                           mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, s & 0xFFFF)))
                for s in m.exclude_signature}
    assert excluded == {frozenset(("base", link))}
    assert sim.link_names == ("base", link)  # the robot's names in the reports
    report = validate_trajectory(robot, None, np.zeros((2, 1)), 0.2, keep_trace=False)
    assert report.success, report.reasons
    assert report.self_contacts == ()


def test_disabled_contacts_in_the_mjcf_are_enabled_and_noted(tmp_path, arm) -> None:
    """A user MJCF with <flag contact="disable"/> (and actuation off) is still checked for
    contacts: the validation enables them again and says so in the notes."""
    text = arm.mjcf_path.read_text().replace(
        "<worldbody>", '<option><flag contact="disable" actuation="disable"/></option>'
        "<worldbody>", 1)
    path = tmp_path / "no_contacts.xml"
    path.write_text(text)
    blind = dataclasses.replace(arm, mjcf_path=path)
    assert mujoco.MjModel.from_xml_path(str(path)).opt.disableflags & (
        mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_ACTUATION)
    sim = build_simulation_model(blind, None)
    assert sim.model.opt.disableflags == 0
    assert len(sim.notes) == 2 and 'contact="disable"' in sim.notes[0]
    assert 'actuation="disable"' in sim.notes[1]
    report = validate_trajectory(blind, Scene((obstacle_at("sphere", -0.03),)), Q_UP, 0.05,
                                 keep_trace=False)
    assert not report.success
    assert ("link4", "ob") in report.contact_pairs
    assert report.notes == sim.notes
    still = validate_trajectory(blind, None, Q_UP, 0.05, keep_trace=False)
    assert still.success and still.tracking.worst < 1e-6  # the controller's actuators act


def test_penetration_without_a_mujoco_contact_fails(arm) -> None:
    """The clearance measure is a failure reason of its own: with MuJoCo's contacts off
    (so no contact is recorded), a pair 3 cm deep still fails the plan."""
    from promplan.geometry.validation.reference import resample_reference, waypoint_times
    from promplan.geometry.validation.tracking import simulate_tracking
    from promplan.geometry.validation.validate import _build_report

    scene = Scene((obstacle_at("sphere", -0.03),))
    sim = build_simulation_model(arm, scene)
    sim.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    t = waypoint_times(2, 0.05)
    trace = simulate_tracking(sim, resample_reference(t, Q_UP, sim.sim_dt))
    assert len(trace.contact_step) == 0
    options = dict(distance_cap=1.0, clearance_threshold=0.02, require_clearance=False,
                   tracking_tolerance=0.05, position_tolerance=1e-3, velocity_tolerance=1e-2,
                   keep_trace=False)
    report = _build_report(arm, sim, trace, t, Q_UP, None, contact_tolerance=0.0, **options)
    assert report.contacts == ()
    depth = -min(c.min_distance for c in report.clearances if c.link == "link4")
    assert depth == pytest.approx(0.03, abs=2e-3)
    assert not report.success
    assert any(r.startswith("penetration link4 - ob") for r in report.reasons)
    assert report.max_penetration == pytest.approx(depth)
    # Shallower than the contact tolerance: ignored, as contacts are.
    lenient = _build_report(arm, sim, trace, t, Q_UP, None, contact_tolerance=0.05, **options)
    assert lenient.success, lenient.reasons
