"""A robot's collision geometry as MuJoCo sees it: geom matching, contact filters, meshes.

The collision checker works on Pinocchio's ``GeometryModel`` of the robot, the MuJoCo
validation on MuJoCo's compilation of the same MJCF. Two things MuJoCo does that
Pinocchio's MJCF reader does not are brought over here when a robot is loaded, so both
see the same robot:

- **Contact filtering** (:func:`mjcf_filtered_pairs`): MuJoCo never collides two geoms
  whose bodies are excluded (``<contact><exclude body1 body2>``) or whose bitmasks are
  disjoint (``contype1 & conaffinity2 == 0`` and ``contype2 & conaffinity1 == 0``),
  unless an explicit ``<contact><pair>`` names them. Pinocchio reads none of it. Each
  Pinocchio geometry object is matched to its MuJoCo geom (:func:`mujoco_geom_ids`) and
  the filtered pairs are returned by name, for the checker to skip.
- **Meshes** (:func:`convex_mesh_geometries`): MuJoCo collides a mesh geom as its convex
  hull (always; MuJoCo has no concave mesh collision); Pinocchio loads it as a triangle
  surface (coal ``BVHModelOBBRSS``), hollow for the checker. The robot's mesh geometry
  is replaced by the convex hull of its vertices (coal ``Convex``, built by qhull), and
  :func:`check_mesh_hulls_agree` compares it with MuJoCo's own hull in the world.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pinocchio as pin

from promplan.errors import ModelError

__all__ = ["body_frame", "check_mesh_hulls_agree", "convex_mesh_geometries",
           "mjcf_explicit_pairs", "mjcf_filtered_pairs", "mujoco_geom_ids"]

HULL_TOLERANCE = 1e-5
"""[m] Largest difference between the support functions of MuJoCo's and the checker's
convex hull of a robot mesh accepted at load (meshes are float32: about 1e-7 relative)."""


def body_frame(model: Any, frame: int) -> int:
    """The BODY frame a Pinocchio frame hangs from (itself if it is one), -1 if none."""
    while 0 <= frame < len(model.frames):
        if model.frames[frame].type == pin.FrameType.BODY:
            return frame
        parent = int(model.frames[frame].parentFrame)
        if parent == frame:
            break
        frame = parent
    return -1


def _mujoco_bodies_of_frames(model: Any, mj: Any) -> dict[int, int]:
    """MuJoCo body id of each Pinocchio BODY frame.

    Both are the MJCF's ``<body>`` elements in document order (MuJoCo's ids are a
    depth-first numbering, world = 0): matched by position when the counts agree and every
    named MuJoCo body carries the frame's name (Pinocchio names an unnamed body
    ``<parent>Bis``), else by name.
    """
    frames = [i for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY]
    names = [mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(mj.nbody)]
    if len(frames) == mj.nbody - 1 and all(
            names[b] in ("", model.frames[i].name) for b, i in enumerate(frames, 1)):
        return {i: b for b, i in enumerate(frames, 1)}
    by_name = {n: b for b, n in enumerate(names) if n}
    return {i: by_name[model.frames[i].name] for i in frames if model.frames[i].name in by_name}


_COAL_OF_MJ_TYPE = {
    int(mujoco.mjtGeom.mjGEOM_SPHERE): ("Sphere",),
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): ("Capsule",),
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): ("Cylinder",),
    int(mujoco.mjtGeom.mjGEOM_BOX): ("Box",),
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): ("Ellipsoid",),
    int(mujoco.mjtGeom.mjGEOM_PLANE): ("Plane", "Halfspace"),
    int(mujoco.mjtGeom.mjGEOM_MESH): ("BVHModelBase", "ConvexBase"),
}


def _same_kind(geometry: Any, mj_type: int) -> bool:
    """Whether a coal geometry is of MuJoCo geom type ``mj_type``."""
    import coal

    classes = tuple(getattr(coal, c) for c in _COAL_OF_MJ_TYPE.get(mj_type, ()))
    return bool(classes) and isinstance(geometry, classes)


def mujoco_geom_ids(model: Any, geometry: Any, mj: Any) -> list[int]:
    """MuJoCo geom id of each Pinocchio geometry object (-1 where none is found).

    Pinocchio names a geometry object after its MJCF geom (MuJoCo's geom names are
    unique), or ``<body>Geom_<i>`` for the i-th ``<geom>`` of an unnamed one (i counting
    the body's geoms in document order, as MuJoCo's ``body_geomadr + i``: on the same
    body). A match must be of the same type.
    """
    bodies = _mujoco_bodies_of_frames(model, mj)
    out = []
    for obj in geometry.geometryObjects:
        frame = body_frame(model, int(obj.parentFrame))
        body = bodies.get(frame, -1)
        gid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, obj.name)
        if gid < 0 and body >= 0:
            match = re.fullmatch(re.escape(model.frames[frame].name) + r"Geom_(\d+)", obj.name)
            if match and int(match.group(1)) < mj.body_geomnum[body]:
                gid = int(mj.body_geomadr[body]) + int(match.group(1))
                if mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_GEOM, gid):
                    gid = -1  # a named MuJoCo geom would carry its name
        elif gid >= 0 and int(mj.geom_bodyid[gid]) != body and body >= 0:
            gid = -1  # a Geom_<i> name given to another body's geom
        if gid >= 0 and not _same_kind(obj.geometry, int(mj.geom_type[gid])):
            gid = -1
        out.append(int(gid))
    return out


def _bits_collide(mj: Any, g1: int, g2: int) -> bool:
    return bool((mj.geom_contype[g1] & mj.geom_conaffinity[g2])
                or (mj.geom_contype[g2] & mj.geom_conaffinity[g1]))


def mjcf_filtered_pairs(model: Any, geometry: Any, mj: Any, path: Path
                        ) -> tuple[tuple[str, str], ...]:
    """Geometry-object name pairs the MJCF's contact filtering never lets MuJoCo collide.

    A pair of geoms on two bodies is filtered when the bodies are excluded
    (``mj.exclude_signature``: the two body ids) or the bitmasks are disjoint, and no
    explicit ``<pair>`` names the two geoms (explicit pairs bypass every filter).
    Geometry objects on the same body are left out (MuJoCo never collides them, and the
    checker never pairs geometries on the same joint). Pairs in model order.

    Raises
    ------
    ModelError
        The MJCF filters contacts but a geometry object matches no MuJoCo geom (so which of
        its pairs are filtered is unknown).
    """
    ids = mujoco_geom_ids(model, geometry, mj)
    objects = geometry.geometryObjects
    robot_geoms = [g for g in range(mj.ngeom) if mj.geom_bodyid[g] > 0
                   and (mj.geom_contype[g] or mj.geom_conaffinity[g])]
    bits = {(int(mj.geom_contype[g]), int(mj.geom_conaffinity[g])) for g in robot_geoms}
    filters = mj.nexclude > 0 or any(
        not ((ta & ab) or (tb & aa)) for ta, aa in bits for tb, ab in bits)
    if not filters:
        return ()
    missing = [objects[k].name for k, g in enumerate(ids) if g < 0]
    if missing:
        raise ModelError(
            f"{path.name}: the MJCF filters contacts (<contact><exclude> or contype/"
            f"conaffinity bits) but the collision geometry {missing} matches no MuJoCo geom "
            "(an unnamed geom of a body MuJoCo fused or dropped, e.g. <compiler "
            "fusestatic=\"true\">), so the collision checker cannot apply the filters; "
            "name the geoms")
    excluded = {frozenset((int(s) >> 16, int(s) & 0xFFFF)) for s in mj.exclude_signature}
    explicit = {frozenset((int(a), int(b))) for a, b in zip(mj.pair_geom1, mj.pair_geom2,
                                                            strict=True)}
    pairs = []
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            g1, g2 = ids[a], ids[b]
            b1, b2 = int(mj.geom_bodyid[g1]), int(mj.geom_bodyid[g2])
            if b1 == b2 or frozenset((g1, g2)) in explicit:
                continue
            if frozenset((b1, b2)) in excluded or not _bits_collide(mj, g1, g2):
                pairs.append((str(objects[a].name), str(objects[b].name)))
    return tuple(pairs)


def mjcf_explicit_pairs(model: Any, geometry: Any, mj: Any) -> tuple[tuple[str, str], ...]:
    """Geometry-object name pairs an MJCF's explicit ``<contact><pair>`` makes MuJoCo
    collide, whatever its filters: parent-child bodies too (MuJoCo's default filter of
    adjacent bodies applies to the automatic pairs only). Pairs of two geometry objects
    on different bodies that match MuJoCo geoms (:func:`mujoco_geom_ids`), each once,
    in the MJCF's order."""
    if mj.npair == 0:
        return ()
    ids = mujoco_geom_ids(model, geometry, mj)
    index = {g: k for k, g in enumerate(ids) if g >= 0}
    objects = geometry.geometryObjects
    out = []
    for g1, g2 in zip(mj.pair_geom1, mj.pair_geom2, strict=True):
        a, b = index.get(int(g1)), index.get(int(g2))
        if a is None or b is None or int(mj.geom_bodyid[g1]) == int(mj.geom_bodyid[g2]):
            continue
        a, b = min(a, b), max(a, b)
        out.append((str(objects[a].name), str(objects[b].name)))
    return tuple(dict.fromkeys(out))


def convex_mesh_geometries(geometry: Any, path: Path) -> tuple[str, ...]:
    """Replace every mesh geometry object's triangle surface by its convex hull, in place.

    A coal ``BVHModel`` (Pinocchio's mesh, scale applied, in the geometry object's frame)
    becomes the coal ``Convex`` hull of its vertices (qhull): the solid MuJoCo collides,
    for the checker too (a ball inside the link is a penetration, not a clearance to the
    surface). Returns the names of the replaced geometry objects.

    Raises
    ------
    ModelError
        A mesh with no volume (all vertices on a plane): no convex hull.
    """
    import coal

    replaced = []
    for obj in geometry.geometryObjects:
        mesh = obj.geometry
        if not isinstance(mesh, coal.BVHModelBase):
            continue
        V = np.asarray(mesh.vertices(), dtype=float).reshape(-1, 3)
        spread = V - V.mean(axis=0) if len(V) else V
        scale = float(np.abs(spread).max()) if spread.size else 0.0
        if len(V) < 4 or np.linalg.matrix_rank(spread, tol=1e-9 * max(scale, 1e-300)) < 3:
            raise ModelError(f"{path.name}: collision mesh {obj.name!r} is flat (fewer than 4 "
                             "non-coplanar vertices): MuJoCo collides a mesh as its convex "
                             "hull, which needs a volume")
        mesh.buildConvexHull(True, "Qt")
        obj.geometry = mesh.convex
        replaced.append(str(obj.name))
    return tuple(replaced)


def _directions(n: int = 96) -> Any:
    """(n, 3) unit vectors spread over the sphere (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * i / n)
    azimuth = np.pi * (1.0 + 5.0**0.5) * i
    return np.column_stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar),
                            np.cos(polar)])


def _mujoco_hull_points(mj: Any, d: Any, gid: int) -> Any:
    """(M, 3) world points of MuJoCo's convex hull of mesh geom ``gid`` (its hull vertices
    from ``mesh_graph``, or all of the mesh's vertices when it stores no hull)."""
    mesh = int(mj.geom_dataid[gid])
    start, count = int(mj.mesh_vertadr[mesh]), int(mj.mesh_vertnum[mesh])
    V = np.asarray(mj.mesh_vert[start:start + count], dtype=float)
    adr = int(mj.mesh_graphadr[mesh])
    if adr >= 0:
        n = int(mj.mesh_graph[adr])
        V = V[np.asarray(mj.mesh_graph[adr + 2 + n:adr + 2 + 2 * n], dtype=int)]
    points: Any = d.geom_xpos[gid] + V @ d.geom_xmat[gid].reshape(3, 3).T
    return points


def check_mesh_hulls_agree(model: Any, geometry: Any, mj: Any, path: Path) -> None:
    """Raise ModelError unless each robot mesh's convex hull (after
    :func:`convex_mesh_geometries`) is MuJoCo's, in the world at the reference
    configuration: the support functions ``h(u) = max_p u . p`` of the two point sets
    must agree within :data:`HULL_TOLERANCE` along 96 directions. MuJoCo re-centres a
    mesh (its vertices in its inertial frame, the geom pose compensating), may reduce its
    hull (``maxhullvert``) and applies ``refpos``/``refquat`` (Pinocchio does not); only
    the world solid has to agree. Meshes without a matching MuJoCo geom are not checked."""
    import coal

    meshes = [k for k, obj in enumerate(geometry.geometryObjects)
              if isinstance(obj.geometry, coal.ConvexBase)]
    if not meshes:
        return
    ids = mujoco_geom_ids(model, geometry, mj)
    data = model.createData()
    gdata = pin.GeometryData(geometry)
    q0 = np.array(mj.qpos0, dtype=float)
    pin.forwardKinematics(model, data, q0)
    pin.updateGeometryPlacements(model, data, geometry, gdata)
    d = mujoco.MjData(mj)
    d.qpos[:] = q0
    mujoco.mj_kinematics(mj, d)
    U = _directions()
    for k in meshes:
        gid = ids[k]
        if gid < 0 or int(mj.geom_type[gid]) != int(mujoco.mjtGeom.mjGEOM_MESH):
            continue
        placement = gdata.oMg[k]
        ours = (np.asarray(geometry.geometryObjects[k].geometry.points(), dtype=float)
                @ np.asarray(placement.rotation).T + np.asarray(placement.translation))
        theirs = _mujoco_hull_points(mj, d, gid)
        gap = float(np.abs((ours @ U.T).max(axis=0) - (theirs @ U.T).max(axis=0)).max())
        if gap > HULL_TOLERANCE:
            name = geometry.geometryObjects[k].name
            raise ModelError(
                f"{path.name}: the convex hull of mesh geom {name!r} differs from MuJoCo's "
                f"by up to {gap:.3g} m (support function, at the reference configuration): "
                "the collision checker and the MuJoCo validation would collide different "
                "solids (MuJoCo reduces a hull to <mesh maxhullvert> vertices and applies a "
                "<mesh refpos/refquat>, which Pinocchio ignores: remove them)")
