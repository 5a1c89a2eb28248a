"""Jacobians of the closest-point distances with respect to the joints.

For a pair with robot witness point p_a on geometry a (parent joint j_a), other witness
point p_b (on an obstacle, or on robot geometry b for a self pair) and unit normal n from
b to a, the signed distance is locally ``d = n . (p_a - p_b)`` and, with the witness
points held fixed on their links (the envelope theorem of the closest-point problem),

    d d / dq = n^T (J_p(p_a) - J_p(p_b)),   J_p(p) = J_v,j - [p - o_j]_x J_w,j

where ``J_v,j, J_w,j`` are the linear and angular rows of joint j's Jacobian in the
LOCAL_WORLD_ALIGNED frame (velocity of the point at the joint origin o_j, world axes).
So ``n^T J_p(p) = n^T J_v,j + ((p - o_j) x n)^T J_w,j``; obstacles have J = 0. It is
computed from the WORLD-frame Jacobian of the whole tree (one Pinocchio call per
waypoint) as ``(n^T J_0 + (p x n)^T J_w) S_j`` (see :func:`point_distance_gradients`).
The gradient is exact where the closest points move smoothly (distinct, non-parallel
features); at ties between features it is one element of the subdifferential.

Only the (waypoint, pair) entries that need a gradient have to be computed (the
``computed`` mask; ``CollisionChecker.distance_jacobians`` with a boolean ``select``):
each entry is evaluated on its own, so a computed entry does not depend on which others
are computed with it.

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
    """Pair columns ``(N, K)``: the closest pair (K=1), all (K=P), or per geometry: for
    each moving robot geometry ``pairs.per_geometry[c]``, the closest of every pair it
    belongs to, obstacle or self pair, on either side (K = len(pairs.per_geometry))."""
    N, P = distance.shape
    if select == "all":
        out: npt.NDArray[np.int64] = np.broadcast_to(np.arange(P), (N, P)).copy()
        return out
    if select == "closest":
        return np.argmin(distance, axis=1)[:, None].astype(np.int64) if P else \
            np.zeros((N, 0), np.int64)
    owners = pairs.per_geometry
    cols = np.empty((N, len(owners)), dtype=np.int64)
    for c, g in enumerate(owners):
        members = pairs.member_columns(int(g))
        cols[:, c] = members[np.argmin(distance[:, members], axis=1)]
    return cols


def _support_columns(robot: Robot) -> FloatArray:
    """(njoints, n_ext) 1.0 where column c of the tree Jacobian (:func:`_world_jacobians`)
    belongs to a joint on the path from the universe to joint j (``model.supports[j]``),
    else 0.0; row 0 (the universe) is 0."""
    model = robot.model
    out = np.zeros((int(model.njoints), int(model.nvExtended)))
    for j in range(1, int(model.njoints)):
        for i in model.supports[j]:
            if i > 0:
                joint = model.joints[i]
                out[j, joint.idx_vExtended:joint.idx_vExtended + joint.nvExtended] = 1.0
    return out


def _velocity_columns(robot: Robot) -> npt.NDArray[np.int64] | None:
    """(n_ext,) velocity index of each tree-Jacobian column, None when they are the same.

    A mimic joint (URDF ``<mimic>``, Pinocchio ``JointModelMimic``) has a tree-Jacobian
    column of its own (``idx_vExtended``: its motion axis times the multiplier) but no
    velocity: its column adds to its primary's (``idx_v``), the chain rule of
    ``q_mimic = m q_primary + o``.
    """
    model = robot.model
    if int(model.nvExtended) == int(model.nv):
        return None
    out = np.empty(int(model.nvExtended), dtype=np.int64)
    for j in range(1, int(model.njoints)):
        joint = model.joints[j]
        out[joint.idx_vExtended:joint.idx_vExtended + joint.nvExtended] = (
            joint.idx_v + np.arange(joint.nvExtended))
    return out


def _world_jacobians(robot: Robot, Q: FloatArray, rows: npt.NDArray[np.int64]) -> FloatArray:
    """(m, 6, n_ext) WORLD-frame Jacobians of the whole kinematic tree at ``Q[rows[k]]``.

    Pinocchio's ``computeJointJacobians`` fills every joint's columns at once: column c
    is joint c's motion axis as a spatial velocity at the WORLD origin (linear rows:
    velocity of the point at the origin, angular rows: angular velocity). A mimic joint
    has a column of its own (n_ext = ``model.nvExtended`` > n; :func:`_velocity_columns`).
    """
    import pinocchio as pin

    model = robot.model
    data = model.createData()
    J = np.empty((rows.size, 6, int(model.nvExtended)))
    shape = J.shape[1:]
    for k, i in enumerate(rows):
        # (a 1-DoF model's 6 x 1 Jacobian comes back as a (6,) vector)
        J[k] = np.reshape(pin.computeJointJacobians(model, data, Q[i]), shape)
    return J


def point_distance_gradients(robot: Robot, Q: FloatArray, pairs: PairTable,
                             arrays: DistanceArrays, columns: npt.NDArray[np.int64],
                             computed: npt.NDArray[np.bool_] | None = None,
                             ) -> FloatArray:
    """``d distance / dq (N, K, n)`` [m/rad] for the pair columns ``columns (N, K)``.

    ``arrays`` must hold witness points and normals (``witnesses=True``).
    ``computed (N, K)`` bool (None: every entry): the entries whose gradient is
    computed; the others are exactly 0. A computed entry whose normal is undefined (NaN:
    on ``"fcl"`` an exactly touching pair without a contact point) gets a NaN row, never
    a silent zero.

    With the WORLD-frame tree Jacobian (linear rows J_0: velocity of the point at the
    world origin, angular rows J_w), the velocity of a point p on joint j's body is
    ``(J_0 - [p]_x J_w) S_j`` (S_j keeps the columns of j's supporting joints), so

        n^T J_p(p) = (n^T J_0 + (p x n)^T J_w) S_j,

    the module formula with the lever about the world origin instead of o_j (equal
    up to round-off; no per-joint Jacobian or placement is fetched). Each entry is
    computed on its own from its waypoint's tree Jacobian, its witness point and
    normal, so a computed entry is bitwise the same whatever else is computed (or
    selected) with it.
    """
    if arrays.point_robot is None or arrays.point_other is None or arrays.normal is None:
        raise InvalidInputError("arrays", "DistanceArrays with witness points and normals",
                                "witnesses=False arrays")
    N, K = columns.shape
    out: FloatArray = np.zeros((N, K, Q.shape[1]))
    if computed is None:
        row, entry = np.divmod(np.arange(N * K), K)
    else:
        row, entry = np.nonzero(computed)
    if row.size == 0:
        return out
    objs = list(robot.collision_model.geometryObjects)
    parent = np.array([int(o.parentJoint) for o in objs], dtype=np.int64)
    support = _support_columns(robot)
    G = pairs.n_robot_geoms
    col = columns[row, entry]
    second = pairs.second[col]
    jb = np.where(second < G, parent[np.minimum(second, G - 1)], 0)
    waypoints, at = np.unique(row, return_inverse=True)
    J = _world_jacobians(robot, Q, waypoints)  # (m, 6, n), one per waypoint
    J_rows = [np.ascontiguousarray(J[:, c]) for c in range(6)]  # (m, n) each
    n = arrays.normal[row, col]  # (k, 3); a NaN (undefined) normal gives a NaN gradient

    def grad(point: FloatArray, normal: FloatArray, at: npt.NDArray[np.int64],
             joint: npt.NDArray[np.int64]) -> FloatArray:
        """``(n^T J_0 + (p x n)^T J_w) S_j`` per entry (k, n_ext): elementwise products
        summed in a fixed order (no gather of whole (6, n) Jacobians, and an entry's
        result does not depend on the batch)."""
        u = np.concatenate([normal.T, np.cross(point, normal).T])  # (6, k)
        g: FloatArray = u[0][:, None] * np.take(J_rows[0], at, axis=0)
        for c in range(1, 6):
            g += u[c][:, None] * np.take(J_rows[c], at, axis=0)
        g *= support[joint]
        return g

    g = grad(arrays.point_robot[row, col], n, at, parent[pairs.first[col]])
    moving = np.flatnonzero(jb > 0)  # the other geometry is a link (a self pair)
    if moving.size:  # (an obstacle's witness point does not move)
        g[moving] -= grad(arrays.point_other[row[moving], col[moving]], n[moving],
                          at[moving], jb[moving])
    columns_v = _velocity_columns(robot)
    if columns_v is not None:  # (mimic joints: fold their columns into their primaries')
        folded = np.zeros((g.shape[0], out.shape[2]))
        for c, v in enumerate(columns_v):
            folded[:, v] += g[:, c]
        g = folded
    out[row, entry] = g
    return out
