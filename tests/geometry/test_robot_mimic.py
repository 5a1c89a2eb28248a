"""URDF ``<mimic>`` joints: no DoF of their own, followed through kinematics, Jacobians,
collision geometry, swept checks, CLIK and the limits (real Pinocchio/coal, no mocks).

The generated robot: a base box, a shoulder (revolute about z), an elbow (revolute about
y), a hand with two box fingers on prismatic joints, ``finger_joint2`` mimicking
``finger_joint1`` with ``q2 = M q1 + O`` (M = 1.5, O = 0.01 unless a test says otherwise).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.errors import ModelError
from promplan.geometry.clik import solve_clik
from promplan.geometry.collision import (
    SweptResolution,
    check_trajectory,
    distance_jacobians,
    motion_bound_matrix,
)
from promplan.geometry.kinematics import (
    compute_reach,
    frame_jacobians,
    frame_poses,
    frame_positions,
)
from promplan.geometry.robot import MimicJoint, Robot, load_robot_from_file
from promplan.geometry.scene import Obstacle, Scene

M, O = 1.5, 0.01
SHOULDER_Z, ELBOW_Z, FINGER_Y, FINGER_Z = 0.05, 0.4, 0.02, 0.03
FINGER = (0.01, 0.01, 0.04)  # box size [m]


def _box(size: tuple[float, float, float], xyz: str = "0 0 0") -> str:
    return (f'<collision><origin xyz="{xyz}"/><geometry><box size="{size[0]} {size[1]} '
            f'{size[2]}"/></geometry></collision>')


def gripper_urdf(*, multiplier: float = M, offset: float = O,
                 mimic_limits: tuple[float, float] = (0.0, 0.1),
                 primary_limits: tuple[float, float] = (0.0, 0.04),
                 mimic_velocity: float = 0.2, mimic: str | None = None,
                 extra: str = "") -> str:
    """The test robot's URDF; ``mimic`` replaces the ``<mimic>`` element."""
    tag = (f'<mimic joint="finger_joint1" multiplier="{multiplier}" offset="{offset}"/>'
           if mimic is None else mimic)
    lo, hi = primary_limits
    mlo, mhi = mimic_limits
    return f"""<?xml version="1.0"?>
<robot name="gripper_arm">
  <link name="base">{_box((0.1, 0.1, 0.04), "0 0 -0.05")}</link>
  <link name="link1">{_box((0.04, 0.04, 0.3), "0 0 0.2")}</link>
  <link name="hand">{_box((0.03, 0.06, 0.02))}</link>
  <link name="finger_left">{_box(FINGER)}</link>
  <link name="finger_right">{_box(FINGER)}</link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="link1"/>
    <origin xyz="0 0 {SHOULDER_Z}"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="10" velocity="2"/></joint>
  <joint name="elbow" type="revolute"><parent link="link1"/><child link="hand"/>
    <origin xyz="0 0 {ELBOW_Z}"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="10" velocity="2"/></joint>
  <joint name="finger_joint1" type="prismatic"><parent link="hand"/>
    <child link="finger_left"/><origin xyz="0 {FINGER_Y} {FINGER_Z}"/><axis xyz="0 1 0"/>
    <limit lower="{lo}" upper="{hi}" effort="5" velocity="0.2"/></joint>
  <joint name="finger_joint2" type="prismatic"><parent link="hand"/>
    <child link="finger_right"/><origin xyz="0 {-FINGER_Y} {FINGER_Z}"/><axis xyz="0 -1 0"/>
    <limit lower="{mlo}" upper="{mhi}" effort="5" velocity="{mimic_velocity}"/>{tag}</joint>
  {extra}
</robot>
"""


def _load(tmp_path: Path, text: str, name: str = "gripper.urdf") -> Robot:
    path = tmp_path / name
    path.write_text(text)
    return load_robot_from_file(path)


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Robot:
    return _load(tmp_path_factory.mktemp("mimic"), gripper_urdf())


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _right_finger_pose(q: np.ndarray, multiplier: float = M, offset: float = O) -> np.ndarray:
    """World pose (4, 4) of finger_right by hand: base -> Rz(q0) at z=SHOULDER_Z ->
    Ry(q1) at z=ELBOW_Z -> (0, -FINGER_Y, FINGER_Z) + (m q2 + o) along -y."""
    R = _rz(q[0]) @ _ry(q[1])
    hand = np.array([0.0, 0.0, SHOULDER_Z]) + _rz(q[0]) @ np.array([0.0, 0.0, ELBOW_Z])
    slide = multiplier * q[2] + offset
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = hand + R @ np.array([0.0, -FINGER_Y - slide, FINGER_Z])
    return T


# --- DoFs, names, limits ----------------------------------------------------------------

def test_mimic_joint_is_no_dof(robot: Robot) -> None:
    assert robot.n_dofs == 3
    assert robot.joint_names == ("shoulder", "elbow", "finger_joint1")
    assert robot.model.nq == robot.model.nv == 3
    assert robot.mimic_joints == (MimicJoint("finger_joint2", "finger_joint1", 2, M, O,
                                             "prismatic", 0.0, 0.1),)
    assert robot.q_min.shape == robot.q_max.shape == robot.v_max.shape == (3,)
    np.testing.assert_array_equal(robot.q_min, [-2.0, -2.0, 0.0])
    np.testing.assert_array_equal(robot.q_max, [2.0, 2.0, 0.04])  # (mimic within [0, 0.1])
    # the mimic's velocity limit 0.2 bounds the primary to 0.2 / 1.5
    np.testing.assert_allclose(robot.v_max, [2.0, 2.0, 0.2 / M], rtol=1e-15)
    np.testing.assert_array_equal(robot.tau_max, [10.0, 10.0, 5.0])
    assert robot.random_configurations(5, np.random.default_rng(0)).shape == (5, 3)
    assert robot.q_mid.shape == (3,)
    assert "finger_joint2" in robot.frame_names  # (its frame still exists)
    with pytest.raises(Exception, match="3"):
        robot.check_configurations(np.zeros((2, 4)))


def test_mimic_positions_follow_the_rule(robot: Robot) -> None:
    Q = robot.random_configurations(20, np.random.default_rng(1))
    np.testing.assert_allclose(robot.mimic_joints[0].positions(Q), M * Q[:, 2] + O,
                               rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    ("multiplier", "offset", "mimic_limits", "expected"),
    [(1.5, 0.01, (0.0, 0.05), (0.0, (0.05 - 0.01) / 1.5)),   # upper end clipped
     (-2.0, 0.1, (0.0, 0.08), ((0.08 - 0.1) / -2.0, 0.04)),  # m < 0: lower end clipped
     (0.5, -0.004, (0.0, 0.1), (0.008, 0.04)),               # lower end from the offset
     (1.0, 0.0, (0.0, 0.04), (0.0, 0.04))])                  # the Franka case: unchanged
def test_primary_limits_keep_the_mimic_within_its_own(
        tmp_path: Path, multiplier: float, offset: float,
        mimic_limits: tuple[float, float], expected: tuple[float, float]) -> None:
    robot = _load(tmp_path, gripper_urdf(multiplier=multiplier, offset=offset,
                                         mimic_limits=mimic_limits))
    assert (robot.q_min[2], robot.q_max[2]) == pytest.approx(expected, abs=1e-15)
    Q = robot.random_configurations(200, np.random.default_rng(2))
    q_mimic = robot.mimic_joints[0].positions(Q)
    assert np.all(q_mimic >= mimic_limits[0] - 1e-15)
    assert np.all(q_mimic <= mimic_limits[1] + 1e-15)
    np.testing.assert_allclose(robot.model.upperPositionLimit, robot.q_max)


def test_disjoint_mimic_range_is_a_model_error_naming_both(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match=r"'finger_joint2'.*'finger_joint1'"):
        _load(tmp_path, gripper_urdf(mimic_limits=(0.5, 0.6)))
    with pytest.raises(ModelError, match=r"'finger_joint2'.*'finger_joint1'"):
        _load(tmp_path, gripper_urdf(multiplier=0.0, offset=0.2))  # constant 0.2 > 0.1


# --- kinematics ---------------------------------------------------------------------------

@settings(max_examples=20, deadline=None)
@given(q0=st.floats(-2, 2), q1=st.floats(-2, 2), q2=st.floats(0, 0.04))
def test_mimic_finger_pose_is_the_hand_computed_one(robot: Robot, q0: float, q1: float,
                                                    q2: float) -> None:
    q = np.array([q0, q1, q2])
    np.testing.assert_allclose(frame_poses(robot, q[None], "finger_right")[0],
                               _right_finger_pose(q), atol=1e-12)
    # the primary finger is unaffected by the rule
    left = frame_positions(robot, q[None], "finger_left")[0]
    R = _rz(q0) @ _ry(q1)
    hand = np.array([0.0, 0.0, SHOULDER_Z]) + _rz(q0) @ np.array([0.0, 0.0, ELBOW_Z])
    np.testing.assert_allclose(left, hand + R @ np.array([0.0, FINGER_Y + q2, FINGER_Z]),
                               atol=1e-12)


def _finite_difference_jacobian(robot: Robot, q: np.ndarray, frame: str,
                                eps: float = 1e-6) -> np.ndarray:
    """(6, n) ``[dp/dq; omega/qdot]`` in world axes by central differences."""
    J = np.empty((6, robot.n_dofs))
    for c in range(robot.n_dofs):
        dq = np.zeros(robot.n_dofs)
        dq[c] = eps
        Tp, Tm = frame_poses(robot, np.stack([q + dq, q - dq]), frame)
        J[:3, c] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * eps)
        J[3:, c] = pin.log3(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * eps)
    return J


@pytest.mark.parametrize("frame", ["finger_right", "finger_left", "finger_joint2"])
def test_frame_jacobian_matches_finite_differences(robot: Robot, frame: str) -> None:
    Q = robot.random_configurations(5, np.random.default_rng(3))
    J = frame_jacobians(robot, Q, frame)
    for k, q in enumerate(Q):
        np.testing.assert_allclose(J[k], _finite_difference_jacobian(robot, q, frame),
                                   atol=1e-8)
    # the mimic finger's slide is M times the primary's: its column is M * (0, -1, 0)
    # rotated by the hand
    if frame == "finger_right":
        for k, q in enumerate(Q):
            R = _rz(q[0]) @ _ry(q[1])
            np.testing.assert_allclose(J[k, :3, 2], M * R @ [0.0, -1.0, 0.0], atol=1e-12)


def test_mimic_on_the_primary_chain_adds_to_its_column(tmp_path: Path) -> None:
    """A wrist turning at half the shoulder's angle, below the shoulder on one chain: the
    shoulder's column holds both contributions (chain rule)."""
    text = gripper_urdf().replace(
        '<joint name="elbow" type="revolute"><parent link="link1"/><child link="hand"/>\n'
        f'    <origin xyz="0 0 {ELBOW_Z}"/><axis xyz="0 1 0"/>\n'
        '    <limit lower="-2" upper="2" effort="10" velocity="2"/></joint>',
        '<joint name="elbow" type="revolute"><parent link="link1"/><child link="hand"/>\n'
        f'    <origin xyz="0 0 {ELBOW_Z}"/><axis xyz="0 0 1"/>\n'
        '    <limit lower="-2" upper="2" effort="10" velocity="2"/>'
        '<mimic joint="shoulder" multiplier="0.5" offset="0.2"/></joint>')
    robot = _load(tmp_path, text)
    assert robot.joint_names == ("shoulder", "finger_joint1")
    np.testing.assert_allclose(robot.q_min, [-2.0, 0.0])  # (0.5 q + 0.2 within [-2, 2])
    Q = robot.random_configurations(4, np.random.default_rng(4))
    J = frame_jacobians(robot, Q, "finger_right")
    for k, q in enumerate(Q):
        np.testing.assert_allclose(J[k], _finite_difference_jacobian(robot, q, "finger_right"),
                                   atol=1e-8)
        # the hand turns by q0 + (0.5 q0 + 0.2) about z
        assert J[k, 5, 0] == pytest.approx(1.5, abs=1e-12)


def test_reach_holds_the_mimic_finger(robot: Robot) -> None:
    reach = compute_reach(robot, "finger_right")
    assert np.isfinite(reach.radius)
    Q = robot.random_configurations(2000, np.random.default_rng(5))
    d = np.linalg.norm(frame_positions(robot, Q, "finger_right") - reach.center, axis=1)
    assert d.max() <= reach.radius + 1e-12


def test_clik_reaches_a_mimic_finger_target(robot: Robot) -> None:
    q_goal = np.array([0.4, -0.3, 0.025])
    target = frame_positions(robot, q_goal[None], "finger_right")[0]
    result = solve_clik(robot, target, frame="finger_right", q0=np.array([0.0, 0.0, 0.01]))
    assert result.success and result.q.shape == (3,)
    assert np.all(result.q >= robot.q_min) and np.all(result.q <= robot.q_max)
    np.testing.assert_allclose(frame_positions(robot, result.q[None], "finger_right")[0],
                               target, atol=1e-6)


# --- collision geometry -------------------------------------------------------------------

#: A ball beside the mimic finger's outer face (y = -FINGER_Y - (M q2 + O) - 0.005 at
#: shoulder = elbow = 0): touching when that face reaches the ball's surface.
BALL_Y, BALL_R = -0.09, 0.01
HAND_Z = SHOULDER_Z + ELBOW_Z + FINGER_Z


def _ball_scene() -> Scene:
    T = np.eye(4)
    T[:3, 3] = [0.0, BALL_Y, HAND_Z]
    return Scene((Obstacle.sphere("ball", BALL_R, pose=T),))


@pytest.mark.parametrize("backend", ["coal", "fcl"])
def test_mimic_finger_collides_exactly_when_the_rule_says(robot: Robot, backend: str) -> None:
    q2 = np.linspace(0.0, 0.04, 33)
    Q = np.column_stack([np.zeros_like(q2), np.zeros_like(q2), q2])
    report = check_trajectory(robot, _ball_scene(), Q, backend=backend)
    gap = (BALL_Y + BALL_R) - (-FINGER_Y - (M * q2 + O) - FINGER[1] / 2)  # > 0: overlap
    decided = np.abs(gap) > 1e-6
    np.testing.assert_array_equal(report.in_collision[decided], gap[decided] > 0)
    assert report.in_collision.any() and not report.in_collision.all()
    names = [tuple(p) for p in report.pairs.names]
    column = names.index(("finger_right_0", "ball"))
    np.testing.assert_array_equal(report.pair_collision[decided, column], gap[decided] > 0)
    left = names.index(("finger_left_0", "ball"))
    assert not report.pair_collision[:, left].any()
    if backend == "coal":  # (exact distances)
        np.testing.assert_allclose(report.distance[:, column], -gap, atol=1e-9)


def test_distance_jacobians_match_finite_differences(robot: Robot) -> None:
    """Obstacle pairs and the self pair of the two fingers (both move with the primary's
    column: the primary on one side, the mimic on the other)."""
    T = np.eye(4)
    T[:3, 3] = [0.03, -0.12, 0.5]
    scene = Scene((Obstacle.sphere("ball", 0.01, pose=T),))
    Q = robot.random_configurations(3, np.random.default_rng(6))
    result = distance_jacobians(robot, scene, Q, select="all", self_collision=True)
    eps = 1e-6
    for c in range(robot.n_dofs):
        dq = np.zeros(robot.n_dofs)
        dq[c] = eps
        up = check_trajectory(robot, scene, Q + dq, self_collision=True).distance
        down = check_trajectory(robot, scene, Q - dq, self_collision=True).distance
        np.testing.assert_allclose(result.jacobian[:, :, c], (up - down) / (2 * eps),
                                   atol=1e-6)
    names = [tuple(p) for p in result.pairs.names]
    fingers = names.index(("finger_left_0", "finger_right_0"))
    np.testing.assert_array_equal(result.pair_index[:, fingers], fingers)
    # the fingers' gap grows by 1 + M per unit of q2 (left +y, right -y, M times faster)
    np.testing.assert_allclose(result.jacobian[:, fingers, 2], 1.0 + M, atol=1e-9)


def test_motion_bound_holds_for_the_mimic_finger(robot: Robot) -> None:
    """No box corner moves more than ``sum_j R[g, j] |dq_j|`` along a segment."""
    rng = np.random.default_rng(7)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    objs = list(robot.collision_model.geometryObjects)
    for _ in range(5):
        Q = robot.random_configurations(2, rng)
        R = motion_bound_matrix(robot, Q)
        dq = np.abs(Q[1] - Q[0])
        data, gdata = robot.new_data()
        start = None
        worst = np.zeros(len(objs))
        for s in np.linspace(0.0, 1.0, 41):
            pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata,
                                         Q[0] + s * (Q[1] - Q[0]))
            points = np.stack([gdata.oMg[g].act(corners[k] * objs[g].geometry.halfSide)
                               for g in range(len(objs)) for k in range(8)]).reshape(-1, 8, 3)
            if start is None:
                start = points
            worst = np.maximum(worst, np.linalg.norm(points - start, axis=2).max(axis=1))
        bound = R @ dq
        assert np.all(worst <= bound + 1e-12)
        finger = robot.link_names.index("finger_right_0")
        assert bound[finger] > 0


def test_conservative_advancement_finds_fingers_passing_through_each_other(
        tmp_path: Path) -> None:
    """The right finger slides towards +y three times as fast as the left one: their boxes
    overlap in the middle of the segment q2: 0 -> 0.04, not at its ends. Both chains
    contain the primary's column (the primary on one, the mimic on the other), so the
    column must count for the pair's approach rate."""
    robot = _load(tmp_path, gripper_urdf(multiplier=-3.0, offset=0.0,
                                         mimic_limits=(-0.2, 0.2), mimic_velocity=1.0))
    Q = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.04]])
    empty = Scene(())
    ends = check_trajectory(robot, empty, Q, self_collision=True)
    assert not ends.in_collision.any()
    # centres 2 FINGER_Y - 2 q2 apart: the 0.01 boxes touch at q2 = 0.015 (s = 0.375);
    # conservative advancement stops within the tolerance before (2 x 1e-3 / 0.08 in s),
    # the Cartesian sub-steps at the first sample after
    for resolution, (low, high) in ((SweptResolution(contact_tolerance=1e-3), (0.36, 0.375)),
                                    (SweptResolution(max_cartesian_step=0.002), (0.375, 0.4))):
        report = check_trajectory(robot, empty, Q, self_collision=True,
                                  swept_resolution=resolution)
        assert report.swept is not None and report.swept.collision[0]
        assert low - 1e-9 <= report.swept.first_contact[0] <= high + 1e-9


def test_robot_clearance_counts_the_primary_for_a_finger_pair(tmp_path: Path) -> None:
    """The constrained planner's clearance rows bound a pair's approach rate as the swept
    checks do: the primary's column moves both fingers (one through the mimic rule), so
    it counts for the finger pair (a zero rate would certify a grid whose fingers pass
    through each other between phases)."""
    from promplan.solvers.constrained.robot_clearance import RobotClearance
    from promplan.solvers.promp import fit_promp

    robot = _load(tmp_path, gripper_urdf(multiplier=-3.0, offset=0.0,
                                         mimic_limits=(-0.2, 0.2), mimic_velocity=1.0))
    t = np.linspace(0.0, 1.0, 30)
    demos = [np.stack([0.1 * np.sin(t + k), 0.2 * t, 0.01 + 0.001 * k * t], 1)
             for k in range(5)]
    promp = fit_promp(demos, 4).promp
    clearance = RobotClearance(promp, robot, Scene(()), np.linspace(0.0, 1.0, 8),
                               self_collision=True)
    names = [tuple(sorted(pair)) for pair in clearance.pair_names]
    row = names.index(tuple(sorted(("finger_left_0", "finger_right_0"))))
    rates = clearance._pair_rates()
    assert rates is not None
    levers = motion_bound_matrix(robot)
    geoms = [g.name for g in robot.collision_model.geometryObjects]
    a, b = geoms.index("finger_left_0"), geoms.index("finger_right_0")
    finger = robot.joint_names.index("finger_joint1")
    assert rates[row, finger] == pytest.approx(levers[a, finger] + levers[b, finger])
    assert rates[row, finger] > 0


# --- errors and file handling -------------------------------------------------------------

@pytest.mark.parametrize(("mimic", "message"), [
    ('<mimic joint="nope"/>', r"'finger_joint2' mimics joint 'nope', which is not a joint"),
    ('<mimic joint="fixed_tip"/>', r"'finger_joint2' mimics the fixed joint 'fixed_tip'"),
    ('<mimic multiplier="2"/>', r"'finger_joint2' has a <mimic> without a 'joint'"),
    ('<mimic joint="finger_joint1" multiplier="fast"/>', r"multiplier='fast'"),
    ('<mimic joint="finger_joint1" offset="nan"/>', r"offset='nan'"),
])
def test_bad_mimic_is_a_model_error(tmp_path: Path, mimic: str, message: str) -> None:
    tip = ('<link name="tip"/><joint name="fixed_tip" type="fixed"><parent link="hand"/>'
           '<child link="tip"/></joint>')
    with pytest.raises(ModelError, match=message):
        _load(tmp_path, gripper_urdf(mimic=mimic, extra=tip))


def test_mimic_of_a_mimic_is_a_model_error(tmp_path: Path) -> None:
    third = ('<link name="finger_third"/><joint name="finger_joint3" type="prismatic">'
             '<parent link="hand"/><child link="finger_third"/><axis xyz="1 0 0"/>'
             '<limit lower="-1" upper="1" effort="1" velocity="1"/>'
             '<mimic joint="finger_joint2" multiplier="2" offset="0.1"/></joint>')
    with pytest.raises(ModelError, match=r"'finger_joint3' mimics joint 'finger_joint2', "
                       r"which itself mimics 'finger_joint1'.*multiplier 3 and offset 0.12"):
        _load(tmp_path, gripper_urdf(extra=third))


def test_mimic_on_a_fixed_joint_is_a_model_error(tmp_path: Path) -> None:
    tip = ('<link name="tip"/><joint name="fixed_tip" type="fixed"><parent link="hand"/>'
           '<child link="tip"/><mimic joint="elbow"/></joint>')
    with pytest.raises(ModelError, match=r"fixed joint 'fixed_tip' has a <mimic>"):
        _load(tmp_path, gripper_urdf(extra=tip))


def test_mimic_before_its_primary_is_a_model_error(tmp_path: Path) -> None:
    """Pinocchio adds a link's child joints by name: 'a_follower' before 'finger_joint1'."""
    text = gripper_urdf().replace('"finger_joint2"', '"a_follower"')
    with pytest.raises(ModelError, match=r"'a_follower' comes before its primary "
                       r"'finger_joint1'"):
        _load(tmp_path, text)


def test_inverted_mimic_limits_are_a_model_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match=r"joint 'finger_joint2': lower 0.1 > upper 0"):
        _load(tmp_path, gripper_urdf(mimic_limits=(0.1, 0.0)))


def test_transmission_joint_elements_are_not_joints(tmp_path: Path) -> None:
    """A ``<transmission>`` names its joint with a ``<joint>`` element (no type)."""
    transmission = ('<transmission name="t1"><type>transmission_interface/'
                    'SimpleTransmission</type><joint name="finger_joint1"><hardwareInterface>'
                    'EffortJointInterface</hardwareInterface></joint></transmission>')
    robot = _load(tmp_path, gripper_urdf(extra=transmission))
    assert robot.n_dofs == 3


def test_revolute_mimic_of_a_prismatic_primary(tmp_path: Path) -> None:
    """A hinge turning by ``-20 q + 0.3`` [rad] with a slide's q [m]: its own type counts
    (a revolute lever arm in the motion bound), its Jacobian column is the chain rule."""
    text = gripper_urdf(mimic=(
        '<mimic joint="finger_joint1" multiplier="-20" offset="0.3"/>'), mimic_limits=(-1, 1))
    text = text.replace('type="prismatic"><parent link="hand"/>\n    <child link="finger_right"/>',
                        'type="revolute"><parent link="hand"/>\n    <child link="finger_right"/>')
    robot = _load(tmp_path, text)
    assert robot.mimic_joints[0].kind == "revolute"
    np.testing.assert_allclose([robot.q_min[2], robot.q_max[2]], [0.0, 0.04])  # |-0.5| <= 1
    Q = robot.random_configurations(3, np.random.default_rng(8))
    J = frame_jacobians(robot, Q, "finger_right")
    for k, q in enumerate(Q):
        np.testing.assert_allclose(J[k], _finite_difference_jacobian(robot, q, "finger_right"),
                                   atol=1e-7)
        assert np.linalg.norm(J[k, 3:, 2]) == pytest.approx(20.0, abs=1e-9)
    R = motion_bound_matrix(robot, Q)
    finger = robot.link_names.index("finger_right_0")
    extent = np.linalg.norm(np.array(FINGER) / 2)  # the box's corner from its centre
    assert R[finger, 2] >= 20.0 * extent
