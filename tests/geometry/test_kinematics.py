"""Batched kinematics: poses and Jacobians of any frame, Jacobians against finite differences."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.errors import InvalidInputError
from promplan.geometry.kinematics import frame_jacobians, frame_poses, frame_positions
from promplan.geometry.robot import Robot, load_robot

ROBOTS = {name: load_robot(name) for name in ("arm7", "bimanual14")}
H = 1e-6


def _fd_jacobian(robot: Robot, q: np.ndarray, frame: str) -> np.ndarray:
    """(6, n) world-aligned Jacobian by central differences of poses."""
    n = robot.n_dofs
    steps = np.eye(n) * H
    plus = frame_poses(robot, q + steps, frame)
    minus = frame_poses(robot, q - steps, frame)
    J = np.empty((6, n))
    J[:3] = ((plus[:, :3, 3] - minus[:, :3, 3]) / (2 * H)).T
    for i in range(n):
        J[3:, i] = pin.log3(plus[i, :3, :3] @ minus[i, :3, :3].T) / (2 * H)
    return J


@settings(max_examples=15, deadline=None)
@given(name=st.sampled_from(sorted(ROBOTS)), seed=st.integers(0, 2**31 - 1),
       frame_index=st.integers(0, 10_000))
def test_jacobians_match_finite_differences(name: str, seed: int, frame_index: int) -> None:
    robot = ROBOTS[name]
    rng = np.random.default_rng(seed)
    frame = robot.frame_names[frame_index % len(robot.frame_names)]
    Q = robot.random_configurations(2, rng)
    J = frame_jacobians(robot, Q, frame)
    Jw = frame_jacobians(robot, Q, frame, reference="world")
    Jl = frame_jacobians(robot, Q, frame, reference="local")
    T = frame_poses(robot, Q, frame)
    assert J.shape == (2, 6, robot.n_dofs)
    for k in range(2):
        np.testing.assert_allclose(J[k], _fd_jacobian(robot, Q[k], frame), atol=1e-7)
        R, p = T[k, :3, :3], T[k, :3, 3]
        # local axes: rotate both rows; world: spatial velocity at the world origin
        np.testing.assert_allclose(Jl[k, :3], R.T @ J[k, :3], atol=1e-12)
        np.testing.assert_allclose(Jl[k, 3:], R.T @ J[k, 3:], atol=1e-12)
        np.testing.assert_allclose(Jw[k, 3:], J[k, 3:], atol=1e-12)
        np.testing.assert_allclose(Jw[k, :3], J[k, :3] + np.cross(p, J[k, 3:].T).T, atol=1e-12)


def test_poses_and_positions_agree_with_pinocchio() -> None:
    robot = ROBOTS["bimanual14"]
    Q = robot.random_configurations(5, np.random.default_rng(1))
    data = robot.model.createData()
    for frame in robot.end_effectors:
        T = frame_poses(robot, Q, frame)
        P = frame_positions(robot, Q, frame)
        assert T.shape == (5, 4, 4) and P.shape == (5, 3)
        np.testing.assert_allclose(T[:, :3, 3], P, atol=0)
        np.testing.assert_allclose(T[:, 3], np.tile([0, 0, 0, 1.0], (5, 1)))
        fid = robot.frame_id(frame)
        for k in range(5):
            pin.framesForwardKinematics(robot.model, data, Q[k])
            np.testing.assert_allclose(T[k], data.oMf[fid].homogeneous, atol=1e-14)
    # the default frame is the end effector; the two arms' end effectors differ
    np.testing.assert_array_equal(frame_positions(robot, Q), frame_positions(robot, Q, "left_ee"))
    assert not np.allclose(frame_positions(robot, Q, "left_ee"),
                           frame_positions(robot, Q, "right_ee"))


def test_arm_reach_and_straight_pose() -> None:
    robot = ROBOTS["arm7"]
    p = frame_positions(robot, np.zeros((1, 7)))[0]
    np.testing.assert_allclose(p[:2], 0.0, atol=1e-15)
    assert 1.2 < p[2] < 1.4  # fully stretched up: base + ~1 m of arm
    P = frame_positions(robot, robot.random_configurations(200, np.random.default_rng(2)))
    assert np.linalg.norm(P - [0, 0, 0.34], axis=1).max() <= p[2] - 0.34 + 1e-12


def test_empty_trajectory() -> None:
    robot = ROBOTS["arm7"]
    assert frame_poses(robot, np.zeros((0, 7))).shape == (0, 4, 4)
    assert frame_jacobians(robot, np.zeros((0, 7))).shape == (0, 6, 7)


@pytest.mark.parametrize("fn", [frame_poses, frame_positions, frame_jacobians])
def test_bad_inputs_are_clear_errors(fn: Callable[..., np.ndarray]) -> None:
    robot = ROBOTS["arm7"]
    Q = np.zeros((3, 7))
    Q[1, 2] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        fn(robot, Q)
    with pytest.raises(InvalidInputError, match=r"\(\*, 7\)"):
        fn(robot, np.zeros(7))
    with pytest.raises(InvalidInputError, match=r"\(\*, 7\)"):
        fn(robot, np.zeros((4, 6)))
    with pytest.raises(InvalidInputError, match=r"'link7'.*'ee'"):
        fn(robot, np.zeros((1, 7)), "gripper")


def test_unknown_reference_lists_choices() -> None:
    with pytest.raises(InvalidInputError, match="local_world_aligned"):
        frame_jacobians(ROBOTS["arm7"], np.zeros((1, 7)), reference="global")
