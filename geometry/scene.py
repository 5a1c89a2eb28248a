"""Scenes: the obstacles of the robot's world, and their JSON format.

A :class:`Scene` is an immutable tuple of :class:`Obstacle` objects. Each obstacle is a
primitive (box, sphere, capsule, cylinder, half-space) or a triangle mesh (loaded with
trimesh from STL, OBJ or PLY, or given inline), placed in the world by a rigid
transform ``pose`` (4 x 4, metres).

Shape conventions (all in the obstacle's own frame):

- ``box``: ``half_extents (3,)`` [m], centred at the origin.
- ``sphere``: ``radius`` [m].
- ``capsule`` / ``cylinder``: ``radius`` [m] and ``length`` [m], the FULL length of the
  axis segment (capsule) or of the cylinder, along the local z axis, centred at the origin.
- ``halfspace``: the solid ``z <= 0`` of the pose frame (its pose z axis is the outward
  normal, the plane passes through the pose origin).
- ``mesh``: ``vertices (V, 3)`` [m] and ``faces (F, 3)`` (vertex indices); ``convex=True``
  replaces the mesh by its convex hull (exact signed distance in penetration; a
  non-convex mesh gives exact separation distances and a per-triangle depth).

JSON format (``Scene.to_dict`` / ``Scene.from_dict``; ``Scene.save`` / ``Scene.load``)::

    {"format": "promplan.scene", "version": 1,
     "obstacles": [
       {"name": "table", "shape": "box", "half_extents": [0.4, 0.3, 0.02],
        "pose": {"position": [0.6, 0.0, 0.3], "quaternion": [1, 0, 0, 0]}},
       {"name": "ball", "shape": "sphere", "radius": 0.1,
        "pose": {"matrix": [[1, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 0.8], [0, 0, 0, 1]]}},
       {"name": "part", "shape": "mesh", "file": "part.stl", "scale": 0.001}
     ]}

``pose`` is either ``{"position": [x, y, z], "quaternion": [w, x, y, z]}`` (scalar first;
normalised on load; either key may be omitted: zero / identity) or ``{"matrix": 4 x 4}``
(4 rows of 4, row-major, last row ``[0, 0, 0, 1]``; a bare 4 x 4 list is accepted too);
a missing pose is the identity. A mesh gives either ``"file"`` (resolved relative to the
scene file's folder by :meth:`Scene.load`; optional ``"scale"``, a number or 3 numbers)
or inline ``"vertices"`` and ``"faces"``. ``to_dict`` writes poses as position +
quaternion and meshes by file when they came from one (``inline_meshes=True`` writes the
vertices). Validation raises :class:`~promplan.errors.SceneError` whose ``field`` is the
path of the bad field, e.g. ``"obstacles[2].radius"``, with the valid choices.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from promplan.errors import SceneError
from promplan.validation import FloatArray, freeze

__all__ = [
    "MESH_FORMATS",
    "SCENE_FORMAT",
    "SHAPES",
    "Obstacle",
    "Scene",
    "pose_from_position_quaternion",
    "position_quaternion_from_pose",
]

SHAPES: tuple[str, ...] = ("box", "sphere", "capsule", "cylinder", "halfspace", "mesh")
"""Valid obstacle shapes."""

MESH_FORMATS: tuple[str, ...] = ("stl", "obj", "ply")
"""Mesh file formats read with trimesh."""

SCENE_FORMAT = "promplan.scene"
_VERSION = 1

_SHAPE_KEYS: dict[str, tuple[str, ...]] = {
    "box": ("half_extents",),
    "sphere": ("radius",),
    "capsule": ("radius", "length"),
    "cylinder": ("radius", "length"),
    "halfspace": (),
    "mesh": ("file", "scale", "vertices", "faces", "convex"),
}
_COMMON_KEYS = ("name", "shape", "pose")
_PARAMS: dict[str, tuple[str, ...]] = {  # Obstacle fields per shape (source/scale optional)
    "box": ("half_extents",),
    "sphere": ("radius",),
    "capsule": ("radius", "length"),
    "cylinder": ("radius", "length"),
    "halfspace": (),
    "mesh": ("vertices", "faces", "source", "scale"),
}
_POSE_KEYS = ("position", "quaternion", "matrix")


# ----------------------------------------------------------------------------- poses


def pose_from_position_quaternion(
    position: npt.ArrayLike, quaternion: npt.ArrayLike = (1.0, 0.0, 0.0, 0.0)
) -> FloatArray:
    """Rigid transform from a position and a unit quaternion.

    Parameters
    ----------
    position : (3,) [m]
    quaternion : (4,)
        ``(w, x, y, z)``, scalar first; normalised (must be non-zero).

    Returns
    -------
    (4, 4) homogeneous transform.
    """
    p = _vector("pose.position", position, 3)
    q = _vector("pose.quaternion", quaternion, 4)
    return _pose_from_pq(p, q, "pose.quaternion")


def position_quaternion_from_pose(pose: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Position (3,) and quaternion ``(w, x, y, z)`` (w >= 0) of a rigid transform (4, 4)."""
    T = _check_pose("pose", pose)
    R = T[:3, :3]
    tr = float(np.trace(R))
    i = int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))
    if i == 0:  # Shepperd: divide by the largest of 4|w|, 4|x|, 4|y|, 4|z|
        s = 2.0 * math.sqrt(1.0 + tr)
        q = np.array([s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s])
    else:
        a, b, c = (i - 1, i % 3, (i + 1) % 3)
        s = 2.0 * math.sqrt(max(1e-300, 1.0 + R[a, a] - R[b, b] - R[c, c]))
        q = np.empty(4)
        q[0] = (R[c, b] - R[b, c]) / s
        q[1 + a] = s / 4
        q[1 + b] = (R[b, a] + R[a, b]) / s
        q[1 + c] = (R[c, a] + R[a, c]) / s
    if q[0] < 0:
        q = -q
    return T[:3, 3].copy(), q / np.linalg.norm(q)


def _pose_from_pq(p: FloatArray, q: FloatArray, where: str) -> FloatArray:
    n = float(np.linalg.norm(q))
    if n < 1e-9:
        raise SceneError(where, f"a non-zero quaternion (w, x, y, z) is required, got {q.tolist()}")
    w, x, y, z = q / n
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = p
    return T


#: Largest size or distance from the origin [m] a scene may hold (1000 km): beyond it the
#: collision libraries' squared distances lose all precision or overflow to NaN.
MAX_EXTENT = 1e6


def _check_pose(where: str, value: Any) -> FloatArray:
    T = _array(where, value, (4, 4))
    R = T[:3, :3]
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise SceneError(where, f"last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise SceneError(where, "the rotation block must be orthonormal with determinant +1")
    if float(np.abs(T[:3, 3]).max()) > MAX_EXTENT:
        raise SceneError(where, f"position beyond {MAX_EXTENT:g} m of the origin "
                         f"({T[:3, 3].tolist()}): the distance computations overflow there")
    return T


# ------------------------------------------------------------------------ validation


def _array(where: str, value: Any, shape: tuple[int | None, ...], dtype: type = float) -> Any:
    try:
        arr: npt.NDArray[Any] = np.array(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise SceneError(where, f"expected a numeric array of shape {shape}, got {value!r:.80}") \
            from exc
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape,
                                                                                strict=True)):
        raise SceneError(where, f"expected shape {shape}, got {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise SceneError(where, "expected finite values, got NaN or inf")
    return arr


def _vector(where: str, value: Any, n: int) -> FloatArray:
    arr: FloatArray = _array(where, value, (n,))
    return arr


def _positive(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SceneError(where, f"expected a positive number [m], got {value!r:.80}")
    x = float(value)
    if not (math.isfinite(x) and x > 0.0):
        raise SceneError(where, f"expected a finite number > 0 [m], got {value!r}")
    if x > MAX_EXTENT:
        raise SceneError(where, f"expected a size of at most {MAX_EXTENT:g} m, got {value!r}")
    return x


def _choice(where: str, value: Any, choices: Sequence[str], what: str) -> str:
    if not isinstance(value, str) or value not in choices:
        raise SceneError(where, f"unknown {what} {value!r}; valid choices: "
                         + ", ".join(repr(c) for c in choices))
    return value


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _mesh_arrays(where: str, vertices: Any, faces: Any) -> tuple[FloatArray, npt.NDArray[Any]]:
    vkey, fkey = _join(where, "vertices"), _join(where, "faces")
    V: FloatArray = _array(vkey, vertices, (None, 3))
    try:
        F_float = np.asarray(faces, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SceneError(fkey, "expected an integer array of shape (F, 3)") from exc
    if F_float.ndim != 2 or F_float.shape[1] != 3 or F_float.shape[0] == 0:
        raise SceneError(fkey, f"expected shape (F, 3) with F >= 1, got {F_float.shape}")
    if not np.all(np.isfinite(F_float)) or np.any(F_float != np.round(F_float)):
        raise SceneError(fkey, "expected integer vertex indices")
    F = F_float.astype(np.int64)
    if V.size and float(np.abs(V).max()) > MAX_EXTENT:
        raise SceneError(vkey, f"vertices beyond {MAX_EXTENT:g} m of the mesh origin: the "
                         "distance computations overflow there")
    if V.shape[0] < 3:
        raise SceneError(vkey, f"expected at least 3 vertices, got {V.shape[0]}")
    if F.min() < 0 or F.max() >= V.shape[0]:
        raise SceneError(fkey, f"vertex indices must lie in [0, {V.shape[0] - 1}], got "
                         f"[{F.min()}, {F.max()}]")
    return V, F


def _load_mesh_file(where: str, path: Path) -> tuple[FloatArray, npt.NDArray[Any]]:
    import trimesh

    suffix = path.suffix.lower().lstrip(".")
    _choice(where, suffix, MESH_FORMATS, "mesh file format")
    if not path.is_file():
        raise SceneError(where, f"mesh file not found: {path}")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types on bad files
        raise SceneError(where, f"trimesh could not read {path}: {exc}") from exc
    faces = getattr(mesh, "faces", None)
    if faces is None or len(faces) == 0:
        raise SceneError(where, f"{path} holds no triangles")
    return _mesh_arrays(where, getattr(mesh, "vertices", None), faces)


# -------------------------------------------------------------------------- obstacle


@dataclass(frozen=True, eq=False)
class Obstacle:
    """One obstacle: a shape with its parameters and a world pose.

    Use the constructors :meth:`box`, :meth:`sphere`, :meth:`capsule`, :meth:`cylinder`,
    :meth:`halfspace`, :meth:`mesh` and :meth:`mesh_file`, or the fields directly
    (``Obstacle("ball", "sphere", radius=0.1, pose=T)``): every construction is validated
    (SceneError naming the field) and the arrays are stored read-only.

    Attributes
    ----------
    name : str
        Unique within a scene.
    shape : str
        One of :data:`SHAPES`.
    pose : (4, 4)
        World transform of the obstacle frame [m].
    half_extents : (3,) | None
        Box half sizes [m].
    radius, length : float | None
        Sphere/capsule/cylinder radius [m]; capsule/cylinder full length along z [m].
    vertices : (V, 3) | None, faces : (F, 3) | None
        Mesh in the obstacle frame (scale applied) [m].
    source : str | None
        Mesh file it was read from (as written in the scene), ``scale`` the scale applied.
    convex : bool
        Mesh treated as its convex hull.
    """

    name: str
    shape: str
    pose: FloatArray = field(default_factory=lambda: np.eye(4))
    half_extents: FloatArray | None = None
    radius: float | None = None
    length: float | None = None
    vertices: FloatArray | None = None
    faces: npt.NDArray[Any] | None = None
    source: str | None = None
    scale: FloatArray | None = None
    convex: bool = False

    def __post_init__(self) -> None:
        def put(key: str, value: Any) -> None:
            if isinstance(value, np.ndarray):
                value = value.copy()
                freeze(value)
            object.__setattr__(self, key, value)

        if not isinstance(self.name, str) or not self.name:
            raise SceneError("name", f"expected a non-empty string, got {self.name!r}")
        shape = _choice("shape", self.shape, SHAPES, "obstacle shape")
        put("pose", _check_pose("pose", np.eye(4) if self.pose is None else self.pose))
        needed = _PARAMS[shape]
        for key in ("half_extents", "radius", "length", "vertices", "faces", "source", "scale"):
            value = getattr(self, key)
            if key in needed and key not in ("source", "scale") and value is None:
                raise SceneError(key, f"required for shape {shape!r}")
            if key not in needed and value is not None:
                raise SceneError(key, f"not a parameter of shape {shape!r}; its parameters: "
                                 + (", ".join(repr(k) for k in needed) or "none"))
        if shape == "box":
            h = _vector("half_extents", self.half_extents, 3)
            for i, v in enumerate(h):
                _positive(f"half_extents[{i}]", v)
            put("half_extents", h)
        if self.radius is not None:
            put("radius", _positive("radius", self.radius))
        if self.length is not None:
            put("length", _positive("length", self.length))
        if shape == "mesh":
            V, F = _mesh_arrays("", self.vertices, self.faces)
            put("vertices", V)
            put("faces", F)
            if self.source is not None and not isinstance(self.source, str):
                raise SceneError("source", f"expected a path string, got {self.source!r}")
            if self.scale is not None:
                put("scale", _scale("scale", self.scale))
        if not isinstance(self.convex, (bool, np.bool_)):
            raise SceneError("convex", f"expected True or False, got {self.convex!r}")
        put("convex", bool(self.convex))
        if shape == "mesh" and self.convex:
            _check_solid_hull(self.vertices)

    # -- constructors -------------------------------------------------------------

    @classmethod
    def box(cls, name: str, half_extents: npt.ArrayLike, pose: npt.ArrayLike | None = None,
            ) -> Obstacle:
        """Box of half sizes ``half_extents (3,)`` [m] centred at the pose origin."""
        return cls._make(name, "box", pose, half_extents=half_extents)

    @classmethod
    def sphere(cls, name: str, radius: float, pose: npt.ArrayLike | None = None) -> Obstacle:
        """Sphere of ``radius`` [m] centred at the pose origin."""
        return cls._make(name, "sphere", pose, radius=radius)

    @classmethod
    def capsule(cls, name: str, radius: float, length: float,
                pose: npt.ArrayLike | None = None) -> Obstacle:
        """Capsule: points within ``radius`` of the z segment of full ``length`` [m]."""
        return cls._make(name, "capsule", pose, radius=radius, length=length)

    @classmethod
    def cylinder(cls, name: str, radius: float, length: float,
                 pose: npt.ArrayLike | None = None) -> Obstacle:
        """Cylinder of ``radius`` and full ``length`` along local z [m]."""
        return cls._make(name, "cylinder", pose, radius=radius, length=length)

    @classmethod
    def halfspace(cls, name: str, pose: npt.ArrayLike | None = None) -> Obstacle:
        """Half-space ``z <= 0`` of the pose frame (e.g. a floor with the identity pose)."""
        return cls._make(name, "halfspace", pose)

    @classmethod
    def mesh(cls, name: str, vertices: npt.ArrayLike, faces: npt.ArrayLike,
             pose: npt.ArrayLike | None = None, *, convex: bool = False) -> Obstacle:
        """Triangle mesh ``vertices (V, 3)`` [m], ``faces (F, 3)`` in the obstacle frame."""
        return cls._make(name, "mesh", pose, vertices=vertices, faces=faces, convex=convex)

    @classmethod
    def mesh_file(cls, name: str, path: str | Path, pose: npt.ArrayLike | None = None, *,
                  scale: float | npt.ArrayLike = 1.0, convex: bool = False,
                  base_dir: str | Path | None = None) -> Obstacle:
        """Mesh read with trimesh from an STL, OBJ or PLY file, vertices times ``scale``.

        ``path`` is kept as given (``source``); a relative path is resolved against
        ``base_dir`` (default: the working directory).
        """
        return _mesh_from_file("file", "scale", name, str(path), pose, scale, convex,
                               Path(base_dir) if base_dir is not None else Path.cwd())

    @classmethod
    def _make(cls, name: str, shape: str, pose: npt.ArrayLike | None, **params: Any) -> Obstacle:
        T: Any = np.eye(4) if pose is None else pose  # validated in __post_init__
        return cls(name=name, shape=shape, pose=T, **params)

    # -- value semantics ----------------------------------------------------------

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Obstacle):
            return NotImplemented
        for key in ("name", "shape", "radius", "length", "source", "convex"):
            if getattr(self, key) != getattr(other, key):
                return False
        for key in ("pose", "half_extents", "vertices", "faces", "scale"):
            a, b = getattr(self, key), getattr(other, key)
            if (a is None) != (b is None) or (a is not None and not np.allclose(a, b,
                                                                                atol=1e-12)):
                return False
        return True

    __hash__ = None  # type: ignore[assignment]

    @property
    def position(self) -> FloatArray:
        """Pose origin (3,) [m]."""
        p: FloatArray = self.pose[:3, 3]
        return p

    def with_pose(self, pose: npt.ArrayLike) -> Obstacle:
        """The same obstacle at another world pose (4, 4)."""
        return Obstacle(**{**self._fields(), "pose": pose})

    def _fields(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("name", "shape", "pose", "half_extents", "radius",
                                             "length", "vertices", "faces", "source", "scale",
                                             "convex")}

    # -- dict ---------------------------------------------------------------------

    def to_dict(self, *, inline_meshes: bool = False) -> dict[str, Any]:
        """Plain JSON-safe dict of the scene format (pose as position + quaternion)."""
        p, q = position_quaternion_from_pose(self.pose)
        out: dict[str, Any] = {"name": self.name, "shape": self.shape,
                               "pose": {"position": p.tolist(), "quaternion": q.tolist()}}
        if self.shape == "box":
            out["half_extents"] = np.asarray(self.half_extents).tolist()
        if self.shape in ("sphere", "capsule", "cylinder"):
            out["radius"] = self.radius
        if self.shape in ("capsule", "cylinder"):
            out["length"] = self.length
        if self.shape == "mesh":
            if self.source is not None and not inline_meshes:
                out["file"] = self.source
                if self.scale is not None and not np.all(self.scale == 1.0):
                    out["scale"] = self.scale.tolist()
            else:
                out["vertices"] = np.asarray(self.vertices).tolist()
                out["faces"] = np.asarray(self.faces).tolist()
            if self.convex:
                out["convex"] = True
        return out

    @classmethod
    def from_dict(cls, d: Any, *, where: str = "obstacle",
                  base_dir: str | Path | None = None) -> Obstacle:
        """Validate one obstacle entry of the scene format; errors name ``where.<field>``."""
        if not isinstance(d, Mapping):
            raise SceneError(where, f"expected an object (dict), got {type(d).__name__}")
        if "shape" not in d:
            raise SceneError(f"{where}.shape", "missing; valid choices: "
                             + ", ".join(repr(s) for s in SHAPES))
        shape = _choice(f"{where}.shape", d["shape"], SHAPES, "obstacle shape")
        allowed = _COMMON_KEYS + _SHAPE_KEYS[shape]
        for key in d:
            if key not in allowed:
                raise SceneError(f"{where}.{key}", f"unknown field for shape {shape!r}; valid "
                                 "fields: " + ", ".join(repr(k) for k in allowed))
        name = d.get("name")
        if not isinstance(name, str) or not name:
            raise SceneError(f"{where}.name", f"expected a non-empty string, got {name!r}")
        pose = _pose_from_dict(f"{where}.pose", d.get("pose"))
        for key in _SHAPE_KEYS[shape]:
            if shape != "mesh" and key not in d:
                raise SceneError(f"{where}.{key}", f"missing (required for shape {shape!r})")
        try:
            if shape == "box":
                h = _vector(f"{where}.half_extents", d["half_extents"], 3)
                for i, v in enumerate(h):
                    _positive(f"{where}.half_extents[{i}]", v)
                return cls._make(name, shape, pose, half_extents=h)
            if shape == "sphere":
                return cls._make(name, shape, pose, radius=_positive(f"{where}.radius",
                                                                     d["radius"]))
            if shape in ("capsule", "cylinder"):
                return cls._make(name, shape, pose,
                                 radius=_positive(f"{where}.radius", d["radius"]),
                                 length=_positive(f"{where}.length", d["length"]))
            if shape == "halfspace":
                return cls._make(name, shape, pose)
            return _mesh_from_dict(where, name, d, pose, base_dir)
        except SceneError as exc:
            if exc.field.startswith(where):
                raise
            raise SceneError(f"{where}.{exc.field}", str(exc).split(": ", 1)[-1]) from exc


def _scale(where: str, scale: Any) -> FloatArray:
    try:
        s_arr = np.asarray(scale, dtype=float)
    except (TypeError, ValueError):
        s_arr = np.array(np.nan)
    if s_arr.shape not in ((), (3,)) or not np.all(np.isfinite(s_arr)) or np.any(s_arr <= 0):
        raise SceneError(where, f"expected a positive number or 3 positive numbers, got "
                         f"{scale!r}")
    out: FloatArray = np.broadcast_to(s_arr, (3,)).astype(float).copy()
    return out


def _check_solid_hull(vertices: Any) -> None:
    """A convex obstacle's hull must enclose a volume: flat or collinear vertices (a
    square, a triangle) have none, and the collision libraries crash or fail on them."""
    V = np.asarray(vertices, dtype=float)
    centred = V - V.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False) if len(V) else np.zeros(0)
    if len(V) < 4 or sv.shape[0] < 3 or not sv[2] > 1e-9 * max(float(sv[0]), 1e-300):
        raise SceneError("convex", f"convex: true needs vertices spanning three dimensions "
                         f"(a hull with a volume), got {len(V)} vertices in a plane or on "
                         "a line")


def _mesh_from_file(where: str, scale_where: str, name: str, source: str, pose: Any,
                    scale: Any, convex: bool, base_dir: Path) -> Obstacle:
    path = Path(source)
    if not path.is_absolute():
        path = base_dir / path
    V, F = _load_mesh_file(where, path)
    s = _scale(scale_where, scale)
    # the resolved path is kept, so to_dict / save round-trip from any folder
    return Obstacle._make(name, "mesh", pose, vertices=V * s, faces=F,
                          source=str(path.resolve()), scale=s, convex=convex)


def _mesh_from_dict(where: str, name: str, d: Mapping[str, Any], pose: FloatArray,
                    base_dir: str | Path | None) -> Obstacle:
    convex = d.get("convex", False)
    if not isinstance(convex, bool):
        raise SceneError(f"{where}.convex", f"expected true or false, got {convex!r}")
    has_file = "file" in d
    has_inline = "vertices" in d or "faces" in d
    if has_file == has_inline:
        raise SceneError(where, 'a mesh needs either "file" or both "vertices" and "faces"')
    if has_file:
        if not isinstance(d["file"], str):
            raise SceneError(f"{where}.file", f"expected a path string, got {d['file']!r}")
        return _mesh_from_file(f"{where}.file", f"{where}.scale", name, d["file"], pose,
                               d.get("scale", 1.0), convex,
                               Path(base_dir) if base_dir is not None else Path.cwd())
    if "scale" in d:
        raise SceneError(f"{where}.scale", 'only valid with "file"')
    if "vertices" not in d or "faces" not in d:
        missing = "vertices" if "vertices" not in d else "faces"
        raise SceneError(f"{where}.{missing}", "missing (inline meshes need vertices and faces)")
    V, F = _mesh_arrays(where, d["vertices"], d["faces"])
    return Obstacle._make(name, "mesh", pose, vertices=V, faces=F, convex=convex)


def _pose_from_dict(where: str, d: Any) -> FloatArray:
    if d is None:
        return np.eye(4)
    if isinstance(d, Sequence) and not isinstance(d, (str, bytes)):
        return _check_pose(where, d)  # a bare 4 x 4 matrix
    if not isinstance(d, Mapping):
        raise SceneError(where, 'expected {"position": [x, y, z], "quaternion": [w, x, y, z]} '
                         'or {"matrix": 4x4}')
    for key in d:
        if key not in _POSE_KEYS:
            raise SceneError(f"{where}.{key}", "unknown pose field; valid fields: "
                             + ", ".join(repr(k) for k in _POSE_KEYS))
    if "matrix" in d:
        if "position" in d or "quaternion" in d:
            raise SceneError(where, 'give either "matrix" or "position"/"quaternion", not both')
        return _check_pose(f"{where}.matrix", d["matrix"])
    p = _vector(f"{where}.position", d.get("position", [0.0, 0.0, 0.0]), 3)
    q = _vector(f"{where}.quaternion", d.get("quaternion", [1.0, 0.0, 0.0, 0.0]), 4)
    return _pose_from_pq(p, q, f"{where}.quaternion")


# ----------------------------------------------------------------------------- scene


@dataclass(frozen=True)
class Scene:
    """An immutable set of obstacles with unique names.

    Attributes
    ----------
    obstacles : tuple[Obstacle, ...]
    """

    obstacles: tuple[Obstacle, ...] = ()

    def __post_init__(self) -> None:
        obstacles = tuple(self.obstacles)
        seen: set[str] = set()
        for i, ob in enumerate(obstacles):
            if not isinstance(ob, Obstacle):
                raise SceneError(f"obstacles[{i}]", f"expected an Obstacle, got "
                                 f"{type(ob).__name__}")
            if ob.name in seen:
                raise SceneError(f"obstacles[{i}].name", f"duplicate obstacle name {ob.name!r}")
            seen.add(ob.name)
        object.__setattr__(self, "obstacles", obstacles)

    def __len__(self) -> int:
        return len(self.obstacles)

    def __iter__(self) -> Iterator[Obstacle]:
        return iter(self.obstacles)

    @property
    def names(self) -> tuple[str, ...]:
        """Obstacle names in order."""
        return tuple(o.name for o in self.obstacles)

    def obstacle(self, name: str) -> Obstacle:
        """The obstacle called ``name`` (SceneError listing the names if unknown)."""
        for ob in self.obstacles:
            if ob.name == name:
                return ob
        raise SceneError("name", f"unknown obstacle {name!r}; valid choices: "
                         + ", ".join(repr(n) for n in self.names))

    def with_obstacles(self, *obstacles: Obstacle) -> Scene:
        """A new scene with ``obstacles`` appended."""
        return Scene(self.obstacles + tuple(obstacles))

    def without(self, *names: str) -> Scene:
        """A new scene without the named obstacles."""
        for n in names:
            self.obstacle(n)
        return Scene(tuple(o for o in self.obstacles if o.name not in names))

    # -- format -------------------------------------------------------------------

    def to_dict(self, *, inline_meshes: bool = False) -> dict[str, Any]:
        """Plain JSON-safe dict in the documented scene format."""
        return {"format": SCENE_FORMAT, "version": _VERSION,
                "obstacles": [o.to_dict(inline_meshes=inline_meshes) for o in self.obstacles]}

    @classmethod
    def from_dict(cls, d: Any, *, base_dir: str | Path | None = None) -> Scene:
        """Validate a scene dict; mesh files are resolved against ``base_dir`` (default cwd).

        Raises
        ------
        SceneError
            ``field`` is the path of the first bad field (``"obstacles[2].radius"``).
        """
        if not isinstance(d, Mapping):
            raise SceneError("<root>", f"expected an object with key 'obstacles', got "
                             f"{type(d).__name__}")
        for key in d:
            if key not in ("format", "version", "obstacles"):
                raise SceneError(key, "unknown field; valid fields: 'format', 'version', "
                                 "'obstacles'")
        if d.get("format", SCENE_FORMAT) != SCENE_FORMAT:
            raise SceneError("format", f"expected {SCENE_FORMAT!r}, got {d['format']!r}")
        if d.get("version", _VERSION) != _VERSION:
            raise SceneError("version", f"supported versions: {_VERSION}, got {d['version']!r}")
        if "obstacles" not in d:
            raise SceneError("obstacles", "missing (a list of obstacle objects)")
        items = d["obstacles"]
        if not isinstance(items, Sequence) or isinstance(items, (str, bytes)):
            raise SceneError("obstacles", f"expected a list, got {type(items).__name__}")
        obstacles = tuple(Obstacle.from_dict(item, where=f"obstacles[{i}]", base_dir=base_dir)
                          for i, item in enumerate(items))
        return cls(obstacles)

    def save(self, path: str | Path, *, inline_meshes: bool = False) -> None:
        """Write the scene as JSON to ``path``; mesh files are referred to relative to
        its folder (as :meth:`load` resolves them), so the pair round-trips anywhere."""
        target = Path(path)
        doc = self.to_dict(inline_meshes=inline_meshes)
        folder = target.resolve().parent
        for obstacle in doc["obstacles"]:
            if "file" in obstacle:
                obstacle["file"] = os.path.relpath(obstacle["file"], folder)
        target.write_text(json.dumps(doc, indent=1))

    @classmethod
    def load(cls, path: str | Path) -> Scene:
        """Read and validate a JSON scene file (mesh files relative to its folder)."""
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as exc:
            raise SceneError("<file>", f"cannot read {p}: {exc}") from exc
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SceneError("<file>", f"{p} is not valid JSON: {exc}") from exc
        return cls.from_dict(data, base_dir=p.parent)
