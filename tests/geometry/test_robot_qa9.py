"""QA of URDF ``<mimic>`` support (round 9): 1-DoF robots through every Jacobian reader,
the reach ball of a prismatic mimic with an offset, pickling a mimic robot, URDF
collision elements urdfdom does not know, ModelError texts and the swept step bound of
mimic joints (real Pinocchio, no mocks)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from promplan.geometry.clik import solve_clik
from promplan.geometry.kinematics import FramePosition, frame_jacobians, frame_positions
from promplan.geometry.robot import Robot, load_robot_from_file

FINGER_BOX = '<collision><geometry><box size="0.01 0.01 0.04"/></geometry></collision>'
TWO_LINK = """<mujoco model="two_link"><worldbody><body name="base">
  <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.05"/>
  <body name="l1" pos="0 0 0.1"><joint name="j1" axis="0 0 1" range="-90 90"/>
    <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.04" mass="1"/>
    <site name="tool" pos="0.3 0 0"/></body></body></worldbody></mujoco>"""


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def gripper(tmp_path_factory: pytest.TempPathFactory) -> Robot:
    """One prismatic DoF: finger2 = 1.5 finger1 + 0.01 along -y."""
    return load_robot_from_file(_write(tmp_path_factory.mktemp("qa9"), "g.urdf", GRIPPER))


@pytest.fixture(scope="module")
def two_link(tmp_path_factory: pytest.TempPathFactory) -> Robot:
    """One revolute DoF about z, a site 0.3 m out along x."""
    return load_robot_from_file(_write(tmp_path_factory.mktemp("qa9"), "two_link.xml",
                                       TWO_LINK), end_effector="tool")


# -- 1. 1-DoF robots: Pinocchio's 6 x 1 Jacobian is a (6,) vector ----------------------

def test_one_dof_mimic_frame_jacobian(gripper: Robot) -> None:
    assert gripper.n_dofs == 1
    J = frame_jacobians(gripper, np.array([[0.02], [0.0]]), "right")
    assert J.shape == (2, 6, 1)
    expected = np.zeros((6, 1))
    expected[1, 0] = -1.5  # d(-y (1.5 q + 0.01))/dq
    np.testing.assert_allclose(J, [expected, expected], atol=1e-12)


def test_one_dof_revolute_frame_jacobian_matches_finite_differences(two_link: Robot) -> None:
    q = np.array([[0.3]])
    J = frame_jacobians(two_link, q)[0]
    h = 1e-6
    fd = (frame_positions(two_link, q + h) - frame_positions(two_link, q - h))[0] / (2 * h)
    np.testing.assert_allclose(J[:3, 0], fd, atol=1e-8)
    np.testing.assert_allclose(J[3:, 0], [0.0, 0.0, 1.0], atol=1e-12)
    p, Jp = FramePosition(two_link)(q[0])
    np.testing.assert_allclose(p, frame_positions(two_link, q)[0], atol=1e-12)
    assert Jp.shape == (3, 1)
    np.testing.assert_allclose(Jp, J[:3], atol=1e-12)


def test_one_dof_clik_reaches_the_mimic_finger(gripper: Robot) -> None:
    target = np.array([0.0, -0.02 - (1.5 * 0.02 + 0.01), 0.0])
    result = solve_clik(gripper, target, frame="right")
    assert result.success
    np.testing.assert_allclose(result.q, [0.02], atol=1e-6)
    both = solve_clik(gripper, np.stack([[0.0, 0.02 + 0.02, 0.0], target]),
                      frame=["left", "right"])
    assert both.success
    np.testing.assert_allclose(both.q, [0.02], atol=1e-6)


def test_one_dof_task_via_point_conditioning(gripper: Robot) -> None:
    from promplan.solvers.constrained import TaskViaPoint, condition_constrained
    from promplan.solvers.promp import fit_promp

    t = np.linspace(0, 1, 30)
    promp = fit_promp([np.stack([0.005 + 0.02 * t + 0.001 * k], 1) for k in range(5)],
                      5).promp
    target = np.array([0.0, -0.02 - (1.5 * 0.02 + 0.01), 0.0])
    result = condition_constrained(promp, via_points=[TaskViaPoint(1.0, target, "right")],
                                   robot=gripper)
    assert result.status == "solved"
    q_end = result.promp.mean_trajectory(np.array([1.0]))
    np.testing.assert_allclose(frame_positions(gripper, q_end, "right")[0], target, atol=1e-5)


# -- 2. the reach ball of a prismatic mimic with an offset first in its chain ----------

def _gripper_urdf(multiplier: float, offset: float, pan: bool = False,
                  primary: tuple[float, float] = (0.0, 0.1),
                  mimic: tuple[float, float] = (-1.0, 1.0)) -> str:
    """finger2 = multiplier finger1 + offset, the first moving joint of its chain, with
    the ``primary`` and ``mimic`` position ranges; ``pan`` adds an independent revolute
    joint on another branch (2 DoFs)."""
    cam = ('<link name="cam"/><joint name="cam_pan" type="revolute"><parent link="hand"/>'
           '<child link="cam"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>'
           '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>') if pan else ""
    return f"""<robot name="gripper">
  <link name="hand"/><link name="left">{FINGER_BOX}</link><link name="right">{FINGER_BOX}</link>
  {cam}
  <joint name="finger1" type="prismatic"><parent link="hand"/><child link="left"/>
    <origin xyz="0 0.02 0"/><axis xyz="0 1 0"/>
    <limit lower="{primary[0]:g}" upper="{primary[1]:g}" effort="20" velocity="0.2"/></joint>
  <joint name="finger2" type="prismatic"><parent link="hand"/><child link="right"/>
    <origin xyz="0 -0.02 0"/><axis xyz="0 -1 0"/>
    <limit lower="{mimic[0]:g}" upper="{mimic[1]:g}" effort="20" velocity="0.2"/>
    <mimic joint="finger1" multiplier="{multiplier}" offset="{offset}"/></joint>
</robot>"""


def _slider_gripper(multiplier: float, offset: float, pan: bool = False) -> str:
    """:func:`_gripper_urdf` with finger1 in [0, 0.1] and finger2 in [-1, 1]."""
    return _gripper_urdf(multiplier, offset, pan)


#: The 1-DoF gripper: finger1 in [0, 0.04], finger2 = 1.5 finger1 + 0.01 in [0, 0.05].
GRIPPER = _gripper_urdf(1.5, 0.01, primary=(0.0, 0.04), mimic=(0.0, 0.05))


@pytest.mark.parametrize(("multiplier", "offset"),
                         [(-1.0, 0.05), (1.0, 0.05), (2.0, -0.3), (-0.5, 0.2), (1.0, 0.0)])
def test_reach_of_a_first_prismatic_mimic_bounds_every_configuration(
        tmp_path: Path, multiplier: float, offset: float) -> None:
    from promplan.geometry.kinematics import compute_reach

    robot = load_robot_from_file(_write(tmp_path, "g.urdf", _slider_gripper(multiplier,
                                                                           offset)))
    reach = compute_reach(robot, "right")
    Q = np.linspace(robot.q_min, robot.q_max, 101)
    d = np.linalg.norm(frame_positions(robot, Q, "right") - reach.center, axis=1)
    assert d.max() <= reach.radius + 1e-12
    # a single slide: the ball about its q = 0 position is tight at one end of the stroke
    assert d.max() == pytest.approx(reach.radius, abs=1e-12)


def test_reachable_via_point_on_a_mimic_with_offset_is_solved(tmp_path: Path) -> None:
    from promplan.solvers.constrained import JointLimits, TaskViaPoint, condition_constrained
    from promplan.solvers.promp import fit_promp

    robot = load_robot_from_file(_write(tmp_path, "g.urdf", _slider_gripper(-1.0, 0.05,
                                                                           pan=True)))
    assert robot.n_dofs == 2
    t = np.linspace(0, 1, 40)
    promp = fit_promp([np.stack([0.1 * t * k, 0.02 + 0.01 * k + 0.02 * t], 1)
                       for k in range(5)], 5).promp
    q_goal = np.zeros((1, 2))
    q_goal[0, robot.joint_names.index("finger1")] = 0.09
    target = frame_positions(robot, q_goal, "right")[0]
    result = condition_constrained(promp, via_points=[TaskViaPoint(1.0, target, "right")],
                                   robot=robot, limits=JointLimits.from_robot(robot),
                                   steps=30)
    assert result.status == "solved", result.message
    q_end = result.promp.mean_trajectory(np.array([1.0]))
    np.testing.assert_allclose(frame_positions(robot, q_end, "right")[0], target, atol=1e-5)


# -- 3. pickling a robot with mimic joints (Pinocchio 4.1 cannot serialise them) -------

ROUND_TRIP = """
import copy, dataclasses, pickle, sys
import numpy as np
from promplan.geometry.kinematics import frame_jacobians, frame_poses
from promplan.geometry.robot import load_robot_from_file
robot = load_robot_from_file(sys.argv[1], name="g", end_effector="left")
robot = dataclasses.replace(robot, tau_max=np.array([7.0]))
Q = np.linspace(robot.q_min, robot.q_max, 5)
for copied in (pickle.loads(pickle.dumps(robot)), copy.deepcopy(robot)):
    assert copied.model is not robot.model
    assert copied.mimic_joints == robot.mimic_joints
    assert (copied.name, copied.end_effector, copied.joint_names) == ("g", "left", ("finger1",))
    assert copied.tau_max.tolist() == [7.0]
    np.testing.assert_array_equal(copied.model.upperPositionLimit, robot.model.upperPositionLimit)
    for frame in ("left", "right"):
        np.testing.assert_allclose(frame_poses(copied, Q, frame), frame_poses(robot, Q, frame),
                                   atol=1e-15)
        np.testing.assert_allclose(frame_jacobians(copied, Q, frame),
                                   frame_jacobians(robot, Q, frame), atol=1e-15)
print("ok")
"""


def test_pickled_mimic_robot_is_rebuilt_from_its_file(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    path = _write(tmp_path, "g.urdf", GRIPPER)
    done = subprocess.run([sys.executable, "-c", ROUND_TRIP, str(path)], capture_output=True,
                          text=True, timeout=120, env=os.environ.copy(),
                          cwd=Path(__file__).resolve().parents[2], check=False)
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    assert done.stdout.strip() == "ok"


def test_unpickling_a_mimic_robot_whose_file_changed_is_a_model_error(tmp_path: Path) -> None:
    import pickle

    from promplan.errors import ModelError

    path = _write(tmp_path, "g.urdf", GRIPPER)
    data = pickle.dumps(load_robot_from_file(path))
    path.write_text(GRIPPER.replace('upper="0.04"', 'upper="0.03"'))
    with pytest.raises(ModelError, match="has changed since the robot was loaded"):
        pickle.loads(data)
    path.unlink()
    with pytest.raises(ModelError, match="does not exist"):
        pickle.loads(data)


def test_robot_without_mimic_joints_pickles_its_model(two_link: Robot) -> None:
    import pickle

    copied = pickle.loads(pickle.dumps(two_link))
    q = np.array([[0.4]])
    np.testing.assert_allclose(frame_positions(copied, q), frame_positions(two_link, q),
                               atol=1e-15)
    assert copied.source_digest == two_link.source_digest != ""


# -- 4. URDF geometry urdfdom cannot read is refused (it would drop the link's) --------

ARM = """<robot name="caparm"><link name="base"/>
<link name="a"><collision><origin xyz="0 0 0.15"/><geometry><cylinder radius="0.03"
  length="0.3"/></geometry></collision></link>
<link name="b">{b}</link>
<joint name="j1" type="revolute"><parent link="base"/><child link="a"/><origin xyz="0 0 0.1"/>
  <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
<joint name="j2" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 0 0.3"/>
  <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
</robot>"""
SPHERE = '<collision><geometry><sphere radius="0.05"/></geometry></collision>'


@pytest.mark.parametrize(("b", "match"), [
    ('<collision><origin xyz="0 0 0.15"/><geometry><capsule radius="0.03" length="0.3"/>'
     "</geometry></collision>",
     r"link 'b' <collision> has a <capsule> geometry.*<cylinder>.*<sphere>"),
    (f'<visual><geometry><capsule radius="0.03" length="0.3"/></geometry></visual>{SPHERE}',
     r"link 'b' <visual> has a <capsule> geometry"),
    (f'<collision><geometry><cone radius="0.03"/></geometry></collision>{SPHERE}',
     r"link 'b' <collision> has a <cone> geometry.*box, cylinder, sphere, mesh"),
    (f'<collision><geometry><cylinder radius="0.03"/></geometry></collision>{SPHERE}',
     r"link 'b' <collision> <cylinder> lacks the attribute\(s\) length"),
    (f'<collision><geometry><box/></geometry></collision>{SPHERE}',
     r"link 'b' <collision> <box> lacks the attribute\(s\) size"),
    (f"<collision></collision>{SPHERE}", r"link 'b' <collision> must hold one <geometry>"),
    ('<collision><geometry><box size="0.1 0.1 0.1"/><sphere radius="0.2"/></geometry>'
     "</collision>", r"found 1 <geometry> and 2 shapes"),
])
def test_urdf_geometry_urdfdom_drops_is_a_model_error(tmp_path: Path, b: str,
                                                      match: str) -> None:
    from promplan.errors import ModelError

    with pytest.raises(ModelError, match=match):
        load_robot_from_file(_write(tmp_path, "arm.urdf", ARM.format(b=b)))


def test_urdf_known_geometries_still_load(tmp_path: Path) -> None:
    b = ('<visual><geometry><box size="0.1 0.1 0.1"/></geometry><material name="m"/>'
         f'</visual>{SPHERE}<collision><origin xyz="0 0 0.3"/><geometry><sphere radius="0.05"/>'
         '</geometry></collision>')
    robot = load_robot_from_file(_write(tmp_path, "arm.urdf", ARM.format(b=b)))
    assert robot.link_names == ("a_0", "b_0", "b_1")


# -- 5. ModelError texts ---------------------------------------------------------------

def _gripper_with(tmp_path: Path, text: str) -> Robot:
    return load_robot_from_file(_write(tmp_path, "g.urdf", text))


def test_self_mimic_says_so(tmp_path: Path) -> None:
    from promplan.errors import ModelError

    with pytest.raises(ModelError, match=r"joint 'finger2' mimics itself") as info:
        _gripper_with(tmp_path, GRIPPER.replace('mimic joint="finger1"', 'mimic joint="finger2"'))
    assert "chain" not in str(info.value)


THIRD = """<link name="third"/><joint name="finger3" type="prismatic"><parent link="hand"/>
  <child link="third"/><axis xyz="1 0 0"/><limit lower="0.04" upper="0.05" effort="1"
  velocity="1"/><mimic joint="finger1" multiplier="1" offset="-0.01"/></joint></robot>"""


def test_two_conflicting_mimics_are_both_named(tmp_path: Path) -> None:
    from promplan.errors import ModelError

    # finger2 = 1.5 q + 0.01 in [0, 0.05]: q <= 0.0267; finger3 = q - 0.01 in [0.04, 0.05]:
    # q >= 0.05; each fits finger1's own [0, 0.1], not both
    text = GRIPPER.replace('upper="0.04"', 'upper="0.1"').replace("</robot>", THIRD)
    with pytest.raises(ModelError) as info:
        _gripper_with(tmp_path, text)
    message = str(info.value)
    assert "mimic joints 'finger3' and 'finger2' conflict" in message
    assert "follows 1 * 'finger1' - 0.01) needs 'finger1' in [0.05, 0.06]" in message
    assert "follows 1.5 * 'finger1' + 0.01) needs 'finger1' in [-0.00666667, 0.0266667]" \
        in message
    assert "+ -" not in message


def test_mimic_outside_its_primarys_limits_names_them(tmp_path: Path) -> None:
    from promplan.errors import ModelError

    with pytest.raises(ModelError, match=r"'finger3' \(limits \[0.04, 0.05\], follows 1 \* "
                       r"'finger1' - 0.01\) needs 'finger1' in \[0.05, 0.06\], outside the "
                       r"limits of 'finger1' \[0, 0.04\]"):
        # (finger2 within [0, 0.5] does not narrow finger1's limits)
        _gripper_with(tmp_path, GRIPPER.replace('upper="0.05"', 'upper="0.5"')
                      .replace("</robot>", THIRD))


BRANCHES = """<robot name="b"><link name="base"/><link name="l1"/><link name="l2"/>
<link name="side"/>
<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
  <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
<joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><axis xyz="0 1 0"/>
  <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
<joint name="{side}" type="revolute"><parent link="base"/><child link="side"/>
  <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/>
  <mimic joint="j2" multiplier="2" offset="0.5"/></joint></robot>"""


def test_branch_order_message_names_the_branch_tops(tmp_path: Path) -> None:
    from promplan.errors import ModelError

    with pytest.raises(ModelError, match=r"'a_side' comes before its primary 'j2'.*branches "
                       r"part at link 'base', where joint 'a_side' sorts before 'j1' \(towards "
                       r"'j2'\): rename 'j1' or 'a_side' so that 'j1' sorts first"):
        _gripper_with(tmp_path, BRANCHES.format(side="a_side"))
    # the advice works: 'j1' renamed to sort first
    renamed = BRANCHES.format(side="a_side").replace('"j1"', '"0_j1"')
    assert _gripper_with(tmp_path, renamed).mimic_joints[0].name == "a_side"


def test_mimic_above_its_primary_advises_swapping_the_roles(tmp_path: Path) -> None:
    from promplan.errors import ModelError

    text = BRANCHES.format(side="s").replace(
        '<axis xyz="0 0 1"/>\n  <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>',
        '<axis xyz="0 0 1"/>\n  <limit lower="-1" upper="1" effort="1" velocity="1"/>'
        '<mimic joint="j2" multiplier="2" offset="0.5"/></joint>', 1).replace(
        '<mimic joint="j2" multiplier="2" offset="0.5"/></joint></robot>', "</joint></robot>")
    with pytest.raises(ModelError, match=r"'j1' is above its primary on the chain, so no "
                       r"renaming helps: let 'j2' mimic 'j1' \(multiplier 0.5, offset -0.25\)"):
        _gripper_with(tmp_path, text)


# -- 6. max_joint_step bounds mimic joint motion too -----------------------------------

def test_max_joint_step_bounds_the_mimic_joints(gripper: Robot, two_link: Robot) -> None:
    from promplan.geometry.collision import SweptResolution, check_trajectory
    from promplan.geometry.collision.swept import joint_step_scale
    from promplan.geometry.scene import Obstacle, Scene

    far = np.eye(4)
    far[:3, 3] = [1.0, 1.0, 1.0]
    scene = Scene((Obstacle.sphere("ball", 0.05, far),))
    step = 0.003
    Q = np.array([[0.0], [0.04], [0.031], [0.031], [0.0]])
    report = check_trajectory(gripper, scene, Q, swept_resolution=SweptResolution(
        max_joint_step=step))
    assert report.swept is not None
    n = np.asarray(report.swept.n_samples)
    mimic = gripper.mimic_joints[0]
    change = np.abs(np.diff(mimic.positions(Q)))  # 1.5 |dq|
    assert np.all(change / n <= step + 1e-12)  # every sub-step of the mimic within the step
    more = n > 1
    assert np.all(change[more] / (n[more] - 1) > step - 1e-12)  # and no sub-step too many
    assert n.tolist() == np.maximum(1, np.ceil(1.5 * np.abs(np.diff(Q[:, 0])) / step
                                               - 1e-9)).astype(int).tolist()
    assert joint_step_scale(two_link) is None  # (no mimic: the plain joint step)
    plain = check_trajectory(two_link, scene, np.array([[0.0], [0.3]]),
                             swept_resolution=SweptResolution(max_joint_step=0.1))
    assert plain.swept is not None and plain.swept.n_samples.tolist() == [3]
