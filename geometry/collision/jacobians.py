"""Jacobians of the closest-point distances with respect to the joints.

For a pair with robot witness point p_a on geometry a (parent joint j_a), other witness
point p_b (on an obstacle, or on robot geometry b for a self pair) and unit normal n from
b to a, the signed distance is locally ``d = n . (p_a - p_b)`` and, with the witness
points held fixed on their links (the envelope theorem of the closest-point problem),

    d d / dq = n^T (J_p(p_a) - J_p(p_b)),   J_p(p) = J_v,j - [p - o_j]_x J_w,j

where ``J_v,j, J_w,j`` are the linear and angular rows of joint j's Jacobian in the
LOCAL_WORLD_ALIGNED frame (velocity of the point at the joint origin o_j, world axes).
So ``n^T J_p(p) = n^T J_v,j + ((p - o_j) x n)^T J_w,j``; obstacles have J = 0. The
gradient is exact where the closest points move smoothly (distinct, non-parallel
features); at ties between features it is one element of the subdifferential.

This is the gradient behind math.md's linearised obstacle clearance (constrained
conditioning): with q = Phi_t^T w, ``d(w) ~ d(w_k) + n^T J_p Phi_t^T (w - w_k) >= d_safe``.
math.md writes the constant term as ``n^T p(w_k)``; that equals the signed distance only
when measured from the obstacle's witness point, ``n^T (p_robot - p_other)``, so use the
distance returned here as the constant.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from promplan.errors import InvalidInputError
from promplan.geometry.collision.pairs import PairTable
from promplan.geometry.collision.results import DistanceArrays
from promplan.validation import FloatArray

if TYPE_CHECKING:
    from promplan.geometry.robot import Robot

__all__ = ["SELECTIONS", "point_distance_gradients", "select_pairs"]

SELECTIONS: tuple[str, ...] = ("closest", "per_geometry", "all")
"""Which pairs :func:`promplan.geometry.collision.distance_jacobians` returns."""


def select_pairs(distance: FloatArray, pairs: PairTable, select: str) -> npt.NDArray[np.int64]:
    """Pair columns ``(N, K)``: the closest pair (K=1), the closest per robot geometry, or all."""
    N, P = distance.shape
    if select == "all":
        out: npt.NDArray[np.int64] = np.broadcast_to(np.arange(P), (N, P)).copy()
        return out
    if select == "closest":
        return np.argmin(distance, axis=1)[:, None].astype(np.int64) if P else \
            np.zeros((N, 0), np.int64)
    owners = np.unique(pairs.first)
    cols = np.empty((N, len(owners)), dtype=np.int64)
    for c, g in enumerate(owners):
        members = np.flatnonzero(pairs.first == g)
        cols[:, c] = members[np.argmin(distance[:, members], axis=1)]
    return cols


def _joint_jacobians(robot: Robot, Q: FloatArray, joints: npt.NDArray[np.int64],
                     ) -> tuple[FloatArray, FloatArray]:
    """(N, njoints, 6, n) LOCAL_WORLD_ALIGNED joint Jacobians and (N, njoints, 3) origins.

    Only the listed joints are filled; all others (and the universe, 0) stay zero.
    """
    import pinocchio as pin

    model = robot.model
    data = model.createData()
    N = Q.shape[0]
    J = np.zeros((N, model.njoints, 6, model.nv))
    origin = np.zeros((N, model.njoints, 3))
    used = [int(j) for j in joints if j > 0]
    frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for i, q in enumerate(Q):
        pin.computeJointJacobians(model, data, q)
        for j in used:
            # (a 1-DoF model's 6 x 1 Jacobian comes back as a (6,) vector)
            J[i, j] = np.reshape(pin.getJointJacobian(model, data, j, frame), (6, model.nv))
            origin[i, j] = data.oMi[j].translation
    return J, origin


def point_distance_gradients(robot: Robot, Q: FloatArray, pairs: PairTable,
                             arrays: DistanceArrays, columns: npt.NDArray[np.int64],
                             ) -> FloatArray:
    """``d distance / dq (N, K, n)`` for the pair columns ``columns (N, K)``.

    ``arrays`` must hold witness points and normals (``witnesses=True``).
    """
    if arrays.point_robot is None or arrays.point_other is None or arrays.normal is None:
        raise InvalidInputError("arrays", "DistanceArrays with witness points and normals",
                                "witnesses=False arrays")
    objs = list(robot.collision_model.geometryObjects)
    parent = np.array([int(o.parentJoint) for o in objs], dtype=np.int64)
    G = pairs.n_robot_geoms
    ja = parent[pairs.first]
    jb = np.where(pairs.second < G, parent[np.minimum(pairs.second, G - 1)], 0)
    J, origin = _joint_jacobians(robot, Q, np.unique(np.concatenate([ja, jb])))
    rows = np.arange(Q.shape[0])[:, None]
    n = arrays.normal[rows, columns]  # (N, K, 3)
    n = np.nan_to_num(n)

    def grad(point: FloatArray, joint: npt.NDArray[np.int64]) -> FloatArray:
        Jj = J[rows, joint]  # (N, K, 6, n)
        lever = point - origin[rows, joint]
        out: FloatArray = (np.einsum("nkc,nkcq->nkq", n, Jj[:, :, :3])
                           + np.einsum("nkc,nkcq->nkq", np.cross(lever, n), Jj[:, :, 3:]))
        return out

    g = grad(arrays.point_robot[rows, columns], ja[columns])
    g = g - grad(arrays.point_other[rows, columns], jb[columns])
    return g
