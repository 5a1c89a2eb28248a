"""Forward kinematics batched over joint trajectories (Pinocchio).

Every function takes a joint trajectory ``Q : (N, n)`` (N waypoints, n = ``robot.n_dofs``),
validates it once (shape, finite values) and returns one result per waypoint. Frames are
named (``robot.frame_names``: bodies, joints, sites such as ``"ee"``); an unknown name is an
:class:`~promplan.errors.InvalidInputError` listing the valid ones.

Jacobians map joint velocities to the frame's spatial velocity, linear rows first:
``[v; omega] = J(q) qdot`` with ``J : (6, n)``. ``reference`` picks the frame the velocity is
expressed in: ``"local_world_aligned"`` (origin at the frame, axes of the world: the
derivative of the world position), ``"world"`` (Pinocchio's spatial velocity at the world
origin) or ``"local"`` (the frame's own axes).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from promplan.geometry.robot import Robot
from promplan.validation import FloatArray, check_choice

__all__ = ["REFERENCES", "frame_jacobians", "frame_poses", "frame_positions"]

REFERENCES = {
    "local_world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
    "world": pin.ReferenceFrame.WORLD,
    "local": pin.ReferenceFrame.LOCAL,
}


def frame_poses(robot: Robot, Q: Any, frame: str | None = None) -> FloatArray:
    """World poses of one frame along a joint trajectory.

    Parameters
    ----------
    robot : Robot
    Q : (N, n) [rad]
        Joint trajectory.
    frame : str, optional
        Frame name (default ``robot.end_effector``).

    Returns
    -------
    (N, 4, 4)
        Homogeneous transforms ``T_world_frame`` [m].
    """
    Q = robot.check_configurations(Q)
    fid = robot.frame_id(robot.end_effector if frame is None else frame)
    model = robot.model
    data = model.createData()
    out = np.empty((Q.shape[0], 4, 4))
    for k, q in enumerate(Q):
        pin.forwardKinematics(model, data, q)
        out[k] = pin.updateFramePlacement(model, data, fid).homogeneous
    return out


def frame_positions(robot: Robot, Q: Any, frame: str | None = None) -> FloatArray:
    """World positions ``(N, 3)`` [m] of one frame along a joint trajectory ``Q (N, n)``."""
    out: FloatArray = np.ascontiguousarray(frame_poses(robot, Q, frame)[:, :3, 3])
    return out


def frame_jacobians(
    robot: Robot,
    Q: Any,
    frame: str | None = None,
    *,
    reference: str = "local_world_aligned",
) -> FloatArray:
    """Frame Jacobians along a joint trajectory.

    Parameters
    ----------
    robot : Robot
    Q : (N, n) [rad]
        Joint trajectory.
    frame : str, optional
        Frame name (default ``robot.end_effector``).
    reference : {"local_world_aligned", "world", "local"}
        Frame the velocity is expressed in (see the module docstring).

    Returns
    -------
    (N, 6, n)
        ``J[k]`` maps qdot [rad/s] to ``[v (m/s); omega (rad/s)]`` at waypoint k.
    """
    Q = robot.check_configurations(Q)
    fid = robot.frame_id(robot.end_effector if frame is None else frame)
    ref = REFERENCES[check_choice("reference", reference, tuple(REFERENCES))]
    model = robot.model
    data = model.createData()
    out = np.empty((Q.shape[0], 6, robot.n_dofs))
    for k, q in enumerate(Q):
        out[k] = pin.computeFrameJacobian(model, data, q, fid, ref)
    return out
