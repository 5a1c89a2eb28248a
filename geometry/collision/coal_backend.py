"""The default backend: coal through Pinocchio's GeometryModel.

The robot's capsules and the scene's obstacles (attached to the universe joint) live in
one ``pinocchio.GeometryModel`` with the pairs of the
:class:`~promplan.geometry.collision.pairs.PairTable`; ``pin.computeCollisions`` /
``pin.computeDistances`` run the pair loop in C++ per configuration, and the yes/no fast
path runs the whole batch in C++ (``pin.computeCollisionsInParallel``), by default
through a pool of dynamic-AABB-tree broadphase managers (culls far pairs: 4x faster with
a 1k-triangle mesh in the scene, no slower without; set ``broadphase = False`` for the
plain ``GeometryPool`` pair loop). Distances are exact signed distances on primitives and
convex meshes (negative = penetration depth); a non-convex mesh gives exact separation
distances and a per-triangle depth (a geometry wholly inside a closed one is made a
penetration by :mod:`promplan.geometry.collision.containment`). No broadphase manager
is used for distances (coal's report a wrong minimum, coal PR #885).

Every collision request of the yes/no paths has ``enable_contact = True``: with
Pinocchio's default request (``enable_contact = False``), coal 3.0.3's ``collide`` reports
NO collision for a capsule deep inside a box when the capsule's axis lies within about
1e-3 m of the box's centre axis (measured: 358 of 721 yaws missed on the axis, 716 of 721
at 1e-9 to 1e-6 m off it, a 0.11 m deep penetration), so the yes/no answer disagreed with
the signed distance. With the contact request, coal runs the full GJK/EPA and the flags
equal ``distance <= 0``.

A robot sphere penetrating a non-convex mesh is redone from its centre point: coal's
sphere-vs-BVH depth was off by up to 4.2e-4 m at 1e-3 m depth (its normal by 0.06 at
0.02 m), while the centre's distance ``d0`` to the triangles is exact (3.8e-16 m):
``d = d0 - r``, ``normal = (c - p_mesh) / d0``, ``p_robot = c - r normal`` (the sign was
already right, so the yes/no paths still agree).

A pair with a **cylinder** (a robot cylinder or a cylinder obstacle, against a box,
sphere, capsule, cylinder, convex mesh or non-convex mesh) in penetration is redone by
:mod:`promplan.geometry.collision.cylinder_depth`: coal 3.0.3's GJK/EPA for a cylinder
in penetration sometimes fails (EPA ``FallBack``: the distance ``-DBL_MAX`` = -1.8e308
with NaN witnesses) or silently overstates the depth (a push along the cylinder's axis:
0.34 m reported for a 0.007 m overlap). Measured with coal's own query (seeded poses of
tests/geometry/test_coal_cylinder_depth.py, 400 per pair; in parentheses: of 60
penetrating poses, overstated by more than 1e-6 m): a cylinder probe against a box 1
(0), a sphere 0 (1), a capsule 0 (0), a cylinder 5 (2), a convex mesh 4 (0); a box probe
against a cylinder 3 (0), a capsule 0 (1), a sphere 0 (0), a box mesh link 2 (0); a
cylinder against a torus 6 of 1500 poses -1.8e308 and 26 of 408 crossing poses off its
triangle's depth; arm7 with cylinder links among two boxes and a post, 1 of the 2100
cylinder entries of 100 random waypoints -1.8e308. The support-function depth (exact:
the brute-force minimum to 1e-8 m; any error would only deepen it) replaces coal's
wherever coal's distance is not positive (against a non-convex mesh: of coal's triangle,
``res.b1``), with the witness on each surface and the unit normal in this backend's
convention; apart, coal's GJK distance is exact and kept, and pairs without a cylinder
are untouched (bitwise). Cost: about 0.3 ms per penetrating cylinder-polytope entry (one
numpy batch per pair), 2 ms per penetrating cylinder-cylinder entry. Any distance
still non-finite or coal's sentinel raises :class:`~promplan.errors.SolverError` naming
the pair (never returned).

Every request (collision and distance, here, in the containment module and the fcl
backend's coal queries) has ``gjk_tolerance = GJK_TOLERANCE`` and ``epa_tolerance =
EPA_TOLERANCE`` (1e-9): with coal's default 1e-6 a distance depended on the pair's
previous query (GJK's warm start) by up to 9.3e-7 m.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

from promplan.errors import SolverError
from promplan.geometry.collision.backend import (
    CollisionBackend,
    register_backend,
    witness_arrays,
)
from promplan.geometry.collision.cylinder_depth import (
    cylinder_cylinder_distance,
    cylinder_polytope_distances,
    polytope_features,
)
from promplan.geometry.collision.pairs import PairTable
from promplan.geometry.collision.results import DistanceArrays
from promplan.geometry.collision.shapes import coal_geometry
from promplan.geometry.scene import Scene
from promplan.validation import FloatArray

if TYPE_CHECKING:
    from promplan.geometry.robot import Robot

__all__ = [
    "EPA_TOLERANCE",
    "GJK_TOLERANCE",
    "CoalBackend",
    "build_geometry_model",
    "distance_request",
    "point_distance",
    "request_contacts",
    "tighten",
]

N_THREADS = 1
"""Threads for the batched yes/no query (the machines here share 2 cores)."""

GJK_TOLERANCE = 1e-9
"""coal's GJK tolerance for every request (coal's default 1e-6 made a distance depend on
the query before it, GJK's warm start, by up to 9.3e-7 m; at 1e-9 a capsule-box,
box-box, box-capsule or convex-mesh distance equals the cold query to 3e-16 m, at no
measurable cost; 1e-10 costs about 35% more, 1e-12 three times)."""

EPA_TOLERANCE = 1e-9
"""coal's EPA tolerance (penetration depths; the default 1e-6 left cylinder pairs
1e-6 m apart between warm and cold queries, 1e-9 m with this)."""


def build_geometry_model(robot: Robot, scene: Scene, pairs: PairTable) -> Any:
    """One ``pinocchio.GeometryModel``: robot geometries, then obstacles, then the pairs."""
    import pinocchio as pin

    gm = pin.GeometryModel()
    for obj in robot.collision_model.geometryObjects:
        gm.addGeometryObject(pin.GeometryObject(obj))
    for ob in scene.obstacles:
        placement = pin.SE3(np.array(ob.pose[:3, :3]), np.array(ob.pose[:3, 3]))
        gm.addGeometryObject(pin.GeometryObject(f"obstacle/{ob.name}", 0, 0, placement,
                                                coal_geometry(ob)))
    for i, j in zip(pairs.first, pairs.second, strict=True):
        gm.addCollisionPair(pin.CollisionPair(int(i), int(j)))
    return gm


def distance_request() -> Any:
    """A ``coal.DistanceRequest`` (with :data:`GJK_TOLERANCE`, :data:`EPA_TOLERANCE`) for
    the queries made outside Pinocchio's pair loop."""
    import coal

    request = coal.DistanceRequest()
    tighten(request)
    return request


def tighten(request: Any) -> None:
    """Set :data:`GJK_TOLERANCE` and :data:`EPA_TOLERANCE` on a coal request (distance
    or collision)."""
    request.gjk_tolerance = GJK_TOLERANCE
    request.epa_tolerance = EPA_TOLERANCE


def sphere_from_centre(centre: FloatArray, near: FloatArray, d0: float, radius: float
                       ) -> tuple[float, FloatArray, FloatArray, FloatArray]:
    """``(distance, p_robot, p_other, normal)`` of a sphere (``centre (3,)``, ``radius``
    [m]) from its centre's distance ``d0 > 0`` to a surface and nearest point ``near
    (3,)`` on it: ``d0 - r``, ``c - r n``, ``near``, ``n = (c - near) / d0`` (other ->
    robot), exact apart or crossing the surface."""
    n = (centre - near) / d0
    return d0 - radius, centre - radius * n, near, n


def centre_point_distance(centre: FloatArray, radius: float, mesh: Any, pose: Any,
                          request: Any) -> tuple[float, FloatArray, FloatArray,
                                                 FloatArray] | None:
    """A robot sphere against a coal BVH ``mesh`` at ``pose`` (``coal.Transform3s``)
    from its centre point's exact distance (:func:`sphere_from_centre`); None when the
    centre is on the surface (no direction)."""
    import coal

    res = coal.DistanceResult()
    coal.distance(_POINT, coal.Transform3s(np.eye(3), centre), mesh, pose, request, res)
    d0 = float(res.min_distance)
    if not d0 > 0.0:
        return None
    return sphere_from_centre(centre, np.array(res.getNearestPoint2(), dtype=float), d0,
                              radius)


def _point() -> Any:
    import coal

    return coal.Sphere(0.0)


_POINT = _point()


def point_distance(point: FloatArray, geometry: Any, pose: Any) -> float:
    """coal's signed distance [m] from ``point (3,)`` to ``geometry`` placed at ``pose``
    (a ``coal.Transform3s``): exact on primitives and convex meshes; from inside a
    mesh surface (a BVH) the distance to the surface, positive."""
    import coal

    res = coal.DistanceResult()
    coal.distance(_POINT, coal.Transform3s(np.eye(3), np.asarray(point, dtype=float)),
                  geometry, pose, distance_request(), res)
    return float(res.min_distance)


def request_contacts(gdata: Any) -> None:
    """Set ``enable_contact = True`` on every collision request of a ``GeometryData``,
    and :func:`tighten` its collision and distance requests.

    coal 3.0.3's boolean-only collision (``enable_contact = False``, Pinocchio's default)
    misses deep capsule-box penetrations when the capsule's axis is near the box's centre
    axis (module text); the contact request gives the same answer as the distance.
    """
    for request in gdata.collisionRequests:
        request.enable_contact = True
        tighten(request)
    for request in gdata.distanceRequests:
        tighten(request)


FAILED = 1e300
"""A coal distance below ``-FAILED`` [m] is its GJK/EPA failure sentinel (``-DBL_MAX``;
scenes are refused beyond 1e6 m, so no real distance comes near)."""


class ConvexSide(NamedTuple):
    """One geometry of a pair with a cylinder, for :mod:`.cylinder_depth` (local frame).

    ``kind``: ``"cylinder"`` (``radius``, ``half_length``, axis local z), ``"polytope"``
    (``vertices (M, 3)`` [m], ``edges (E, 3)``, ``normals (F, 3)``, inflated by a ball of
    ``radius``: a sphere is its centre, a capsule its axis segment) or ``"mesh"`` (a
    non-convex mesh: ``vertices`` are its triangles ``(F, 3, 3)`` [m] in the WORLD)."""

    kind: str
    radius: float = 0.0
    half_length: float = 0.0
    vertices: FloatArray = np.zeros((1, 3))
    edges: FloatArray = np.zeros((0, 3))
    normals: FloatArray = np.zeros((0, 3))


def convex_side(geometry: Any, obstacle: Any = None) -> ConvexSide | None:
    """The :class:`ConvexSide` of a coal ``geometry`` (``obstacle``: the scene's
    :class:`~promplan.geometry.scene.Obstacle` it was made from, for a non-convex
    mesh's triangles); None for a kind :mod:`.cylinder_depth` does not cover (a
    half-space, whose coal distance is analytic, a swept-sphere geometry)."""
    import coal

    swept = getattr(geometry, "getSweptSphereRadius", None)
    if swept is not None and float(swept()) != 0.0:
        return None
    z = np.array([[0.0, 0.0, 1.0]])
    if isinstance(geometry, coal.Cylinder):
        return ConvexSide("cylinder", float(geometry.radius), float(geometry.halfLength))
    if isinstance(geometry, coal.Sphere):
        return ConvexSide("polytope", float(geometry.radius))
    if isinstance(geometry, coal.Capsule):
        half = float(geometry.halfLength)
        return ConvexSide("polytope", float(geometry.radius), vertices=np.array(
            [[0.0, 0.0, half], [0.0, 0.0, -half]]), edges=z)
    if isinstance(geometry, coal.Box):
        corners = np.array(np.meshgrid(*([[-1.0, 1.0]] * 3))).reshape(3, -1).T
        return ConvexSide("polytope", vertices=corners * np.asarray(geometry.halfSide,
                                                                     dtype=float),
                          edges=np.eye(3), normals=np.eye(3))
    if isinstance(geometry, coal.ConvexBase):
        V, E, N = polytope_features(np.asarray(geometry.points(), dtype=float))
        return ConvexSide("polytope", vertices=V, edges=E, normals=N)
    if isinstance(geometry, coal.BVHModelBase) and obstacle is not None \
            and obstacle.shape == "mesh":
        pose = np.asarray(obstacle.pose, dtype=float)
        V = np.asarray(obstacle.vertices, dtype=float) @ pose[:3, :3].T + pose[:3, 3]
        return ConvexSide("mesh", vertices=V[np.asarray(obstacle.faces, dtype=np.int64)])
    return None


def cylinder_contacts(first: ConvexSide, second: ConvexSide, R1: FloatArray,
                      t1: FloatArray, R2: FloatArray, t2: FloatArray, hints: FloatArray,
                      triangles: npt.NDArray[np.int64]
                      ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``(distance (M,), p_first, p_second, normal second -> first (M, 3))`` of a pair
    with a cylinder (:mod:`.cylinder_depth`) at ``M`` placements ``R1, R2 (M, 3, 3)``,
    ``t1, t2 (M, 3)`` [m]; ``hints (M, 3)``: coal's normals (first -> second, may be
    NaN), ``triangles (M,)``: coal's triangle of a non-convex ``second``."""
    if first.kind != "cylinder":
        d, p2, p1, normal = cylinder_contacts(second, first, R2, t2, R1, t1, -hints,
                                              triangles)
        return d, p1, p2, -normal
    a = R1[:, :, 2]
    if second.kind == "cylinder":
        rows = [cylinder_cylinder_distance(t1[m], a[m], first.radius, first.half_length,
                                           t2[m], R2[m, :, 2], second.radius,
                                           second.half_length, hints[m])
                for m in range(len(t1))]
        return (np.array([r[0] for r in rows]), np.array([r[1] for r in rows]),
                np.array([r[2] for r in rows]), np.array([r[3] for r in rows]))
    if second.kind == "mesh":
        T = second.vertices[triangles]  # (M, 3, 3), in the world
        E = np.roll(T, -1, axis=1) - T
        return cylinder_polytope_distances(t1, a, first.radius, first.half_length, T, E,
                                           np.cross(E[:, 0], E[:, 1])[:, None])
    V = np.einsum("mij,nj->mni", R2, second.vertices) + t2[:, None]
    return cylinder_polytope_distances(
        t1, a, first.radius, first.half_length, V,
        np.einsum("mij,nj->mni", R2, second.edges),
        np.einsum("mij,nj->mni", R2, second.normals), second.radius, hints)


@register_backend
class CoalBackend(CollisionBackend):
    """coal via Pinocchio (exact signed distance; C++ pair loops)."""

    name = "coal"
    broadphase: bool = True
    """Cull pairs with coal's AABB tree in the yes/no path (never used for distances)."""

    def __init__(self, robot: Robot, scene: Scene, pairs: PairTable) -> None:
        super().__init__(robot, scene, pairs)
        import pinocchio as pin

        self._pin = pin
        self.geometry_model = build_geometry_model(robot, scene, pairs)
        self._data = robot.model.createData()
        self._gdata = pin.GeometryData(self.geometry_model)
        request_contacts(self._gdata)
        # references into the C++ result vectors: refreshed in place by every call
        self._dres = list(self._gdata.distanceResults)
        self._cres = list(self._gdata.collisionResults)
        self._pools: dict[bool, Any] = {}
        # robot spheres against non-convex meshes: coal's sphere-vs-BVH depth is off by up
        # to 4e-4 m at 1e-3 m depth (its sign is right), so a penetrating one is redone
        # from the centre point's exact distance (module text)
        import coal

        objs = list(robot.collision_model.geometryObjects)
        G = pairs.n_robot_geoms
        self._sphere_mesh: list[tuple[int, int, float, Any, Any]] = []
        for k in range(pairs.n_obstacle_pairs):
            i, j = int(pairs.first[k]), int(pairs.second[k])
            ob = scene.obstacles[j - G]
            if ob.shape == "mesh" and not ob.convex and isinstance(objs[i].geometry,
                                                                   coal.Sphere):
                placed = self.geometry_model.geometryObjects[j]
                self._sphere_mesh.append((k, i, float(objs[i].geometry.radius),
                                          placed.geometry, coal.Transform3s(
                                              placed.placement.rotation,
                                              placed.placement.translation)))
        self._request = distance_request()
        # pairs with a cylinder: coal's EPA fails or overstates their depths, so a
        # penetrating one is redone by cylinder_depth (module text)
        n_geoms = len(self.geometry_model.geometryObjects)
        sides: list[ConvexSide | None] = [
            convex_side(obj.geometry, scene.obstacles[g - G] if g >= G else None)
            for g, obj in zip(range(n_geoms), self.geometry_model.geometryObjects,
                              strict=True)]
        self._names = [obj.name for obj in self.geometry_model.geometryObjects]
        self._cylinder_pairs: list[tuple[int, int, int, ConvexSide, ConvexSide]] = []
        for k, (i, j) in enumerate(zip(pairs.first.tolist(), pairs.second.tolist(),
                                       strict=True)):
            first, second = sides[i], sides[j]
            if first is not None and second is not None and "cylinder" in (
                    first.kind, second.kind):
                self._cylinder_pairs.append((k, i, j, first, second))
        self._cylinder_columns = np.array([c[0] for c in self._cylinder_pairs],
                                          dtype=np.int64)

    def _waypoint_collisions(self, Q: FloatArray) -> npt.NDArray[np.bool_]:
        """(N,) any-pair collision per configuration, the whole batch in one C++ call."""
        return self._batch(Q, stop_in_batch=False)

    def _any_collision(self, Q: FloatArray) -> bool:
        """Yes/no for the batch; the C++ loop stops at the first colliding configuration."""
        return bool(np.any(self._batch(Q, stop_in_batch=True)))

    def _batch(self, Q: FloatArray, *, stop_in_batch: bool) -> npt.NDArray[np.bool_]:
        N = Q.shape[0]
        if N == 0 or len(self.pairs) == 0:
            return np.zeros(N, dtype=bool)
        pin = self._pin
        pool = self._pools.get(self.broadphase)
        if pool is None:
            make = (pin.BroadPhaseManagerPool_DynamicAABBTreeCollisionManager if self.broadphase
                    else pin.GeometryPool)
            pool = self._pools[self.broadphase] = make(self.robot.model, self.geometry_model,
                                                       N_THREADS)
            for gdata in pool.getGeometryDatas():
                request_contacts(gdata)
        try:
            res = pin.computeCollisionsInParallel(N_THREADS, pool, np.asfortranarray(Q.T),
                                                  True, stop_in_batch)
        except RuntimeError as exc:
            raise SolverError(f"coal batched collision check failed: {exc}") from exc
        return np.asarray(res, dtype=bool).reshape(N)

    def _pair_collisions(self, Q: FloatArray) -> npt.NDArray[np.bool_]:
        """(N, P) flags; one C++ pair loop per configuration."""
        pin, m, d, gm, gd = self._pin, self.robot.model, self._data, self.geometry_model, \
            self._gdata
        out = np.zeros((Q.shape[0], len(self.pairs)), dtype=bool)
        import coal

        res = self._cres
        is_collision = coal.CollisionResult.isCollision
        try:
            for i, q in enumerate(Q):
                if pin.computeCollisions(m, d, gm, gd, q, False):
                    out[i] = list(map(is_collision, res))
        except RuntimeError as exc:
            raise SolverError(f"coal collision check failed: {exc}") from exc
        return out

    def _distances(self, Q: FloatArray, *, witnesses: bool = True) -> DistanceArrays:
        """Signed distances (N, P); one C++ pair loop per configuration."""
        pin, m, d, gm, gd = self._pin, self.robot.model, self._data, self.geometry_model, \
            self._gdata
        import coal

        N, P = Q.shape[0], len(self.pairs)
        dist = np.empty((N, P))
        if P == 0 or N == 0:
            empty = np.empty((N, P, 3))
            return witness_arrays(dist, empty, empty) if witnesses else \
                DistanceArrays(dist, None, None, None)
        res = self._dres
        # unbound accessors: 7x faster than attribute lookup on boost.python objects
        min_distance = coal.DistanceResult.min_distance.fget
        point1 = coal.DistanceResult.getNearestPoint1
        normal = coal.DistanceResult.normal.fget
        p1: list[Any] = []
        nrm: list[Any] = []
        redone: list[tuple[int, int, FloatArray, FloatArray]] = []
        pending: list[tuple[int, int, Any, Any, FloatArray, int]] = []
        try:
            for i, q in enumerate(Q):
                pin.computeDistances(m, d, gm, gd, q)
                dist[i] = list(map(min_distance, res))
                if witnesses:  # concatenate copies now (the results are reused)
                    p1.append(np.concatenate(list(map(point1, res))))
                    nrm.append(np.concatenate(list(map(normal, res))))
                if len(self._cylinder_columns):
                    self._collect_cylinders(i, dist, pending)
                for k, g, radius, mesh, pose in self._sphere_mesh:
                    if dist[i, k] <= 0.0:
                        exact = centre_point_distance(np.array(gd.oMg[g].translation),
                                                      radius, mesh, pose, self._request)
                        if exact is not None:  # (<= 0: coal's yes/no said contact)
                            dist[i, k] = min(exact[0], 0.0)
                            redone.append((i, k, exact[1], exact[3]))
        except RuntimeError as exc:
            raise SolverError(f"coal distance computation failed: {exc}") from exc
        if pending:
            self._redo_cylinders(pending, dist, redone)
        self._check_finite(dist)
        if not witnesses:
            return DistanceArrays(dist, None, None, None)
        points = np.stack(p1).reshape(N, P, 3)
        normals = np.stack(nrm).reshape(N, P, 3)
        for i, k, p_robot, n in redone:
            points[i, k] = p_robot
            normals[i, k] = -n  # coal's convention: robot -> other
        return witness_arrays(dist, points, normals)

    def _collect_cylinders(self, i: int, dist: FloatArray,
                           pending: list[tuple[int, int, Any, Any, FloatArray, int]]
                           ) -> None:
        """Record configuration ``i``'s penetrating (or failed) cylinder-pair entries
        ``(i, t, M_first, M_second, coal's normal, coal's triangle)`` in ``pending``
        (``t``: the index in the cylinder pairs); entries apart keep coal's exact
        distance."""
        row = dist[i, self._cylinder_columns]
        todo = np.flatnonzero(~(row > 0.0))
        if len(todo) == 0:
            return
        oMg, res, pin = self._gdata.oMg, self._dres, self._pin
        for t in todo.tolist():
            k, a, b, _, _ = self._cylinder_pairs[t]
            r = res[k]
            with np.errstate(invalid="ignore"):
                hint = np.array(r.normal, dtype=float)
            # (coal 3.0.3: b1 holds the BVH's triangle, second or not)
            pending.append((i, t, pin.SE3(oMg[a]), pin.SE3(oMg[b]), hint, int(r.b1)))

    def _redo_cylinders(self, pending: list[tuple[int, int, Any, Any, FloatArray, int]],
                        dist: FloatArray,
                        redone: list[tuple[int, int, FloatArray, FloatArray]]) -> None:
        """Replace the ``pending`` entries of ``dist (N, P)`` [m] by
        :func:`cylinder_contacts`' depths (kept <= 0: coal's GJK said contact), one
        batch per pair, recording ``(i, k, p_robot, normal other -> robot)`` in
        ``redone``."""
        by_pair: dict[int, list[tuple[int, int, Any, Any, FloatArray, int]]] = {}
        for entry in pending:
            by_pair.setdefault(entry[1], []).append(entry)
        for t, entries in by_pair.items():
            k, a, b, first, second = self._cylinder_pairs[t]
            triangles = np.array([e[5] for e in entries], dtype=np.int64)
            mesh = first if first.kind == "mesh" else second
            if mesh.kind == "mesh" and not np.all((triangles >= 0)
                                                  & (triangles < len(mesh.vertices))):
                raise SolverError(
                    f"coal distance between {self._names[a]!r} and {self._names[b]!r} "
                    f"named no triangle of the mesh (indices {sorted(set(triangles))})")
            d, p_robot, _, normal = cylinder_contacts(
                first, second, np.array([e[2].rotation for e in entries]),
                np.array([e[2].translation for e in entries]),
                np.array([e[3].rotation for e in entries]),
                np.array([e[3].translation for e in entries]),
                np.array([e[4] for e in entries]), triangles)
            rows = np.array([e[0] for e in entries])
            dist[rows, k] = np.minimum(d, 0.0)
            redone.extend(zip(rows.tolist(), [k] * len(rows), p_robot, normal, strict=True))

    def _check_finite(self, dist: FloatArray) -> None:
        """SolverError naming the first pair whose distance is non-finite or coal's
        failure sentinel (never returned as a distance)."""
        bad = np.argwhere(~(np.abs(dist) < FAILED))
        if len(bad):
            i, k = (int(x) for x in bad[0])
            a, b = int(self.pairs.first[k]), int(self.pairs.second[k])
            raise SolverError(
                f"coal distance between {self._names[a]!r} and {self._names[b]!r} failed "
                f"at configuration {i} (coal returned {dist[i, k]!r}: its GJK/EPA failure "
                f"value, not a distance; {len(bad)} entries)")
