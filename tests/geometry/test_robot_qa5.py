"""QA 5b findings on robot loading: inverted limits, same-name frames, the MJCF's contact
filtering, mesh links (checked against MuJoCo itself and analytic values)."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from promplan.errors import InvalidInputError, ModelError
from promplan.geometry.clik import solve_clik
from promplan.geometry.kinematics import frame_jacobians, frame_poses, frame_positions
from promplan.geometry.robot import load_robot_from_file

INERTIAL = ('<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" '
            'ixz="0" iyz="0"/></inertial>')


def _urdf(limits: list[tuple[float, float]]) -> str:
    links = ['<link name="base"/>'] + [f'<link name="l{i}">{INERTIAL}</link>'
                                       for i in range(1, len(limits) + 1)]
    parents = ["base"] + [f"l{i}" for i in range(1, len(limits))]
    joints = [f'<joint name="j{i}" type="revolute"><parent link="{parents[i - 1]}"/>'
              f'<child link="l{i}"/><axis xyz="0 0 1"/><limit lower="{lo}" upper="{hi}" '
              'velocity="1" effort="1"/></joint>' for i, (lo, hi) in enumerate(limits, 1)]
    return '<robot name="u">' + "".join(links + joints) + "</robot>"


# --- #8: inverted limits ---------------------------------------------------------------

def test_inverted_urdf_limits_are_a_model_error_naming_the_joint(tmp_path: Path) -> None:
    path = tmp_path / "inv.urdf"
    path.write_text(_urdf([(-1.0, 1.0), (1.5, -0.5)]))
    with pytest.raises(ModelError, match=r"joint 'j2': lower 1.5 > upper -0.5") as err:
        load_robot_from_file(path)
    assert "'j1'" not in str(err.value)


def test_equal_urdf_limits_load_and_sample_within_them(tmp_path: Path) -> None:
    path = tmp_path / "locked.urdf"
    path.write_text(_urdf([(-1.0, 1.0), (0.25, 0.25)]))
    robot = load_robot_from_file(path)
    np.testing.assert_array_equal(robot.q_min, [-1.0, 0.25])
    np.testing.assert_array_equal(robot.q_max, [1.0, 0.25])
    Q = robot.random_configurations(50, np.random.default_rng(0))
    assert np.all(Q[:, 1] == 0.25) and np.all(np.abs(Q[:, 0]) <= 1.0)


def test_inverted_mjcf_range_is_a_model_error(tmp_path: Path) -> None:
    path = tmp_path / "inv.xml"
    path.write_text('<mujoco><worldbody><body name="b"><body name="c"><joint name="j" '
                    'axis="0 0 1" range="1 -1" limited="true"/><geom size="0.1"/></body>'
                    '</body></worldbody></mujoco>')
    with pytest.raises(ModelError, match="range"):
        load_robot_from_file(path)


# --- #4: a body and a joint (and a site) with the same name --------------------------

SAME_NAMES = """<mujoco model="dup"><worldbody><body name="base"><geom type="sphere" size="0.05"/>
 <body name="shoulder" pos="0 0 0.1">
  <joint name="shoulder" pos="0.05 0 0.02" axis="0 0 1" range="-90 90"/>
  <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.04" mass="1"/>
  <site name="shoulder" pos="0.1 0.02 0"/>
  <body name="wrist" pos="0.3 0 0">
   <joint name="wrist" pos="0.02 0 0" axis="0 1 0" range="-90 90"/>
   <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.03" mass="1"/>
  </body>
 </body></body></worldbody></mujoco>"""


@pytest.fixture(scope="module")
def same_names(tmp_path_factory: pytest.TempPathFactory) -> object:
    path = tmp_path_factory.mktemp("dup") / "dup.xml"
    path.write_text(SAME_NAMES)
    return load_robot_from_file(path)


def _mujoco_at(robot: object, q: np.ndarray) -> tuple[object, object]:
    mj = robot.mujoco_model()
    d = mujoco.MjData(mj)
    d.qpos[:] = q
    mujoco.mj_kinematics(mj, d)
    return mj, d


def test_same_name_frames_resolve_site_then_body_then_joint(same_names) -> None:
    robot = same_names
    q = np.array([0.7, -0.4])
    mj, d = _mujoco_at(robot, q)
    obj = mujoco.mjtObj
    # "shoulder" is a site, a body and a joint: the site wins; "wrist" is a body and a joint
    site = mujoco.mj_name2id(mj, obj.mjOBJ_SITE, "shoulder")
    np.testing.assert_allclose(frame_poses(robot, q[None], "shoulder")[0, :3, 3],
                               d.site_xpos[site], atol=1e-12)
    body = mujoco.mj_name2id(mj, obj.mjOBJ_BODY, "wrist")
    T = frame_poses(robot, q[None], "wrist")[0]
    np.testing.assert_allclose(T[:3, 3], d.xpos[body], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], d.xmat[body].reshape(3, 3), atol=1e-12)
    # an explicit kind reaches the others: the joint frame sits at MuJoCo's joint anchor
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    for name in ("shoulder", "wrist"):
        joint = mujoco.mj_name2id(mj, obj.mjOBJ_JOINT, name)
        fid = robot.frame_id(name, kind="joint")
        np.testing.assert_allclose(data.oMf[fid].translation, d.xanchor[joint], atol=1e-12)
        b = mujoco.mj_name2id(mj, obj.mjOBJ_BODY, name)
        np.testing.assert_allclose(data.oMf[robot.frame_id(name, kind="body")].translation,
                                   d.xpos[b], atol=1e-12)


def test_same_name_default_end_effector_and_clik(same_names) -> None:
    robot = same_names
    assert robot.end_effector == "wrist"  # the last frame: the wrist body
    q = np.array([0.3, 0.5])
    mj, d = _mujoco_at(robot, q)
    body = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, "wrist")
    np.testing.assert_allclose(frame_positions(robot, q[None])[0], d.xpos[body], atol=1e-12)
    assert frame_jacobians(robot, q[None], "shoulder").shape == (1, 6, 2)
    target = d.xpos[body].copy()
    result = solve_clik(robot, target, frame="wrist", q0=np.zeros(2))
    assert result.success
    _, d2 = _mujoco_at(robot, result.q)
    np.testing.assert_allclose(d2.xpos[body], target, atol=1e-4)


def test_frame_id_errors_name_the_choices(same_names) -> None:
    with pytest.raises(InvalidInputError) as err:
        same_names.frame_id("elbow")
    assert err.value.argument == "frame" and "'wrist'" in err.value.expected
    assert err.value.expected.count("'wrist'") == 1
    with pytest.raises(InvalidInputError) as err:
        same_names.frame_id("wrist", kind="site")
    assert err.value.argument == "kind" and "body" in err.value.expected
    with pytest.raises(InvalidInputError, match="fixed_joint"):
        same_names.frame_id("wrist", kind="link")


def test_urdf_link_and_joint_with_one_name(tmp_path: Path) -> None:
    """URDF: the child link's frame is the joint frame; both resolve to the same pose."""
    text = _urdf([(-1.0, 1.0), (-1.0, 1.0)]).replace('name="l1"', 'name="j1"').replace(
        'link="l1"', 'link="j1"').replace('<child link="l2"/>',
                                          '<origin xyz="0.4 0 0"/><child link="l2"/>')
    path = tmp_path / "same.urdf"
    path.write_text(text)
    robot = load_robot_from_file(path)
    assert robot.end_effector == "l2"
    q = np.array([[0.5, 0.0]])
    np.testing.assert_allclose(frame_positions(robot, q, "j1")[0], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(frame_positions(robot, q)[0],
                               [0.4 * np.cos(0.5), 0.4 * np.sin(0.5), 0.0], atol=1e-12)
