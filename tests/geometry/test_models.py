"""Shipped models: Pinocchio and MuJoCo agree, limits are read, user files load or fail clearly."""

from __future__ import annotations

import textwrap
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from promplan.errors import InvalidInputError, ModelError
from promplan.geometry.models import _generate, available_robots, model_path
from promplan.geometry.robot import Robot, load_robot, load_robot_from_file

ROBOTS = available_robots()
TOL = 1e-9


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request: pytest.FixtureRequest) -> Robot:
    return load_robot(request.param)


def test_available_robots() -> None:
    assert set(ROBOTS) == {"arm7", "bimanual14"}
    assert load_robot("arm7").n_dofs == 7
    assert load_robot("bimanual14").n_dofs == 14


def test_shipped_files_match_generator(tmp_path: Path) -> None:
    written = _generate.write_models(tmp_path)
    for path in written:
        assert path.read_text() == model_path(path.stem).read_text(), path.name


def test_unknown_robot_name_lists_valid_ones() -> None:
    with pytest.raises(InvalidInputError, match="arm7"):
        load_robot("arm8")


def _mujoco_at(mj: mujoco.MjModel, q: np.ndarray, v: np.ndarray) -> mujoco.MjData:
    d = mujoco.MjData(mj)
    d.qpos[:] = q
    d.qvel[:] = v
    mujoco.mj_forward(mj, d)
    return d


def test_pinocchio_and_mujoco_agree(robot: Robot) -> None:
    """FK of every body and site, their Jacobians, M(q) and the bias forces to 1e-9."""
    mj = robot.mujoco_model()
    model = robot.model
    data = model.createData()
    rng = np.random.default_rng(7)
    assert mj.nq == model.nq == robot.n_dofs
    for q in robot.random_configurations(6, rng):
        v = rng.normal(size=robot.n_dofs)
        d = _mujoco_at(mj, q, v)
        pin.framesForwardKinematics(model, data, q)
        pin.computeJointJacobians(model, data, q)
        checked = 0
        for fid, frame in enumerate(model.frames):
            if frame.type == pin.FrameType.BODY:
                oid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, frame.name)
                pos, rot = d.xpos[oid], d.xmat[oid].reshape(3, 3)
                jacp, jacr = np.zeros((3, mj.nv)), np.zeros((3, mj.nv))
                mujoco.mj_jacBody(mj, d, jacp, jacr, oid)
            elif frame.type == pin.FrameType.OP_FRAME:
                oid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, frame.name)
                pos, rot = d.site_xpos[oid], d.site_xmat[oid].reshape(3, 3)
                jacp, jacr = np.zeros((3, mj.nv)), np.zeros((3, mj.nv))
                mujoco.mj_jacSite(mj, d, jacp, jacr, oid)
            else:
                continue
            assert oid >= 0, frame.name
            np.testing.assert_allclose(data.oMf[fid].translation, pos, atol=TOL)
            np.testing.assert_allclose(data.oMf[fid].rotation, rot, atol=TOL)
            J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            np.testing.assert_allclose(J[:3], jacp, atol=TOL)
            np.testing.assert_allclose(J[3:], jacr, atol=TOL)
            checked += 1
        assert checked >= robot.n_dofs + 2
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        M_mj = np.zeros((mj.nv, mj.nv))
        mujoco.mj_fullM(mj, d, M_mj)
        np.testing.assert_allclose(M, M_mj, atol=TOL)
        bias = pin.rnea(model, data, q, v, np.zeros(robot.n_dofs))
        np.testing.assert_allclose(bias, d.qfrc_bias, atol=TOL)


def test_limits_read_from_mjcf(robot: Robot) -> None:
    mj = robot.mujoco_model()
    n_arms = robot.n_dofs // len(_generate.ARM_LINKS)
    table = _generate.ARM_LINKS * n_arms
    np.testing.assert_array_equal(robot.q_min, [link.q_min for link in table])
    np.testing.assert_array_equal(robot.q_max, [link.q_max for link in table])
    np.testing.assert_array_equal(robot.v_max, [link.v_max for link in table])
    np.testing.assert_array_equal(robot.tau_max, [link.tau_max for link in table])
    np.testing.assert_array_equal(robot.q_min, mj.jnt_range[:, 0])
    # torque limits: one motor per joint, ctrlrange symmetric, gear 1
    for a in range(mj.nu):
        joint = mj.actuator_trnid[a, 0]
        assert mj.actuator_ctrlrange[a, 1] == robot.tau_max[joint]
    # Pinocchio's model carries the same limits (pink and others read them there)
    np.testing.assert_array_equal(robot.model.velocityLimit, robot.v_max)
    np.testing.assert_array_equal(robot.model.effortLimit, robot.tau_max)
    assert not robot.q_min.flags.writeable


def test_collision_geometry_and_adjacent_pairs(robot: Robot) -> None:
    geoms = robot.collision_model.geometryObjects
    names = [g.name for g in geoms]
    assert all(type(g.geometry).__name__ == "Capsule" for g in geoms)
    # one capsule per moving link, plus the base links
    assert len(names) == robot.n_dofs + len(robot.base_links)
    assert len(robot.collision_model.collisionPairs) == 0
    pairs = {frozenset(p) for p in robot.adjacent_pairs}
    prefixes = ("",) if robot.n_dofs == 7 else ("left_", "right_")
    for prefix in prefixes:
        for i in range(7):
            assert frozenset((f"{prefix}link{i}", f"{prefix}link{i + 1}")) in pairs
        assert frozenset((f"{prefix}link1", f"{prefix}link3")) not in pairs
    # MuJoCo's <exclude> list is exactly the adjacent pairs (geometry name = body name)
    mj = robot.mujoco_model()
    excluded = set()
    for sig in mj.exclude_signature:
        b1, b2 = int(sig) >> 16, int(sig) & 0xFFFF
        excluded.add(frozenset((mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_BODY, b1),
                                mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_BODY, b2))))
    assert excluded == pairs


def test_no_self_collision_at_mid_range_and_zero(robot: Robot) -> None:
    geom = robot.collision_model.copy()
    geom.addAllCollisionPairs()
    skip = {frozenset(p) for p in robot.adjacent_pairs}
    model, data = robot.model, robot.model.createData()
    gdata = pin.GeometryData(geom)
    for q in (robot.q_mid, np.zeros(robot.n_dofs)):
        pin.computeDistances(model, data, geom, gdata, q)
        for k, pair in enumerate(geom.collisionPairs):
            names = frozenset((geom.geometryObjects[pair.first].name,
                               geom.geometryObjects[pair.second].name))
            if names not in skip:
                assert gdata.distanceResults[k].min_distance > 0.0, names


def test_inertials_physical_and_wrist_not_negligible(robot: Robot) -> None:
    for inertia in robot.model.inertias[1:]:
        assert inertia.mass > 0
        eig = np.linalg.eigvalsh(inertia.inertia)
        assert eig.min() > 0
        assert eig.max() <= eig.sum() - eig.max() + 1e-15  # triangle inequality
    masses = [i.mass for i in robot.model.inertias[1:]]
    assert min(masses) >= 0.05 * max(masses)


def test_end_effector_frames(robot: Robot) -> None:
    for name in robot.end_effectors:
        assert robot.model.frames[robot.frame_id(name)].type == pin.FrameType.OP_FRAME
    assert robot.end_effector == robot.end_effectors[0]


def test_unknown_frame_lists_valid_names() -> None:
    robot = load_robot("arm7")
    with pytest.raises(InvalidInputError, match="'ee'"):
        robot.frame_id("tool0")


# --- user files -----------------------------------------------------------------------

ARM = """
<mujoco model="user">
  {compiler}
  <worldbody>
    <body name="base">
      <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.05"/>
      <body name="l1" pos="0 0 0.1">
        <joint name="j1" {joint1}/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.04" mass="1"/>
        <body name="l2" pos="0 0 0.3">
          <joint name="j2" axis="0 1 0" range="-90 90"/>
          <geom name="g2" type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="0.5"/>
          <site name="tool" pos="0.3 0 0"/>
        </body>
      </body>
    </body>
    {extra}
  </worldbody>
  <actuator><motor joint="j1" gear="2" ctrlrange="-5 5"/></actuator>
  <custom><numeric name="velocity_limit/j2" data="2.5"/></custom>
</mujoco>
"""


def _write(tmp_path: Path, text: str, name: str = "user.xml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def _arm(compiler: str = "", joint1: str = 'axis="0 0 1"', extra: str = "") -> str:
    return ARM.format(compiler=compiler, joint1=joint1, extra=extra)


def test_user_mjcf_loads_in_degrees_and_matches_mujoco(tmp_path: Path) -> None:
    robot = load_robot_from_file(_write(tmp_path, _arm()), end_effector="tool")
    assert robot.n_dofs == 2 and robot.joint_names == ("j1", "j2")
    np.testing.assert_allclose(robot.q_min, [-np.inf, -np.pi / 2])
    np.testing.assert_allclose(robot.q_max, [np.inf, np.pi / 2])
    np.testing.assert_allclose(robot.v_max, [np.inf, 2.5])
    np.testing.assert_allclose(robot.tau_max, [10.0, np.inf])
    mj = robot.mujoco_model()
    q = np.array([0.3, -0.7])
    d = _mujoco_at(mj, q, np.zeros(2))
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    sid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, "tool")
    np.testing.assert_allclose(data.oMf[robot.frame_id("tool")].translation, d.site_xpos[sid],
                               atol=TOL)


@pytest.mark.parametrize(
    ("variant", "needle"),
    [
        (_arm(extra='<frame name="f"><geom size="0.1"/></frame>'), "<frame>"),
        (_arm(extra='<replicate count="2"><geom size="0.1"/></replicate>'), "<replicate>"),
        (_arm(joint1='axis="0 0 2"'), "not a unit vector"),
        (_arm(joint1='type="ball"'), "'ball'"),
        (_arm(joint1='type="free"'), "'free'"),
        (_arm(extra='<body name="other"><geom size="0.1"/></body>'), "exactly one top-level"),
        (_arm().replace('pos="0.3 0 0"/>', 'pos="0.3 0 0" axisangle="0 0 2 1"/>'),
         "axisangle"),
        (_arm().replace('<body name="base">', '<body name="base" pos="0 0 0.5">'),
         "ignores a pos/quat/euler on the root"),
        (_arm().replace('<body name="base">', '<body name="base" euler="0 0 17">'),
         "ignores a pos/quat/euler on the root"),
        (_arm(extra='<geom name="table" type="box" size="0.3 0.3 0.02" pos="0.3 0 0.2"/>'),
         "static world geometry"),
        ("<mujoco><worldbody><body>", "not well-formed"),
        ("<sdf/>", "unknown robot format"),
    ],
)
def test_user_mjcf_unsupported_features_named(tmp_path: Path, variant: str,
                                              needle: str) -> None:
    with pytest.raises(ModelError, match=needle):
        load_robot_from_file(_write(tmp_path, variant))


def test_user_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="does not exist"):
        load_robot_from_file(tmp_path / "missing.xml")
    with pytest.raises(InvalidInputError, match="'tool'"):
        load_robot_from_file(_write(tmp_path, _arm()), end_effector="gripper")
    bad_numeric = _arm().replace("velocity_limit/j2", "velocity_limit/j9")
    with pytest.raises(ModelError, match="names no joint"):
        load_robot_from_file(_write(tmp_path, bad_numeric))


URDF = """
<robot name="two_link">
  <link name="base"><collision><geometry><cylinder radius="0.05" length="0.1"/></geometry>
  </collision></link>
  <link name="l1">
    <inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0"
      iyz="0"/></inertial>
    <collision><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <link name="tip"/>
  <joint name="j1" type="{kind}">
    <parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1.5" velocity="2" effort="30"/>
  </joint>
  <joint name="fix" type="fixed"><parent link="l1"/><child link="tip"/>
    <origin xyz="0.3 0 0"/></joint>
</robot>
"""


def test_user_urdf(tmp_path: Path) -> None:
    robot = load_robot_from_file(_write(tmp_path, URDF.format(kind="revolute"), "r.urdf"))
    assert robot.name == "two_link" and robot.mjcf_path is None
    np.testing.assert_allclose([robot.q_min[0], robot.q_max[0]], [-1.0, 1.5])
    np.testing.assert_allclose([robot.v_max[0], robot.tau_max[0]], [2.0, 30.0])
    assert robot.end_effector == "tip"
    with pytest.raises(ModelError, match="no MJCF"):
        robot.mujoco_model()
    with pytest.raises(ModelError, match="'continuous'"):
        load_robot_from_file(_write(tmp_path, URDF.format(kind="continuous"), "c.urdf"))


ACTUATED = """
<mujoco model="actuated">
  <compiler angle="radian"/>
  <worldbody>
    <body name="base">
      <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.05"/>
      {bodies}
    </body>
  </worldbody>
  <actuator>
    <position joint="j1" kp="200" ctrlrange="-2 2" forcerange="-40 40"/>
    <velocity joint="j2" kv="10" ctrlrange="-1 1"/>
    <motor joint="j3" gear="2" ctrlrange="-5 5" forcerange="-4 4"/>
    <motor joint="j3" gear="3" ctrlrange="-1 1"/>
    <general joint="j4" gainprm="4" ctrlrange="-1.5 1.5"/>
    <motor joint="j5" gear="-2" ctrlrange="-3 1"/>
    <position joint="j7" kp="50" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""
_FRC = {4: ' actuatorfrcrange="-5 5"', 6: ' actuatorfrcrange="-7 7"'}


def _actuated(tmp_path: Path) -> Path:
    bodies = ""
    for j in range(7, 0, -1):  # nested from the innermost
        bodies = (f'<body name="l{j}" pos="0 0 0.1"><joint name="j{j}" axis="0 0 1"'
                  f'{_FRC.get(j, "")}/><geom type="sphere" size="0.03" mass="0.2"/>'
                  f'{bodies}</body>')
    return _write(tmp_path, ACTUATED.format(bodies=bodies), "actuated.xml")


def test_torque_limits_follow_mujoco_actuator_semantics(tmp_path: Path) -> None:
    """A servo's ctrlrange is a target range (only forcerange bounds its force); a motor's
    force is gain * ctrl (ctrlrange), clamped to forcerange, times gear; a joint sums its
    actuators and clamps the sum to actuatorfrcrange. Checked against the largest joint
    torque MuJoCo produces at saturated controls and far-off states."""
    robot = load_robot_from_file(_actuated(tmp_path))
    # j1 forcerange 40; j2 velocity servo: unbounded; j3 2*min(5, 4) + 3*1; j4 4*1.5
    # clipped to 5; j5 |-2| * 3; j6 no actuator, actuatorfrcrange 7; j7 servo, unbounded.
    np.testing.assert_array_equal(robot.tau_max, [40.0, np.inf, 11.0, 5.0, 6.0, 7.0, np.inf])
    mj = robot.mujoco_model()
    d = mujoco.MjData(mj)
    largest = np.zeros(mj.nv)
    corners = np.array(np.meshgrid(*[[0, 1]] * mj.nu)).reshape(mj.nu, -1).T
    for pick in corners:
        for q, qd in ((-50.0, -1e4), (50.0, 1e4)):
            d.ctrl[:] = mj.actuator_ctrlrange[np.arange(mj.nu), pick]
            d.qpos[:] = q
            d.qvel[:] = qd
            mujoco.mj_forward(mj, d)
            largest = np.maximum(largest, np.abs(d.qfrc_actuator))
    actuated = np.arange(7) != 5  # j6 has no actuator: its limit is its actuatorfrcrange
    finite = np.isfinite(robot.tau_max) & actuated
    np.testing.assert_allclose(largest[finite], robot.tau_max[finite], rtol=1e-12)
    assert np.all(largest[~finite & actuated] > 100.0)  # servos grow unbounded


def test_position_servo_robot_holds_still_against_gravity(tmp_path: Path) -> None:
    """With position actuators (ctrlrange = target angles of +-2 rad) the torque limits
    are their forceranges, so holding a pose needing 2.2 N m at j2 is within the limits."""
    from promplan.geometry.validation import validate_trajectory

    xml = """
    <mujoco model="servo_arm">
      <compiler angle="radian"/>
      <worldbody>
        <body name="base">
          <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.05"/>
          <body name="l1" pos="0 0 0.1">
            <joint name="j1" axis="0 0 1" range="-2 2" damping="2"/>
            <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.04" mass="1"/>
            <body name="l2" pos="0.3 0 0">
              <joint name="j2" axis="0 1 0" range="-2 2" damping="0.5"/>
              <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.035" mass="0.8"/>
              <site name="tool" pos="0.25 0 0"/>
            </body>
          </body>
        </body>
      </worldbody>
      <actuator>
        <position joint="j1" kp="200" ctrlrange="-2 2" forcerange="-40 40"/>
        <position joint="j2" kp="100" ctrlrange="-2 2" forcerange="-30 30"/>
      </actuator>
    </mujoco>
    """
    robot = load_robot_from_file(_write(tmp_path, xml, "servo.xml"), end_effector="tool")
    np.testing.assert_array_equal(robot.tau_max, [40.0, 30.0])
    report = validate_trajectory(robot, None, np.tile([0.0, 0.3], (2, 1)), 0.3,
                                 keep_trace=False)
    assert report.success, report.reasons
    assert report.tracking.worst < 1e-3
