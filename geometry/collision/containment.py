"""Robot geometry inside a closed non-convex mesh obstacle (the solid, not its surface).

coal's and FCL's BVH models of a non-convex mesh (``convex=False``) are triangle
surfaces: a robot geometry wholly inside a closed mesh touches no triangle, so both
backends report it separated, with the distance to the surface as a positive clearance.
For every **closed** non-convex mesh (watertight and consistently wound, after merging
duplicate vertices), :class:`MeshInteriors` decides which side of the surface such a
geometry is on and, when inside, turns the pair into a penetration.

- Inside test: a geometry that touches no triangle is wholly inside or wholly outside
  the solid, so one of its points decides: its frame origin (capsule, sphere, box,
  cylinder, ellipsoid; else one of its vertices), tested with the generalised winding
  number ``w(p) = sum_f Omega_f(p) / (4 pi)`` of the mesh (``|w| > 1/2`` inside; the
  solid angle ``Omega_f`` of triangle f by Van Oosterom and Strackee's formula).
- Cost only for such meshes, and there only where a geometry can be inside: a batched
  C++ collision test of the robot against the meshes' convex hulls picks the
  configurations to test (a geometry inside the mesh is inside its hull), the mesh's
  bounding box the points.
- Signed distance of a contained pair: with ``g`` the clearance from the geometry to the
  surface (coal's exact BVH distance, whichever backend) and ``u`` the unit direction
  from its closest point to the surface's, ``d = -(g + w_u)``, ``w_u`` the geometry's
  width along ``u`` (sphere ``2 r``, capsule ``2 r + L |a . u|``, box
  ``2 sum_i h_i |e_i . u|``): the translation along ``u`` that carries the geometry past
  the plane through the closest surface point. It is the penetration depth when that is
  the shortest way out (a sphere in a thick slab or washer); in a convex solid that plane
  supports the solid, so it is a way out and never shallower than the true depth; in a
  non-convex one an estimate either way. Normal ``u`` (moving the robot along it increases d, so
  ``d distance / dq = u^T J_p`` pushes it out). ``d = u . (x_far - p_s)`` with ``p_s`` the
  closest surface point and ``x_far`` the geometry's support point along ``-u`` (its
  deepest point, the last to leave), so ``point_robot = x_far`` (primitives; the
  Jacobian's lever, exact while ``u`` is a face normal) and ``point_other = point_robot -
  d u``, on the exit plane through ``p_s`` (``point_other = point_robot - d normal`` as
  everywhere). (Before QA5b ``point_robot`` was ``p_s + d u``, off the geometry by up to
  0.08 m, and the Jacobian's rotation part up to 0.06 off central differences.)
- A geometry that crosses the surface keeps the backend's (per-triangle) depth; a mesh
  that is not closed has no inside and stays a surface.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from promplan.geometry.collision.pairs import PairTable
from promplan.geometry.collision.results import DistanceArrays
from promplan.geometry.collision.shapes import coal_geometry
from promplan.geometry.scene import Obstacle, Scene
from promplan.validation import FloatArray

if TYPE_CHECKING:
    from promplan.geometry.robot import Robot

__all__ = ["MeshInteriors", "is_closed_mesh", "support_points", "support_width",
           "winding_numbers"]

_WORK = 400_000
"""Point-triangle evaluations per numpy block of the winding number (memory bound)."""


def is_closed_mesh(vertices: npt.ArrayLike, faces: npt.ArrayLike) -> bool:
    """Whether a triangle mesh bounds a solid: watertight and consistently wound once
    duplicate vertices are merged (an STL file repeats every vertex per face)."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=float), np.asarray(faces), process=True)
    return bool(mesh.is_watertight and mesh.is_winding_consistent)


def winding_numbers(triangles: FloatArray, points: FloatArray) -> FloatArray:
    """Generalised winding number (M,) of ``points (M, 3)`` for ``triangles (F, 3, 3)``.

    ``w = sum_f Omega_f / (4 pi)`` with the signed solid angle of triangle (a, b, c) seen
    from p, ``tan(Omega / 2) = det[A B C] / (|A||B||C| + (A.B)|C| + (B.C)|A| + (C.A)|B|)``
    (A = a - p, ...): +-1 inside a closed consistently wound mesh, 0 outside.
    """
    out = np.zeros(len(points))
    block = max(1, _WORK // max(len(triangles), 1))
    for start in range(0, len(points), block):
        rel = triangles[None] - points[start:start + block, None, None, :]  # (m, F, 3, 3)
        A, B, C = rel[..., 0, :], rel[..., 1, :], rel[..., 2, :]
        la, lb, lc = (np.linalg.norm(X, axis=-1) for X in (A, B, C))
        det = np.einsum("mfi,mfi->mf", A, np.cross(B, C))
        den = (la * lb * lc + np.einsum("mfi,mfi->mf", A, B) * lc
               + np.einsum("mfi,mfi->mf", B, C) * la + np.einsum("mfi,mfi->mf", C, A) * lb)
        out[start:start + block] = np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi)
    return out


def support_width(geometry: Any, rotation: FloatArray, direction: FloatArray) -> FloatArray:
    """Width [m] ``max x.u - min x.u`` of a coal geometry along world ``direction (M, 3)``
    (unit) for its world ``rotation (M, 3, 3)``: exact for capsules, spheres, boxes,
    cylinders and ellipsoids, the bounding box's width (an upper bound) otherwise."""
    import coal

    v = np.einsum("mji,mj->mi", rotation, direction)  # direction in the geometry frame
    if isinstance(geometry, coal.Sphere):
        return np.full(len(v), 2.0 * float(geometry.radius))
    if isinstance(geometry, coal.Capsule):
        return 2.0 * (float(geometry.radius) + float(geometry.halfLength) * np.abs(v[:, 2]))
    if isinstance(geometry, coal.Cylinder):
        radial = np.sqrt(np.clip(1.0 - v[:, 2] ** 2, 0.0, None))
        return 2.0 * (float(geometry.halfLength) * np.abs(v[:, 2])
                      + float(geometry.radius) * radial)
    if isinstance(geometry, coal.Box):
        out: FloatArray = 2.0 * np.abs(v) @ np.asarray(geometry.halfSide, dtype=float)
        return out
    if isinstance(geometry, coal.Ellipsoid):
        return 2.0 * np.linalg.norm(v * np.asarray(geometry.radii, dtype=float), axis=1)
    geometry.computeLocalAABB()
    extent = np.asarray(geometry.aabb_local.max_, dtype=float) - np.asarray(
        geometry.aabb_local.min_, dtype=float)
    bound: FloatArray = np.abs(v) @ extent
    return bound


def support_points(geometry: Any, rotation: FloatArray, translation: FloatArray,
                   direction: FloatArray) -> FloatArray | None:
    """World support points ``(M, 3)`` [m] (the point farthest along ``direction (M, 3)``,
    unit, world) of a coal primitive at ``rotation (M, 3, 3)``, ``translation (M, 3)``;
    None for other geometry types. A tie (a face or edge normal to the direction) gives
    the middle of the tied face or edge."""
    import coal

    v = np.einsum("mji,mj->mi", rotation, direction)  # direction in the geometry frame
    if isinstance(geometry, coal.Sphere):
        local = float(geometry.radius) * v
    elif isinstance(geometry, (coal.Capsule, coal.Cylinder)):
        local = np.zeros_like(v)
        local[:, 2] = float(geometry.halfLength) * np.sign(v[:, 2])
        if isinstance(geometry, coal.Capsule):
            local += float(geometry.radius) * v
        else:
            radial = np.hypot(v[:, 0], v[:, 1])
            with np.errstate(invalid="ignore", divide="ignore"):
                scale = np.where(radial > 0, float(geometry.radius) / radial, 0.0)
            local[:, :2] += scale[:, None] * v[:, :2]
    elif isinstance(geometry, coal.Box):
        local = np.sign(v) * np.asarray(geometry.halfSide, dtype=float)
    elif isinstance(geometry, coal.Ellipsoid):
        radii = np.asarray(geometry.radii, dtype=float)
        local = radii ** 2 * v / np.linalg.norm(radii * v, axis=1, keepdims=True)
    else:
        return None
    out: FloatArray = translation + np.einsum("mij,mj->mi", rotation, local)
    return out


def _probe_point(geometry: Any) -> FloatArray:
    """A point of the geometry in its own frame: the origin of centred primitives, else a
    vertex (coal BVH / convex models) or, failing that, the origin."""
    import coal

    if isinstance(geometry, (coal.Sphere, coal.Capsule, coal.Cylinder, coal.Box,
                             coal.Ellipsoid)):
        return np.zeros(3)
    for getter in ("vertex", "point"):
        get = getattr(geometry, getter, None)
        if get is not None:
            try:
                return np.asarray(get(0), dtype=float).reshape(3)
            except (RuntimeError, IndexError, TypeError):
                continue
    return np.zeros(3)


@dataclass(frozen=True)
class _Solid:
    """A closed mesh obstacle: triangles and bounding box in its frame, its pose."""

    obstacle: Obstacle
    triangles: FloatArray  # (F, 3, 3) local
    lo: FloatArray
    hi: FloatArray
    rotation: FloatArray
    translation: FloatArray
    bvh: Any  # coal BVH model (surface) for the clearance of a contained geometry
    hull: Any  # coal convex hull (the prefilter)


_SOLIDS: OrderedDict[int, tuple[Obstacle, _Solid | None]] = OrderedDict()
_SOLIDS_SIZE = 32
_SOLIDS_LOCK = threading.Lock()


def _solid(obstacle: Obstacle) -> _Solid | None:
    """The solid of a non-convex mesh obstacle, None if it is not closed; cached per
    (immutable) obstacle object, as building a checker again reuses its scene (the
    closedness test, the BVH and the hull cost about 10 ms for 1k triangles)."""
    key = id(obstacle)
    with _SOLIDS_LOCK:
        hit = _SOLIDS.get(key)
        if hit is not None and hit[0] is obstacle:
            _SOLIDS.move_to_end(key)
            return hit[1]
    if obstacle.vertices is None or obstacle.faces is None:
        return None
    V = np.asarray(obstacle.vertices, dtype=float)
    F = np.asarray(obstacle.faces, dtype=np.int64)
    solid = None
    if is_closed_mesh(V, F):
        solid = _Solid(obstacle, V[F], V.min(axis=0), V.max(axis=0),
                       np.array(obstacle.pose[:3, :3], dtype=float),
                       np.array(obstacle.pose[:3, 3], dtype=float), coal_geometry(obstacle),
                       coal_geometry(replace(obstacle, convex=True)))
    with _SOLIDS_LOCK:
        _SOLIDS[key] = (obstacle, solid)
        while len(_SOLIDS) > _SOLIDS_SIZE:
            _SOLIDS.popitem(last=False)
    return solid


class MeshInteriors:
    """Inside tests and signed-distance correction for the closed non-convex meshes.

    Build with :meth:`build` (None when the scene has no closed non-convex mesh: no cost).

    Attributes
    ----------
    columns : (C,) int
        Pair columns whose obstacle is a closed non-convex mesh.
    geoms : (C,) int
        The robot geometry of each column.
    """

    def __init__(self, robot: Robot, scene: Scene, pairs: PairTable) -> None:
        import pinocchio as pin

        from promplan.geometry.collision.coal_backend import request_contacts

        G = pairs.n_robot_geoms
        solid_of: dict[int, int] = {}
        self._solids: list[_Solid] = []
        for k, ob in enumerate(scene.obstacles):
            solid = _solid(ob) if ob.shape == "mesh" and not ob.convex else None
            if solid is not None:
                solid_of[G + k] = len(self._solids)
                self._solids.append(solid)
        n_obs = pairs.n_obstacle_pairs
        cols = [k for k in range(n_obs) if int(pairs.second[k]) in solid_of]
        self.columns = np.asarray(cols, dtype=np.int64)
        self.geoms = np.asarray(pairs.first[cols], dtype=np.int64)
        self._solid = np.asarray([solid_of[int(pairs.second[k])] for k in cols], dtype=np.int64)
        self._robot = robot
        self._pin = pin
        objs = list(robot.collision_model.geometryObjects)
        self._geometry = [objs[int(g)].geometry for g in self.geoms]
        self._probe = np.array([_probe_point(g) for g in self._geometry]).reshape(-1, 3)
        self._data = robot.model.createData()
        self._gdata = pin.GeometryData(robot.collision_model)
        # the prefilter: the robot against the convex hulls of the closed meshes
        hulls = pin.GeometryModel()
        for obj in objs:
            hulls.addGeometryObject(pin.GeometryObject(obj))
        for solid in self._solids:
            hulls.addGeometryObject(pin.GeometryObject(
                f"hull/{solid.obstacle.name}", 0, 0,
                pin.SE3(solid.rotation, solid.translation), solid.hull))
        for g, s in zip(self.geoms, self._solid, strict=True):
            hulls.addCollisionPair(pin.CollisionPair(int(g), G + int(s)))
        self._hull_pool = pin.GeometryPool(robot.model, hulls, 1)
        for gdata in self._hull_pool.getGeometryDatas():
            request_contacts(gdata)

    @classmethod
    def build(cls, robot: Robot, scene: Scene, pairs: PairTable) -> MeshInteriors | None:
        """The interiors of ``scene``'s closed non-convex meshes, None if there is none."""
        if not any(ob.shape == "mesh" and not ob.convex for ob in scene.obstacles):
            return None
        out = cls(robot, scene, pairs)
        return out if len(out.columns) else None

    def _placements(self, Q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """World rotations (n, C, 3, 3) and translations (n, C, 3) of the column geometries."""
        pin, model, gmodel = self._pin, self._robot.model, self._robot.collision_model
        R = np.empty((len(Q), len(self.geoms), 3, 3))
        t = np.empty((len(Q), len(self.geoms), 3))
        used = np.unique(self.geoms)
        where = {int(g): np.flatnonzero(self.geoms == g) for g in used}
        for i, q in enumerate(Q):
            pin.updateGeometryPlacements(model, self._data, gmodel, self._gdata, q)
            oMg = self._gdata.oMg
            for g, cs in where.items():
                M = oMg[g]
                R[i, cs] = M.rotation
                t[i, cs] = M.translation
        return R, t

    def contained(self, Q: FloatArray) -> npt.NDArray[np.bool_]:
        """(N, C) True where column c's robot geometry has a point inside its closed mesh
        at ``Q[i]`` (for a geometry touching no triangle: wholly inside the solid)."""
        N, C = len(Q), len(self.columns)
        out = np.zeros((N, C), dtype=bool)
        if N == 0 or C == 0:
            return out
        pin = self._pin
        near = np.asarray(pin.computeCollisionsInParallel(
            1, self._hull_pool, np.asfortranarray(Q.T), True, False), dtype=bool).reshape(N)
        rows = np.flatnonzero(near)
        if rows.size == 0:
            return out
        R, t = self._placements(Q[rows])
        points = t + np.einsum("ncij,cj->nci", R, self._probe)  # (n, C, 3) world
        for s, solid in enumerate(self._solids):
            cs = np.flatnonzero(self._solid == s)
            local = (points[:, cs] - solid.translation) @ solid.rotation  # (n, c, 3)
            box = np.all((local >= solid.lo) & (local <= solid.hi), axis=-1)
            idx = np.argwhere(box)
            if idx.size == 0:
                continue
            w = winding_numbers(solid.triangles, local[idx[:, 0], idx[:, 1]])
            inside = np.abs(w) > 0.5
            out[rows[idx[inside, 0]], cs[idx[inside, 1]]] = True
        return out

    def mark_collisions(self, Q: FloatArray, flags: npt.NDArray[np.bool_]) -> None:
        """Set the (N, P) pair ``flags`` of contained geometries (in place)."""
        flags[:, self.columns] |= self.contained(Q)

    def correct(self, Q: FloatArray, arrays: DistanceArrays) -> DistanceArrays:
        """``arrays`` with every contained, backend-separated pair turned into the
        penetration of the module text (distance, witnesses and normal)."""
        cols = self.columns
        sep = arrays.distance[:, cols] > 0.0
        if not np.any(sep):
            return arrays
        inside = self.contained(Q) & sep
        if not np.any(inside):
            return arrays
        import coal

        dist = arrays.distance.copy()
        p_robot = None if arrays.point_robot is None else arrays.point_robot.copy()
        p_other = None if arrays.point_other is None else arrays.point_other.copy()
        normal = None if arrays.normal is None else arrays.normal.copy()
        rows, cs = np.nonzero(inside)
        R, t = self._placements(Q[rows])
        R, t = R[np.arange(len(rows)), cs], t[np.arange(len(rows)), cs]  # (m, 3, 3), (m, 3)
        gap = np.empty(len(rows))
        near_other = np.empty((len(rows), 3))
        u = np.empty((len(rows), 3))  # coal's normal: robot -> surface, the way out
        from promplan.geometry.collision.coal_backend import distance_request

        request = distance_request()
        for m, c in enumerate(cs):
            solid = self._solids[int(self._solid[c])]
            res = coal.DistanceResult()
            coal.distance(self._geometry[c], coal.Transform3s(R[m], t[m]), solid.bvh,
                          coal.Transform3s(solid.rotation, solid.translation), request, res)
            gap[m] = max(float(res.min_distance), 0.0)
            near_other[m] = res.getNearestPoint2()
            u[m] = res.normal
        width = np.array([support_width(self._geometry[c], R[m:m + 1], u[m:m + 1])[0]
                          for m, c in enumerate(cs)])
        d = -(gap + width)
        dist[rows, cols[cs]] = d
        if p_robot is not None and p_other is not None and normal is not None:
            deepest = near_other + d[:, None] * u  # on the exit plane's far side
            for m, c in enumerate(cs):
                far = support_points(self._geometry[c], R[m:m + 1], t[m:m + 1], -u[m:m + 1])
                if far is not None:
                    deepest[m] = far[0]
            p_robot[rows, cols[cs]] = deepest
            p_other[rows, cols[cs]] = deepest - d[:, None] * u
            normal[rows, cols[cs]] = u
        return DistanceArrays(dist, p_robot, p_other, normal)
