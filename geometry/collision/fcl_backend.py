"""The second backend: python-fcl (the design card's FCL binding).

Robot geometry placements come from Pinocchio (``updateGeometryPlacements``); every pair
is one ``fcl.collide`` / ``fcl.distance`` call from Python (python-fcl has no batched pair
loop), with a FRESH ``DistanceResult`` per query (a reused one keeps the smallest distance
ever seen). The yes/no fast path culls obstacle pairs with FCL's dynamic AABB tree
manager; half-spaces stay out of that manager (their infinite AABB makes python-fcl 0.7's
``DynamicAABBTreeCollisionManager.setup()`` segfault as soon as a second obstacle is
registered) and are tested pair by pair. Measured limits (architecture.md): GJK
distance errors up to about 2e-3 m; python-fcl 0.7 crashes on distance queries with
half-spaces, so those raise :class:`~promplan.errors.InvalidInputError` on ``backend``
(a request error: the combination is unsupported; collision flags with half-spaces work).

A robot **sphere** against a non-convex mesh (a BVH) is queried as its centre point (a
zero-radius sphere): python-fcl 0.7's sphere-vs-BVH distance returns a denormal
(``8e-323``) instead of a negative value when they intersect, and the nearest points in
the two objects' LOCAL frames when apart (measured: witnesses 2.7 m off, no normal). The
point's distance ``d0`` to the triangles is exact, and its nearest point (given in the
mesh's frame, mapped to the world) is checked against ``d0``; then ``d = d0 - r``,
``normal = (c - p_mesh) / d0``, ``p_robot = c - r normal``, exact whether the sphere is
apart or crosses the surface (the deepest per-triangle depth). A point query that fails
that check (the centre exactly on the surface, where python-fcl 0.7 returns ``6e-323``)
goes to coal's centre-point query, and if that has no direction either (d0 = 0), to
coal's sphere query (below).

Any other robot geometry **penetrating** a non-convex mesh gets coal's BVH query (the
coal backend's signed distance, witness points and normal): python-fcl 0.7 has no
correct shape-vs-BVH penetration. Its signed-distance EPA returns two equal witness
points (no normal: 127 of 150 penetrating arm7 entries had a NaN normal and a zero
Jacobian) and a depth that was a triangle's own depth for only 18 of 39 penetrating
pairs (the others up to 0.15 m deeper than every triangle's); its contact query's
per-triangle depths (libccd's MPR) differed from the triangles' by up to 0.28 m with
normals up to 1.4 off (GST_INDEP: negative depths), and its contact normal for
shape-vs-BVH points the wrong way (from the mesh to the shape).

A robot **cylinder** penetrating a non-convex mesh keeps coal's triangle (the first
penetrating triangle of its BVH traversal, the one whose depth the coal backend reports)
but not coal's depth: coal 3.0.3's cylinder-vs-triangle EPA failed on 34 of 2194
penetrating poses against a torus (EPA ``FallBack``: the distance ``-DBL_MAX`` =
-1.8e308, NaN witnesses) and silently overstated the depth on 14 of 223 more (a push
along the cylinder's axis, up to 0.34 m for a 0.007 m overlap), while its capsule and
box depths were right. The cylinder-triangle signed distance is computed here
(:func:`cylinder_triangle_distance`): ``d = -min_u h(u)`` over unit directions ``u``
with ``h(u) = u.c + l |u.a| + r |u - (u.a) a| - min_i u.v_i`` (the support function of
the Minkowski difference cylinder - triangle: the overlap along ``u``; its minimum is
the penetration depth, minus the distance when apart). ``h`` is smooth but on the
great circles ``u.a = 0`` and ``u . e_k = 0`` (edge ``e_k``) and at ``+-a``, so its
minimum is one of the closed-form stationary points (the axis, the triangle normal,
``a x e_k``, the rim points facing the origin, the side stationary points on
``u.a = 0``) or a 1-D minimum on one of the three great circles ``u . e_k = 0``
(sampled, then refined on nested grids); every candidate is a real separating
direction, so the answer is never shallower than the true depth, and it equals a
brute-force minimisation to 1e-14 m (1 ms per penetrating entry; coal's answer is kept
apart, where its GJK distance is exact). The coal backend reports the same depth
(:mod:`promplan.geometry.collision.cylinder_depth`, where the function lives).

Every coal distance the backend uses is checked: a non-finite value or coal's failure
sentinel (``-DBL_MAX``) raises :class:`~promplan.errors.SolverError` naming the pair
(never returned as a distance).

A robot **mesh link** (loaded as its convex hull, a coal ``Convex``) is an
``fcl.Convex`` of the same hull: apart, python-fcl's GJK distance; in penetration, coal's
query (python-fcl's contact depth of a 1 cm ball inside a box link was 0.044-0.10 m
against the true 0.035 m), except against a cylinder (a robot cylinder or a cylinder
obstacle), where coal's EPA fails as above (a box link against a cylinder obstacle: 21
of 907 penetrating poses -DBL_MAX, 2 more overstated) and python-fcl's signed-distance
EPA was right (170 of 170 to 7.6e-7 m, those 23 included): python-fcl's query, as for
primitives.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from promplan.errors import InvalidInputError, SolverError
from promplan.geometry.collision.backend import CollisionBackend, register_backend
from promplan.geometry.collision.coal_backend import (
    FAILED,
    centre_point_distance,
    distance_request,
    sphere_from_centre,
)
from promplan.geometry.collision.cylinder_depth import cylinder_triangle_distance
from promplan.geometry.collision.pairs import PairTable
from promplan.geometry.collision.results import DistanceArrays
from promplan.geometry.collision.shapes import (
    coal_geometry,
    fcl_geometry,
    fcl_geometry_from_coal,
)
from promplan.geometry.scene import Scene
from promplan.validation import FloatArray

if TYPE_CHECKING:
    from promplan.geometry.robot import Robot

__all__ = ["SHALLOW", "FclBackend", "cylinder_triangle_distance"]

#: Penetration depth [m] below which the contact query's depth is kept (python-fcl's
#: signed-distance EPA aborts the process at depths around 1e-9 m; measured: no abort
#: from 2e-8 m on).
SHALLOW = 1e-6

_NO_NORMAL = np.full(3, np.nan)
"""The normal of an entry whose normal comes from its witness points (or is undefined)."""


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
        self._unsigned = fcl.DistanceRequest(enable_nearest_points=True)
        self._signed = fcl.DistanceRequest(enable_nearest_points=True,
                                           enable_signed_distance=True)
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
        import coal

        # a robot sphere against a non-convex mesh: queried as its centre point (module text)
        self._sphere_mesh = np.array(
            [bool(m) and isinstance(objs[int(i)].geometry, coal.Sphere)
             for i, m in zip(pairs.first, self._mesh_second, strict=True)], dtype=bool)
        self._points: dict[int, Any] = {
            int(i): fcl.CollisionObject(fcl.Sphere(0.0))
            for i in np.unique(pairs.first[self._sphere_mesh])}
        self._robot_radius = {i: float(objs[i].geometry.radius) for i in self._points}
        # coal's exact BVH query, where python-fcl has no correct one (module text)
        self._coal = coal
        self._coal_request = distance_request()
        self._coal_robot = {i: objs[i].geometry for i in self._used}
        self._coal_mesh: dict[int, tuple[Any, Any]] = {}
        self._mesh_pose: dict[int, tuple[FloatArray, FloatArray]] = {}
        for j in np.unique(pairs.second[self._mesh_second]):
            ob = scene.obstacles[int(j) - G]
            rotation = np.array(ob.pose[:3, :3], dtype=float)
            translation = np.array(ob.pose[:3, 3], dtype=float)
            self._coal_mesh[int(j)] = (coal_geometry(ob),
                                       coal.Transform3s(rotation, translation))
            self._mesh_pose[int(j)] = (rotation, translation)
        # robot cylinders against non-convex meshes: coal's triangle, the depth computed
        # here (module text); the meshes' triangles (F, 3, 3) in the world
        self._cylinder_mesh = np.array(
            [bool(m) and isinstance(objs[int(i)].geometry, coal.Cylinder)
             for i, m in zip(pairs.first, self._mesh_second, strict=True)], dtype=bool)
        self._cylinders = {int(i): (float(objs[int(i)].geometry.radius),
                                    float(objs[int(i)].geometry.halfLength))
                           for i in np.unique(pairs.first[self._cylinder_mesh])}
        self._triangles: dict[int, FloatArray] = {}
        for j in np.unique(pairs.second[self._cylinder_mesh]):
            ob = scene.obstacles[int(j) - G]
            rotation, translation = self._mesh_pose[int(j)]
            V = np.asarray(ob.vertices, dtype=float) @ rotation.T + translation
            self._triangles[int(j)] = V[np.asarray(ob.faces, dtype=np.int64)]
        self._names = [obj.name for obj in objs] + [f"obstacle/{ob.name}"
                                                      for ob in scene.obstacles]
        # pairs with a convex mesh robot link: coal's query in penetration, unless the
        # other side is a cylinder: python-fcl's then (module text)
        def is_a(kind: type, j: int, shape: str = "") -> bool:
            return (isinstance(objs[j].geometry, kind) if j < G
                    else scene.obstacles[j - G].shape == shape)

        self._convex_pair = np.array(
            [(is_a(coal.ConvexBase, int(i)) or is_a(coal.ConvexBase, int(j)))
             and not (is_a(coal.Cylinder, int(i)) or is_a(coal.Cylinder, int(j), "cylinder"))
             for i, j in zip(pairs.first, pairs.second, strict=True)], dtype=bool)
        for j in np.unique(pairs.second[self._convex_pair]):
            if j >= G and int(j) not in self._coal_mesh:
                ob = scene.obstacles[int(j) - G]
                self._coal_mesh[int(j)] = (coal_geometry(ob), coal.Transform3s(
                    np.array(ob.pose[:3, :3], dtype=float),
                    np.array(ob.pose[:3, 3], dtype=float)))
        # pairs whose penetration depth FCL's contact query gives exactly (a sphere
        # obstacle), where its signed-distance EPA is slow or wrong deep inside
        self._sphere_second = np.array(
            [j >= G and scene.obstacles[j - G].shape == "sphere" for j in pairs.second],
            dtype=bool)
        # centre [m] and radius [m] of each pair's sphere obstacle (NaN for other pairs)
        self._sphere_centre = np.full((len(pairs), 3), np.nan)
        self._sphere_radius = np.full(len(pairs), np.nan)
        for col in np.flatnonzero(self._sphere_second):
            sphere = scene.obstacles[int(pairs.second[col]) - G]
            self._sphere_centre[col] = sphere.pose[:3, 3]
            self._sphere_radius[col] = float(sphere.radius)  # type: ignore[arg-type]
        self._halfspace = [
            scene.obstacles[j - G].name for j in pairs.second
            if j >= G and scene.obstacles[j - G].shape == "halfspace"
        ]
        self._data = robot.model.createData()
        self._gdata = pin.GeometryData(robot.collision_model)
        self._pair_list = [(int(i), int(j)) for i, j in zip(pairs.first, pairs.second,
                                                            strict=True)]
        # half-spaces (infinite AABB) never enter a broadphase manager: setup() of a tree
        # holding one and any other object segfaults (python-fcl 0.7)
        bounded = [k for k, ob in enumerate(scene.obstacles) if ob.shape != "halfspace"]
        self._halfspace_pairs = [
            (int(i), int(j)) for i, j in zip(pairs.first[: pairs.n_obstacle_pairs],
                                             pairs.second[: pairs.n_obstacle_pairs],
                                             strict=True)
            if scene.obstacles[j - G].shape == "halfspace"]
        self._obs_manager = fcl.DynamicAABBTreeCollisionManager()
        self._obs_manager.registerObjects([self._objects[G + k] for k in bounded])
        self._obs_manager.setup()
        self._has_bounded = bool(bounded)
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
        for i, point in self._points.items():
            point.setTransform(fcl.Transform(oMg[i].translation))

    def _waypoint_collisions(self, Q: FloatArray) -> npt.NDArray[np.bool_]:
        """(N,) flags: AABB-tree culling for bounded obstacles, a pair loop for
        half-space and self pairs."""
        fcl = self._fcl
        out = np.zeros(Q.shape[0], dtype=bool)
        if len(self.pairs) == 0:
            return out
        n_obs = self.pairs.n_obstacle_pairs
        rest = self._halfspace_pairs + self._pair_list[n_obs:]
        for i, q in enumerate(Q):
            self._place(q)
            if n_obs and self._has_bounded:
                self._robot_manager.update()
                cdata = fcl.CollisionData(request=fcl.CollisionRequest())
                self._robot_manager.collide(self._obs_manager, cdata,
                                            fcl.defaultCollisionCallback)
                if cdata.result.is_collision:
                    out[i] = True
                    continue
            out[i] = any(self._collide(a, b) for a, b in rest)
        return out

    def _collide(self, a: int, b: int) -> bool:
        fcl = self._fcl
        return bool(fcl.collide(self._objects[a], self._objects[b], fcl.CollisionRequest(),
                                fcl.CollisionResult()))

    def _penetration(self, a: int, b: int, res: Any
                     ) -> tuple[float, FloatArray, FloatArray, FloatArray]:
        """``(-depth, p_robot, p_other, normal)`` of a touching or penetrating pair from
        FCL's contact (its normal ``n`` points from ``a`` to ``b``: the witnesses are
        ``c +- n depth / 2`` around the contact point ``c``, the normal from the other
        geometry to the robot ``-n``); a touching pair without a contact is 0 apart with
        a NaN normal."""
        fcl = self._fcl
        out = fcl.CollisionResult()
        fcl.collide(self._objects[a], self._objects[b],
                    fcl.CollisionRequest(enable_contact=True, num_max_contacts=1), out)
        if not out.contacts:
            point = np.asarray(res.nearest_points[0], dtype=float)
            return 0.0, point, point.copy(), np.full(3, np.nan)
        c = out.contacts[0]
        depth = max(float(c.penetration_depth), 0.0)
        n = np.asarray(c.normal, dtype=float)
        n = n / np.linalg.norm(n) if np.linalg.norm(n) > 0 else np.full(3, np.nan)
        pos = np.asarray(c.pos, dtype=float)
        return -depth, pos + 0.5 * depth * n, pos - 0.5 * depth * n, -n

    def _sphere_witnesses(self, k: int, distance: float, normal: FloatArray,
                          p_robot: FloatArray, p_other: FloatArray) -> None:
        """Witness points of pair ``k`` (a sphere obstacle) touching or penetrating, from
        the geometry, written into ``p_robot`` and ``p_other`` (3,) [m].

        FCL's contact point is not the midpoint of the two deepest points (its
        ``c +- n depth / 2`` were shifted along the normal by up to 0.04 m at 0.06 m
        depth), while its depth and normal are exact. The sphere's deepest point into the
        robot is its support point along the normal ``n`` (other -> robot),
        ``p_other = centre + R n``, and ``p_robot = p_other + d n`` (d <= 0): the robot's
        deepest point, on its surface when d and n are exact.
        """
        if not np.all(np.isfinite(normal)):
            return
        p_other[:] = self._sphere_centre[k] + self._sphere_radius[k] * normal
        p_robot[:] = p_other + distance * normal

    def _pair_collisions(self, Q: FloatArray) -> npt.NDArray[np.bool_]:
        """(N, P) flags, one ``fcl.collide`` per pair."""
        out = np.zeros((Q.shape[0], len(self.pairs)), dtype=bool)
        for i, q in enumerate(Q):
            self._place(q)
            out[i] = [self._collide(a, b) for a, b in self._pair_list]
        return out

    def _distances(self, Q: FloatArray, *, witnesses: bool = True) -> DistanceArrays:
        """Signed distances (N, P), fresh ``DistanceResult`` per query."""
        if self._halfspace:
            raise InvalidInputError(
                "backend", "'coal' for distances to half-space obstacles (python-fcl 0.7 "
                "crashes on them; its yes/no check works), or a large box in their place",
                f"'fcl' with half-spaces {sorted(set(self._halfspace))}")
        N, P = Q.shape[0], len(self.pairs)
        dist = np.empty((N, P))
        p1 = np.empty((N, P, 3))
        p2 = np.empty((N, P, 3))
        given = np.full((N, P, 3), np.nan)  # normals (other -> robot) known from the query
        fcl, objects, req = self._fcl, self._objects, self._unsigned
        swap, special = self._mesh_second.tolist(), self._sphere_mesh.tolist()
        for i, q in enumerate(Q):
            self._place(q)
            for k, (a, b) in enumerate(self._pair_list):
                if not special[k]:  # the common case inline (one Python call per pair)
                    res = fcl.DistanceResult()
                    fcl.distance(objects[a], objects[b], req, res)
                    if res.min_distance > 0.0:
                        dist[i, k] = res.min_distance
                        if swap[k]:  # shape-vs-BVH points come back swapped (python-fcl 0.7)
                            p2[i, k], p1[i, k] = res.nearest_points
                        else:
                            p1[i, k], p2[i, k] = res.nearest_points
                        continue
                dist[i, k], p1[i, k], p2[i, k], given[i, k] = self._pair_distance(k, a, b)
        if not witnesses:
            return DistanceArrays(dist, None, None, None)
        # normal from the other geometry to the robot: (p_robot - p_other) / d when apart
        # (a NaN where the witnesses do not give it), unless the query gave it
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            gap = p1 - p2
            normal = gap / dist[..., None]
            norm = np.linalg.norm(normal, axis=-1, keepdims=True)
            normal = np.where(np.abs(norm - 1.0) < 1e-3, normal / norm, np.nan)
        normal = np.where(np.isfinite(given), given, normal)
        return DistanceArrays(dist, p1, p2, normal)

    def _pair_distance(self, k: int, a: int, b: int
                       ) -> tuple[float, FloatArray, FloatArray, FloatArray]:
        """``(distance, p_robot, p_other, normal)`` of pair column ``k`` (geometries
        ``a``, ``b``) at the placed configuration; a NaN normal: from the witnesses.
        (:meth:`_distances` answers separated ordinary pairs itself, the same way.)

        The unsigned (GJK) distance first. For a penetrating pair, python-fcl's signed-
        distance EPA aborts the process (an uncaught C++ std::logic_error) on nanometre
        penetrations and takes seconds (or crashes) deep inside large spheres; its contact
        query is fast there, exact for spheres, but overstates other depths by up to 40%.
        So: the contact query first; its depth is kept for sphere obstacles and depths
        below SHALLOW, else the signed-distance EPA runs. Robot spheres against
        non-convex meshes: the centre-point query; other robot geometries penetrating a
        non-convex mesh: coal's BVH query (module text).
        """
        fcl = self._fcl
        if self._sphere_mesh[k]:
            out = self._sphere_mesh_distance(a, b)
            if out is None:  # coal's centre-point query, else its sphere query
                mesh, pose = self._coal_mesh[b]
                out = centre_point_distance(np.array(self._gdata.oMg[a].translation),
                                            self._robot_radius[a], mesh, pose,
                                            self._coal_request)
            return out if out is not None else self._coal_distance(a, b)
        res = fcl.DistanceResult()
        fcl.distance(self._objects[a], self._objects[b], self._unsigned, res)
        if res.min_distance > 0.0:
            p_a, p_b = (np.array(p, dtype=float) for p in res.nearest_points)
            if self._mesh_second[k]:  # shape-vs-BVH points come back swapped (python-fcl 0.7)
                p_a, p_b = p_b, p_a
            return float(res.min_distance), p_a, p_b, _NO_NORMAL
        if self._mesh_second[k]:  # python-fcl has no correct shape-vs-BVH penetration
            d, p_robot, p_other, normal = self._coal_distance(
                a, b, cylinder=bool(self._cylinder_mesh[k]))
            # (fcl found contact: a coal distance above 0 is within the GJK tolerances;
            # kept at 0 so the flags stay those of fcl's yes/no path)
            return min(d, 0.0), p_robot, p_other, normal
        if self._convex_pair[k]:  # python-fcl's convex penetration depths are wrong
            d, p_robot, p_other, normal = self._coal_distance(a, b)
            return min(d, 0.0), p_robot, p_other, normal
        d, p_robot, p_other, normal = self._penetration(a, b, res)
        if self._sphere_second[k]:
            self._sphere_witnesses(k, d, normal, p_robot, p_other)
            return d, p_robot, p_other, normal
        if -d < SHALLOW:
            return d, p_robot, p_other, normal
        res = fcl.DistanceResult()
        fcl.distance(self._objects[a], self._objects[b], self._signed, res)
        p_a, p_b = (np.array(p, dtype=float) for p in res.nearest_points)
        if self._mesh_second[k]:
            p_a, p_b = p_b, p_a
        return float(res.min_distance), p_a, p_b, _NO_NORMAL

    def _sphere_mesh_distance(self, a: int, b: int
                              ) -> tuple[float, FloatArray, FloatArray, FloatArray] | None:
        """Robot sphere ``a`` against non-convex mesh ``b`` from its centre point's
        distance ``d0`` to the triangles (module text); None when python-fcl's answer
        fails the check ``|p_mesh - c| = d0`` (then coal answers)."""
        fcl = self._fcl
        res = fcl.DistanceResult()
        fcl.distance(self._points[a], self._objects[b], self._unsigned, res)
        d0 = float(res.min_distance)
        if not d0 > 0.0:
            return None
        centre = np.array(self._gdata.oMg[a].translation, dtype=float)
        rotation, translation = self._mesh_pose[b]
        tol = 1e-9 * (1.0 + d0)
        for raw in res.nearest_points:  # python-fcl 0.7: the first, in the mesh's frame
            raw = np.asarray(raw, dtype=float)
            for near in (rotation @ raw + translation, raw):
                if abs(float(np.linalg.norm(near - centre)) - d0) <= tol:
                    return sphere_from_centre(centre, near, d0, self._robot_radius[a])
        return None

    def _coal_distance(self, a: int, b: int, *, cylinder: bool = False
                       ) -> tuple[float, FloatArray, FloatArray, FloatArray]:
        """Robot geometry ``a`` against ``b`` (a non-convex mesh: coal's BVH query, exact
        apart, a per-triangle depth in penetration; an obstacle or another robot
        geometry of a pair with a convex mesh link: coal's GJK/EPA) by coal, the coal
        backend's answer (a fresh result, no warm start). A robot ``cylinder`` against a
        non-convex mesh in penetration: the depth of coal's triangle computed by
        :func:`cylinder_triangle_distance` (module text). SolverError, naming the pair,
        for a non-finite distance or coal's failure sentinel."""
        coal = self._coal
        M = self._gdata.oMg[a]
        if b in self._coal_mesh:
            mesh, pose = self._coal_mesh[b]
        else:  # (another robot geometry, at its placement)
            B = self._gdata.oMg[b]
            mesh, pose = self._coal_robot[b], coal.Transform3s(B.rotation, B.translation)
        res = coal.DistanceResult()
        coal.distance(self._coal_robot[a], coal.Transform3s(M.rotation, M.translation), mesh,
                      pose, self._coal_request, res)
        d = float(res.min_distance)
        if cylinder and not d > 0.0:  # (apart: coal's GJK distance is exact)
            return self._cylinder_penetration(a, b, int(res.b1))
        if not -FAILED < d < np.inf:
            raise SolverError(
                f"coal distance between {self._names[a]!r} and {self._names[b]!r} failed "
                f"(coal returned {d!r}: its GJK/EPA failure value, not a distance)")
        normal = -np.array(res.normal, dtype=float)  # coal's points robot -> other
        p_robot = np.array(res.getNearestPoint1(), dtype=float)
        return d, p_robot, p_robot - d * normal, normal

    def _cylinder_penetration(self, a: int, b: int, triangle: int
                              ) -> tuple[float, FloatArray, FloatArray, FloatArray]:
        """Robot cylinder ``a`` against triangle ``triangle`` of non-convex mesh ``b``
        (coal's first penetrating one) by :func:`cylinder_triangle_distance`."""
        triangles = self._triangles[b]
        if not 0 <= triangle < len(triangles):
            raise SolverError(
                f"coal distance between {self._names[a]!r} and {self._names[b]!r} named "
                f"no triangle of the mesh (index {triangle} of {len(triangles)})")
        M = self._gdata.oMg[a]
        radius, half_length = self._cylinders[a]
        return cylinder_triangle_distance(np.array(M.translation, dtype=float),
                                          np.array(M.rotation[:, 2], dtype=float), radius,
                                          half_length, triangles[triangle])
