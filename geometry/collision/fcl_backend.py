"""The second backend: python-fcl (the design card's FCL binding).

Robot geometry placements come from Pinocchio (``updateGeometryPlacements``); every pair
is one ``fcl.collide`` / ``fcl.distance`` call from Python (python-fcl has no batched pair
loop), with a FRESH ``DistanceResult`` per query (a reused one keeps the smallest distance
ever seen). The yes/no fast path culls obstacle pairs with FCL's dynamic AABB tree
manager. Measured limits (architecture.md): GJK distance errors up to about 2e-3 m;
penetration involving a mesh gives an inexact depth and no normal (NaN); python-fcl 0.7
crashes on distance queries with half-spaces, so those raise
:class:`~promplan.errors.SolverError` (collision flags with half-spaces work).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from promplan.errors import SolverError
from promplan.geometry.collision.backend import CollisionBackend, register_backend
from promplan.geometry.collision.pairs import PairTable
from promplan.geometry.collision.results import DistanceArrays
from promplan.geometry.collision.shapes import fcl_geometry, fcl_geometry_from_coal
from promplan.geometry.scene import Scene
from promplan.validation import FloatArray

if TYPE_CHECKING:
    from promplan.geometry.robot import Robot

__all__ = ["FclBackend"]


@register_backend
class FclBackend(CollisionBackend):
    """python-fcl, one Python call per pair query."""

    name = "fcl"

    def __init__(self, robot: Robot, scene: Scene, pairs: PairTable) -> None:
        super().__init__(robot, scene, pairs)
        import fcl
        import pinocchio as pin

        self._fcl = fcl
        self._pin = pin
        G = pairs.n_robot_geoms
        objs = list(robot.collision_model.geometryObjects)
        self._used = sorted({int(i) for i in pairs.first} | {int(j) for j in pairs.second
                                                              if j < G})
        self._objects: dict[int, Any] = {
            i: fcl.CollisionObject(fcl_geometry_from_coal(objs[i].name, objs[i].geometry))
            for i in self._used
        }
        for k, ob in enumerate(scene.obstacles):
            self._objects[G + k] = fcl.CollisionObject(
                fcl_geometry(ob), fcl.Transform(np.array(ob.pose[:3, :3]),
                                                np.array(ob.pose[:3, 3])))
        self._mesh_second = np.array(
            [j >= G and scene.obstacles[j - G].shape == "mesh"
             and not scene.obstacles[j - G].convex for j in pairs.second], dtype=bool)
        self._halfspace = [
            scene.obstacles[j - G].name for j in pairs.second
            if j >= G and scene.obstacles[j - G].shape == "halfspace"
        ]
        self._data = robot.model.createData()
        self._gdata = pin.GeometryData(robot.collision_model)
        self._pair_list = [(int(i), int(j)) for i, j in zip(pairs.first, pairs.second,
                                                            strict=True)]
        self._obs_manager = fcl.DynamicAABBTreeCollisionManager()
        self._obs_manager.registerObjects([self._objects[G + k] for k in range(len(scene))])
        self._obs_manager.setup()
        self._moving = sorted({int(i) for i in pairs.first[: pairs.n_obstacle_pairs]})
        self._robot_manager = fcl.DynamicAABBTreeCollisionManager()
        self._robot_manager.registerObjects([self._objects[i] for i in self._moving])
        self._robot_manager.setup()

    def _place(self, q: FloatArray) -> None:
        pin, fcl = self._pin, self._fcl
        pin.forwardKinematics(self.robot.model, self._data, q)
        pin.updateGeometryPlacements(self.robot.model, self._data, self.robot.collision_model,
                                     self._gdata)
        oMg = self._gdata.oMg
        for i in self._used:
            M = oMg[i]
            self._objects[i].setTransform(fcl.Transform(M.rotation, M.translation))

    def waypoint_collisions(self, Q: FloatArray) -> npt.NDArray[np.bool_]:
        """(N,) flags: AABB-tree culling for obstacle pairs, pair loop for self pairs."""
        fcl = self._fcl
        out = np.zeros(Q.shape[0], dtype=bool)
        if len(self.pairs) == 0:
            return out
        n_obs = self.pairs.n_obstacle_pairs
        for i, q in enumerate(Q):
            self._place(q)
            if n_obs:
                self._robot_manager.update()
                cdata = fcl.CollisionData(request=fcl.CollisionRequest())
                self._robot_manager.collide(self._obs_manager, cdata,
                                            fcl.defaultCollisionCallback)
                if cdata.result.is_collision:
                    out[i] = True
                    continue
            out[i] = any(self._collide(a, b) for a, b in self._pair_list[n_obs:])
        return out

    def _collide(self, a: int, b: int) -> bool:
        fcl = self._fcl
        return bool(fcl.collide(self._objects[a], self._objects[b], fcl.CollisionRequest(),
                                fcl.CollisionResult()))

    def pair_collisions(self, Q: FloatArray) -> npt.NDArray[np.bool_]:
        """(N, P) flags, one ``fcl.collide`` per pair."""
        out = np.zeros((Q.shape[0], len(self.pairs)), dtype=bool)
        for i, q in enumerate(Q):
            self._place(q)
            out[i] = [self._collide(a, b) for a, b in self._pair_list]
        return out

    def distances(self, Q: FloatArray, *, witnesses: bool = True) -> DistanceArrays:
        """Signed distances (N, P), fresh ``DistanceResult`` per query."""
        if self._halfspace:
            raise SolverError(
                f"the 'fcl' backend cannot compute distances to half-space obstacles "
                f"{sorted(set(self._halfspace))} (python-fcl 0.7 crashes on them); use "
                "backend='coal' or a large box"
            )
        fcl = self._fcl
        N, P = Q.shape[0], len(self.pairs)
        dist = np.empty((N, P))
        p1 = np.empty((N, P, 3))
        p2 = np.empty((N, P, 3))
        req = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
        for i, q in enumerate(Q):
            self._place(q)
            for k, (a, b) in enumerate(self._pair_list):
                res = fcl.DistanceResult()
                fcl.distance(self._objects[a], self._objects[b], req, res)
                dist[i, k] = res.min_distance
                p1[i, k], p2[i, k] = res.nearest_points
        # shape-vs-BVH queries come back with the two points swapped (python-fcl 0.7)
        swap = self._mesh_second
        if np.any(swap):
            p1[:, swap], p2[:, swap] = p2[:, swap].copy(), p1[:, swap].copy()
        if not witnesses:
            return DistanceArrays(dist, None, None, None)
        # normal from the other geometry to the robot: (p_robot - p_other) / d
        with np.errstate(divide="ignore", invalid="ignore"):
            gap = p1 - p2
            normal = gap / dist[..., None]
            norm = np.linalg.norm(normal, axis=-1, keepdims=True)
            normal = np.where(np.abs(norm - 1.0) < 1e-3, normal / norm, np.nan)
        return DistanceArrays(dist, p1, p2, normal)
