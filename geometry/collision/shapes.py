"""Obstacle and robot shapes converted to the geometry types of coal and python-fcl.

Conventions follow :mod:`promplan.geometry.scene`: capsule and cylinder lengths are full
lengths along local z (coal and FCL take the same), a box is given by half extents (both
libraries take full sides), a half-space is ``z <= 0`` of its frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from promplan.errors import ModelError, SceneError
from promplan.geometry.scene import Obstacle

__all__ = ["coal_geometry", "fcl_geometry", "fcl_geometry_from_coal", "geometry_extent"]


def _primitive(lib: Any, obstacle: Obstacle) -> Any:
    """The primitive of ``obstacle`` in ``lib`` (coal and python-fcl share the signatures)."""
    s = obstacle.shape
    if s == "box":
        return lib.Box(*(2.0 * np.asarray(obstacle.half_extents, dtype=float)))
    if s == "sphere":
        return lib.Sphere(float(obstacle.radius))  # type: ignore[arg-type]
    if s in ("capsule", "cylinder"):
        make = lib.Capsule if s == "capsule" else lib.Cylinder
        return make(float(obstacle.radius), float(obstacle.length))  # type: ignore[arg-type]
    if s == "halfspace":
        return lib.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0)
    raise SceneError("shape", f"unsupported shape {s!r}")


def coal_geometry(obstacle: Obstacle) -> Any:
    """The coal collision geometry of ``obstacle`` (in its own frame).

    A mesh becomes a ``BVHModelOBBRSS`` (a surface: exact separation distance,
    per-triangle depth in penetration; the inside of a closed mesh is handled by
    :mod:`promplan.geometry.collision.containment`) or, with ``convex=True``, its convex
    hull (exact signed distance).
    """
    import coal

    if obstacle.shape != "mesh":
        return _primitive(coal, obstacle)
    V = np.ascontiguousarray(obstacle.vertices, dtype=float)
    F = np.ascontiguousarray(obstacle.faces, dtype=np.int32)
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(F), len(V))
    bvh.addVertices(V)
    bvh.addTriangles(F)
    bvh.endModel()
    if obstacle.convex:
        bvh.buildConvexHull(True, "Qt")
        return bvh.convex
    return bvh


def fcl_geometry(obstacle: Obstacle) -> Any:
    """The python-fcl geometry of ``obstacle`` (mesh: ``BVHModel``, or ``Convex`` hull)."""
    import fcl

    if obstacle.shape != "mesh":
        return _primitive(fcl, obstacle)
    V = np.asarray(obstacle.vertices, dtype=float)
    F = np.asarray(obstacle.faces, dtype=np.int64)
    if obstacle.convex:
        import trimesh

        hull = trimesh.Trimesh(V, F, process=False).convex_hull
        Vh = np.asarray(hull.vertices, dtype=float)
        Fh = np.asarray(hull.faces, dtype=np.int64)
        return fcl.Convex(Vh, len(Fh), np.column_stack([np.full(len(Fh), 3), Fh]).ravel())
    m = fcl.BVHModel()
    m.beginModel(len(V), len(F))
    m.addSubModel(V, F)
    m.endModel()
    return m


def fcl_geometry_from_coal(name: str, geometry: Any) -> Any:
    """python-fcl twin of a robot's coal geometry: a primitive (capsule, sphere, box,
    cylinder) or a convex mesh link (``Convex``, the hull a mesh link is loaded as:
    the same solid, its vertices' convex hull as an ``fcl.Convex``)."""
    import coal
    import fcl

    if isinstance(geometry, coal.Capsule):
        return fcl.Capsule(float(geometry.radius), 2.0 * float(geometry.halfLength))
    if isinstance(geometry, coal.Sphere):
        return fcl.Sphere(float(geometry.radius))
    if isinstance(geometry, coal.Box):
        return fcl.Box(*(2.0 * np.asarray(geometry.halfSide, dtype=float)))
    if isinstance(geometry, coal.Cylinder):
        return fcl.Cylinder(float(geometry.radius), 2.0 * float(geometry.halfLength))
    if isinstance(geometry, coal.ConvexBase):
        import trimesh

        hull = trimesh.convex.convex_hull(np.asarray(geometry.points(), dtype=float))
        V = np.asarray(hull.vertices, dtype=float)
        F = np.asarray(hull.faces, dtype=np.int64)
        return fcl.Convex(V, len(F), np.column_stack([np.full(len(F), 3), F]).ravel())
    raise ModelError(
        f"robot collision geometry {name!r} is a {type(geometry).__name__}; the 'fcl' backend "
        "supports Capsule, Sphere, Box, Cylinder and convex mesh robot geometry (use "
        "backend='coal')"
    )


def geometry_extent(geometry: Any) -> float:
    """Largest distance [m] from a coal geometry's frame origin to any of its points (bound)."""
    geometry.computeLocalAABB()
    box = geometry.aabb_local
    lo = np.asarray(box.min_, dtype=float)
    hi = np.asarray(box.max_, dtype=float)
    return float(np.linalg.norm(np.maximum(np.abs(lo), np.abs(hi))))
