"""Forward kinematics batched over joint trajectories (Pinocchio).

Every function takes a joint trajectory ``Q : (N, n)`` (N waypoints, n = ``robot.n_dofs``),
validates it once (shape, finite values) and returns one result per waypoint. Frames are
named (``robot.frame_names``: bodies, joints, sites such as ``"ee"``); an unknown name is an
:class:`~promplan.errors.InvalidInputError` listing the valid ones, and a name several frames
share (a body and its joint) is resolved by :meth:`~promplan.geometry.robot.Robot.frame_id`
(site, then body, then joint, then fixed joint).

Jacobians map joint velocities to the frame's spatial velocity, linear rows first:
``[v; omega] = J(q) qdot`` with ``J : (6, n)``. ``reference`` picks the frame the velocity is
expressed in: ``"local_world_aligned"`` (origin at the frame, axes of the world: the
derivative of the world position), ``"world"`` (Pinocchio's spatial velocity at the world
origin) or ``"local"`` (the frame's own axes).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from promplan.geometry.robot import Robot
from promplan.validation import FloatArray, check_choice

__all__ = ["REFERENCES", "FramePosition", "Reach", "compute_reach", "frame_jacobians",
           "frame_poses", "frame_positions", "jacobian_from_pinocchio"]

REFERENCES = {
    "local_world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
    "world": pin.ReferenceFrame.WORLD,
    "local": pin.ReferenceFrame.LOCAL,
}


def jacobian_from_pinocchio(J: Any, n: int) -> FloatArray:
    """A Pinocchio frame or joint Jacobian as a ``(6, n)`` array.

    Pinocchio returns the 6 x 1 Jacobian of a 1-DoF model as a ``(6,)`` vector; every
    reader of its Jacobians goes through this function so the column axis is kept.

    Parameters
    ----------
    J : (6, n) or (6,) when n == 1
        ``computeFrameJacobian`` / ``getFrameJacobian`` / ``computeJointJacobians`` output.
    n : int
        Number of velocity columns (``model.nv``, or ``model.nvExtended`` for the joint
        Jacobians of a model with mimic joints).
    """
    out: FloatArray = np.reshape(np.asarray(J, dtype=float), (6, n))
    return out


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
    n = robot.n_dofs
    out = np.empty((Q.shape[0], 6, n))
    for k, q in enumerate(Q):
        out[k] = jacobian_from_pinocchio(pin.computeFrameJacobian(model, data, q, fid, ref), n)
    return out

class FramePosition:
    """Position and position Jacobian of one frame at single configurations, with one
    Pinocchio data reused across calls (iterative solvers call it many times; the
    batched functions above create a data per call).

    Parameters
    ----------
    robot : Robot
    frame : str, optional
        Frame name (default ``robot.end_effector``).
    """

    def __init__(self, robot: Robot, frame: str | None = None) -> None:
        self.model = robot.model
        self.data = self.model.createData()
        self.fid = robot.frame_id(robot.end_effector if frame is None else frame)

    def __call__(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(p (3,) [m], dp/dq (3, n))`` at one configuration q (n,) [rad], world axes."""
        J = jacobian_from_pinocchio(
            pin.computeFrameJacobian(self.model, self.data, q, self.fid,
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED), self.model.nv)
        pin.updateFramePlacement(self.model, self.data, self.fid)
        return np.array(self.data.oMf[self.fid].translation), J[:3]


#: Pinocchio's 1-DoF joints that turn about their origin / slide along an axis.
_REVOLUTE = frozenset({"JointModelRX", "JointModelRY", "JointModelRZ",
                       "JointModelRevoluteUnaligned"})
_AXES = {"JointModelRX": np.array([1.0, 0.0, 0.0]), "JointModelRY": np.array([0.0, 1.0, 0.0]),
         "JointModelRZ": np.array([0.0, 0.0, 1.0])}
_PRISMATIC = frozenset({"JointModelPX", "JointModelPY", "JointModelPZ",
                        "JointModelPrismaticUnaligned"})


class Reach(NamedTuple):
    """A ball that holds every position a frame can take, whatever the configuration.

    Attributes
    ----------
    center : (3,) [m]
        World position of the first moving joint's origin (at q = 0 for a prismatic
        joint: a mimic one then sits at its offset), or the frame's own position when
        no joint moves it.
    radius : float [m]
        Bound on ``|p_frame(q) - center|`` over every q within the position limits
        (``inf`` when a prismatic joint of the chain has no finite limit).
    """

    center: FloatArray
    radius: float

    def excess(self, position: Any) -> float:
        """``|position - center| - radius`` [m]: > 0 proves ``position`` unreachable."""
        return float(np.linalg.norm(np.asarray(position, dtype=float) - self.center)
                     - self.radius)


def compute_reach(robot: Robot, frame: str | None = None) -> Reach:
    """The reach ball of a frame: a bound from the kinematic chain's geometry alone.

    A revolute joint turns everything after it about its own axis, so the distance
    between two consecutive joint origins (the translation of the child's placement in
    its parent joint) never changes; a prismatic joint adds at most its largest |limit|.
    By the triangle inequality the frame stays within the sum of those lengths, and of
    the frame's offset from its joint, of the last joint origin no joint before it can
    move (the first joint's, or one further down on the axes of the revolute joints
    before it: e.g. an arm's shoulder above its base joint).

    Parameters
    ----------
    robot : Robot
    frame : str, optional
        Frame name (default ``robot.end_effector``).

    A URDF mimic joint counts as its own type (a prismatic one with its largest
    ``|m q_primary + o|`` within the primary's limits, or ``|m q_primary|`` when it is the
    centre's joint: the centre is where it sits at q = 0, at its offset o).

    Returns
    -------
    Reach
        ``radius`` is ``inf`` if a joint of the chain is neither revolute nor prismatic
        with finite limits (no bound then).
    """
    fid = robot.frame_id(robot.end_effector if frame is None else frame)
    model = robot.model
    f = model.frames[fid]
    chain = []
    j = int(f.parentJoint)
    while j > 0:
        chain.append(j)
        j = int(model.parents[j])
    chain.reverse()
    if not chain:  # fixed to the world: its placement is the world pose
        return Reach(np.array(f.placement.translation, dtype=float), 0.0)
    kinds = [model.joints[j].shortname() for j in chain]
    fixed = 0  # chain index of the last joint origin that no motion moves
    while fixed + 1 < len(chain):
        axis = _AXES.get(kinds[fixed])
        t = np.asarray(model.jointPlacements[chain[fixed + 1]].translation, dtype=float)
        if axis is None or np.linalg.norm(np.cross(axis, t)) > 1e-12 * (1.0 + np.linalg.norm(t)):
            break
        fixed += 1
    radius = float(np.linalg.norm(f.placement.translation))
    mimics = {mj.name: mj for mj in robot.mimic_joints}
    for k in range(fixed, len(chain)):
        if k > fixed:
            radius += float(np.linalg.norm(model.jointPlacements[chain[k]].translation))
        mimic = mimics.get(str(model.names[chain[k]]))
        if mimic is not None:  # (q = m q_primary + o)
            if mimic.kind == "prismatic":
                i = mimic.primary_index
                lo, hi = float(model.lowerPositionLimit[i]), float(model.upperPositionLimit[i])
                # the centre joint's origin is taken where it sits at q = 0, i.e. at
                # the offset o: its stroke from there is |m| |q_primary|; a later
                # joint's stroke from its own origin is |m q_primary + o|
                o = 0.0 if k == fixed else mimic.offset
                radius += max(abs(mimic.multiplier * lo + o), abs(mimic.multiplier * hi + o))
        elif kinds[k] in _PRISMATIC:
            i = model.joints[chain[k]].idx_q
            radius += max(abs(float(model.lowerPositionLimit[i])),
                          abs(float(model.upperPositionLimit[i])))  # (inf: no bound)
        elif kinds[k] not in _REVOLUTE:
            radius = np.inf  # (helical and other joints: no bound derived)
    data = model.createData()
    pin.forwardKinematics(model, data, np.zeros(model.nq))  # (that origin: any q)
    return Reach(np.array(data.oMi[chain[fixed]].translation, dtype=float), radius)
