"""Robot models: a Pinocchio kinematic/dynamic model, its capsule collision model and limits.

:class:`Robot` bundles what every geometry module needs: the ``pinocchio.Model`` (joints,
inertials, frames), the ``pinocchio.GeometryModel`` of the collision geometry (one object
per link, no collision pairs added), the joint limits (position, velocity, torque), the
end-effector frame and the geometry pairs that must never be checked (adjacent links).

:func:`load_robot` loads a shipped model (:func:`available_robots`); :func:`load_robot_from_file`
loads a user's MJCF or URDF file. An MJCF file is compiled by MuJoCo too (the one source
for the MuJoCo validation), which gives the limits Pinocchio's reader drops: velocity
limits from ``<custom><numeric name="velocity_limit/<joint>" data="..."/>`` and torque
limits from the actuators driving each joint (a motor's ``ctrlrange`` times its gain and
``gear``, any actuator's ``forcerange`` times ``gear``; a position or velocity servo's
``ctrlrange`` is a range of targets and bounds no torque), summed over the joint's
actuators and clipped by the joint's ``actuatorfrcrange``. Missing limits are ``inf``.

Pinocchio's MJCF reader has gotchas (architecture.md) which are turned into a
:class:`~promplan.errors.ModelError` naming the unsupported element: several top-level
bodies, ``<frame>``, ``<replicate>``, ``<include>``, a non-unit joint axis or
``axisangle`` axis, free and ball joints (and any joint that is not a 1-DoF hinge/slide).

A URDF ``<mimic joint="primary" multiplier="m" offset="o">`` joint is no DoF of its own:
it is a Pinocchio ``JointModelMimic`` that follows ``q_mimic = m q_primary + o``
(:class:`MimicJoint`), so the robot's configuration holds the independent joints only and
forward kinematics, frame Jacobians (the mimic's motion in the primary's column) and the
collision geometry follow the rule. The primary's position and velocity limits are
narrowed so that every joint mimicking it stays within its own limits.
"""

from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, fields
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple

import mujoco
import numpy as np
import pinocchio as pin

from promplan.errors import InvalidInputError, ModelError
from promplan.geometry.models import available_robots, model_path
from promplan.geometry.robot_geometry import (
    check_mesh_hulls_agree,
    convex_mesh_geometries,
    mjcf_explicit_pairs,
    mjcf_filtered_pairs,
)
from promplan.validation import FloatArray, as_array, check_choice, check_int, freeze

__all__ = [
    "FRAME_KINDS",
    "MimicJoint",
    "Robot",
    "available_robots",
    "load_robot",
    "load_robot_from_file",
]

FRAME_KINDS: dict[str, Any] = {
    "site": pin.FrameType.OP_FRAME,
    "body": pin.FrameType.BODY,
    "joint": pin.FrameType.JOINT,
    "fixed_joint": pin.FrameType.FIXED_JOINT,
    "sensor": pin.FrameType.SENSOR,
}
"""Frame types by name, in the order :meth:`Robot.frame_id` prefers them when frames of
several types share a name (an MJCF ``<site>`` is an ``OP_FRAME``, a ``<body>`` or URDF
``<link>`` a ``BODY``)."""


def _frame_indices_by_name(model: Any) -> dict[str, list[int]]:
    """Frame indices of every frame name of a ``pinocchio.Model``, in model order."""
    out: dict[str, list[int]] = {}
    for i, f in enumerate(model.frames):
        out.setdefault(str(f.name), []).append(i)
    return out


def _pick_frame(model: Any, frame: str, candidates: list[int], kind: str | None,
                argument: str = "frame") -> int:
    """The frame among ``candidates`` (indices of the frames named ``frame``) of the most
    preferred type (:data:`FRAME_KINDS`, or only ``kind``); InvalidInputError if several
    of that type share the name or none is of ``kind``."""
    types = [FRAME_KINDS[kind]] if kind is not None else list(FRAME_KINDS.values())
    for frame_type in types:
        ids = [i for i in candidates if model.frames[i].type == frame_type]
        if len(ids) == 1:
            return ids[0]
        if ids:
            raise InvalidInputError(
                argument, f"a frame name unique among the {_kind_of(frame_type)} frames",
                f"{frame!r}, the name of frames {ids}")
    have = sorted({_kind_of(model.frames[i].type) for i in candidates})
    raise InvalidInputError("kind", f"one of {have} for frame {frame!r}", repr(kind))


def _kind_of(frame_type: Any) -> str:
    """The :data:`FRAME_KINDS` name of a Pinocchio frame type."""
    for kind, value in FRAME_KINDS.items():
        if value == frame_type:
            return kind
    return str(frame_type)

_UNIT_TOL = 1e-9
_VELOCITY_PREFIX = "velocity_limit/"
_JOINT_TRANSMISSIONS = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
# Activation dynamics whose force input stays within the control range (or none).
_INPUT_BOUNDED_BY_CTRL = (int(mujoco.mjtDyn.mjDYN_NONE), int(mujoco.mjtDyn.mjDYN_FILTER),
                          int(mujoco.mjtDyn.mjDYN_FILTEREXACT))


class MimicJoint(NamedTuple):
    """A URDF ``<mimic>`` joint: ``q = multiplier * q[primary_index] + offset``.

    Attributes
    ----------
    name : str
        The mimicking joint (no DoF of the robot: not in ``robot.joint_names``).
    primary : str
        The joint it follows (an independent joint, ``robot.joint_names[primary_index]``).
    primary_index : int
        Index of the primary in the robot's configuration vector.
    multiplier : float
        ``m`` [rad/rad, m/m, rad/m or m/rad as the two joints' types are].
    offset : float
        ``o`` [rad or m, the mimic joint's unit].
    kind : str
        The mimic joint's own type, ``"revolute"`` or ``"prismatic"``.
    q_min, q_max : float
        The mimic joint's own position limits in the file [rad or m] (the primary's
        limits are narrowed so that ``m q_primary + o`` stays within them).
    """

    name: str
    primary: str
    primary_index: int
    multiplier: float
    offset: float
    kind: str
    q_min: float
    q_max: float

    def positions(self, Q: Any) -> FloatArray:
        """Mimic joint positions ``(N,)`` [rad or m] along a trajectory ``Q (N, n)``."""
        q: FloatArray = (self.multiplier * np.asarray(Q, dtype=float)[..., self.primary_index]
                         + self.offset)
        return q


@dataclass(frozen=True, eq=False)
class Robot:
    """A fixed-base robot with 1-DoF joints (nq = nv = ``n_dofs``), possibly with URDF
    mimic joints that follow them (no DoFs of their own: ``mimic_joints``).

    Attributes
    ----------
    name : str
        Model name (``"arm7"``, ``"bimanual14"`` or the file's model name).
    model : pinocchio.Model
        Kinematics and dynamics; its ``lowerPositionLimit`` / ``upperPositionLimit`` /
        ``velocityLimit`` / ``effortLimit`` are set to the arrays below.
    collision_model : pinocchio.GeometryModel
        Collision geometry (capsules for the shipped models), one object per link, named
        after the link; no collision pairs are added (the collision module adds them).
    mjcf_path : Path | None
        The MJCF source (also loadable by MuJoCo), None for a URDF robot.
    n_dofs : int
        Number of independent joints n (mimic joints are not counted).
    joint_names : tuple of str
        Independent joint names in configuration order.
    q_min, q_max : (n,) [rad or m]
        Position limits (``-inf`` / ``inf`` for an unlimited joint).
    v_max : (n,) [rad/s or m/s]
        Velocity limits (``inf`` when the file gives none).
    tau_max : (n,) [N m or N]
        Torque (force) limits (``inf`` when the file gives none).
    end_effector : str
        Default end-effector frame name.
    adjacent_pairs : tuple of (str, str)
        Collision geometry name pairs never checked: geometries on the same joint, or on
        a joint and its parent joint (parent-child links; all links welded to the world,
        the ``base_links``, are one rigid group adjacent to the first moving links), and
        the ``filtered_pairs``; an MJCF's explicit ``<contact><pair>`` of geoms on two
        bodies is never in it (MuJoCo collides those whatever the adjacency:
        :func:`promplan.geometry.robot_geometry.mjcf_explicit_pairs`).
    base_links : tuple of str
        Collision geometry names fixed to the world (never move).
    end_effectors : tuple of str
        All end-effector frames (``("left_ee", "right_ee")`` for the bimanual model).
    source_path : Path | None
        The file the robot was loaded from (MJCF or URDF).
    filtered_pairs : tuple of (str, str)
        The pairs an MJCF's own contact filtering never lets MuJoCo collide (bodies in
        ``<contact><exclude>``, disjoint ``contype``/``conaffinity`` bits, no explicit
        ``<pair>``): part of ``adjacent_pairs``, so the checker skips them as the MuJoCo
        validation does (:func:`promplan.geometry.robot_geometry.mjcf_filtered_pairs`).
    mimic_joints : tuple of MimicJoint
        The URDF ``<mimic>`` joints, in model order (Pinocchio ``JointModelMimic`` joints
        of ``model``, with no configuration coordinate of their own).
    package_dirs : tuple of str
        The ``package_dirs`` the robot was loaded with (URDF mesh lookup).
    source_digest : str
        SHA-256 of ``source_path``'s bytes when it was loaded (``""`` if unknown).

    Pickling (and ``copy.deepcopy``) a robot with mimic joints reloads ``source_path``
    with the same arguments instead of serialising its Pinocchio model (Pinocchio 4.1
    writes a ``JointModelMimic`` that crashes the process when the copy is used): the
    other attributes and the model's limit arrays are restored as they were, and a
    :class:`~promplan.errors.ModelError` is raised if the file is gone or has changed.
    """

    name: str
    model: Any = field(repr=False)
    collision_model: Any = field(repr=False)
    mjcf_path: Path | None
    n_dofs: int
    joint_names: tuple[str, ...]
    q_min: FloatArray
    q_max: FloatArray
    v_max: FloatArray
    tau_max: FloatArray
    end_effector: str
    adjacent_pairs: tuple[tuple[str, str], ...]
    base_links: tuple[str, ...]
    end_effectors: tuple[str, ...] = ()
    source_path: Path | None = None
    filtered_pairs: tuple[tuple[str, str], ...] = ()
    mimic_joints: tuple[MimicJoint, ...] = ()
    package_dirs: tuple[str, ...] = ()
    source_digest: str = field(default="", repr=False)

    def __reduce_ex__(self, protocol: Any) -> Any:
        """Pickle support: the default one, or by reloading the file (mimic joints)."""
        if not self.mimic_joints:
            return super().__reduce_ex__(protocol)
        if self.source_path is None or not self.source_digest:
            raise ModelError(
                f"robot {self.name!r} has mimic joints and no known source file: it cannot "
                "be pickled (Pinocchio cannot serialise mimic joints); load it with "
                "load_robot_from_file")
        state = {f.name: getattr(self, f.name) for f in fields(self)
                 if f.name not in ("model", "collision_model")}
        model = self.model
        arrays = tuple(np.array(getattr(model, a), dtype=float) for a in _MODEL_LIMITS)
        sizes = (int(model.njoints), int(model.nframes),
                 int(self.collision_model.ngeoms))
        return _unpickle_mimic_robot, (state, arrays, sizes)

    def new_data(self) -> tuple[Any, Any]:
        """Fresh ``(pinocchio.Data, pinocchio.GeometryData)`` work buffers for this robot."""
        return pin.Data(self.model), pin.GeometryData(self.collision_model)

    @property
    def q_mid(self) -> FloatArray:
        """(n,) mid-range configuration (0 for an unlimited joint)."""
        lo = np.where(np.isfinite(self.q_min), self.q_min, -np.pi)
        hi = np.where(np.isfinite(self.q_max), self.q_max, np.pi)
        mid: FloatArray = 0.5 * (lo + hi)
        return mid

    @property
    def frame_names(self) -> tuple[str, ...]:
        """Names of all Pinocchio frames (bodies, joints, sites), in model order (a body and
        a joint may share a name: :meth:`frame_id` resolves it)."""
        return tuple(f.name for f in self.model.frames)

    @property
    def link_names(self) -> tuple[str, ...]:
        """Names of the collision geometry objects (one per link)."""
        return tuple(g.name for g in self.collision_model.geometryObjects)

    def frame_id(self, frame: str, kind: str | None = None) -> int:
        """Index of frame ``frame`` in ``model.frames``.

        Pinocchio keeps one frame per body, joint, fixed joint and site, and MJCF and URDF
        name bodies and joints in separate namespaces, so a body and its joint may share
        a name (``<body name="wrist"><joint name="wrist"/>``). A name is resolved by the
        frame-type preference :data:`FRAME_KINDS`: a site (``OP_FRAME``), then a body
        (link), then a joint, then a fixed joint, then a sensor; ``kind`` picks a type
        explicitly.

        Parameters
        ----------
        frame : str
            Frame name (``robot.frame_names``).
        kind : str, optional
            One of :data:`FRAME_KINDS` (``"site"``, ``"body"``, ``"joint"``,
            ``"fixed_joint"``, ``"sensor"``): only frames of that type match.

        Raises
        ------
        InvalidInputError
            No frame has that name (or none of that ``kind``; the valid names or kinds are
            listed), an unknown ``kind``, or several frames of the chosen type share the
            name (their indices listed).
        """
        if kind is not None:
            check_choice("kind", kind, tuple(FRAME_KINDS))
        candidates = self._frames_by_name.get(frame) if isinstance(frame, str) else None
        if not candidates:
            names = dict.fromkeys(self.frame_names)
            raise InvalidInputError("frame", "one of " + ", ".join(repr(n) for n in names),
                                    repr(frame))
        return _pick_frame(self.model, frame, candidates, kind)

    @cached_property
    def _frames_by_name(self) -> dict[str, list[int]]:
        return _frame_indices_by_name(self.model)

    def check_configurations(self, Q: Any, name: str = "Q") -> FloatArray:
        """Validate a joint trajectory: finite, shape ``(N, n_dofs)``; returns it as float64."""
        return as_array(name, Q, (None, self.n_dofs))

    def random_configurations(self, n: int, rng: np.random.Generator) -> FloatArray:
        """(n, n_dofs) configurations uniform within the limits ([-pi, pi] if unlimited)."""
        n = check_int("n", n, low=0)
        lo = np.where(np.isfinite(self.q_min), self.q_min, -np.pi)
        hi = np.where(np.isfinite(self.q_max), self.q_max, np.pi)
        out: FloatArray = rng.uniform(lo, hi, size=(n, self.n_dofs))
        return out

    def mujoco_model(self) -> Any:
        """A ``mujoco.MjModel`` compiled from :attr:`mjcf_path` (same joint order).

        Raises
        ------
        ModelError
            If the robot has no MJCF source (loaded from URDF).
        """
        if self.mjcf_path is None:
            raise ModelError(f"robot {self.name!r} has no MJCF source (loaded from URDF)")
        return mujoco.MjModel.from_xml_path(str(self.mjcf_path))


_MODEL_LIMITS = ("lowerPositionLimit", "upperPositionLimit", "velocityLimit", "effortLimit")


def _unpickle_mimic_robot(state: dict[str, Any], arrays: tuple[FloatArray, ...],
                          sizes: tuple[int, int, int]) -> Robot:
    """Rebuild a pickled robot with mimic joints from its source file
    (:meth:`Robot.__reduce_ex__`)."""
    path = Path(state["source_path"])
    what = f"cannot unpickle robot {state['name']!r} (a robot with mimic joints is " \
        f"pickled as a reference to its file {str(path)!r})"
    if not path.is_file():
        raise ModelError(f"{what}: the file does not exist")
    if _file_digest(path) != state["source_digest"]:
        raise ModelError(f"{what}: the file has changed since the robot was loaded")
    fresh = load_robot_from_file(path, name=state["name"], end_effector=state["end_effector"],
                                 package_dirs=state["package_dirs"])
    model, geom = fresh.model, fresh.collision_model
    if (int(model.njoints), int(model.nframes), int(geom.ngeoms)) != sizes:
        raise ModelError(f"{what}: the reloaded model has (joints, frames, geometries) "
                         f"{(int(model.njoints), int(model.nframes), int(geom.ngeoms))}, the "
                         f"pickled one had {sizes}")
    for attribute, values in zip(_MODEL_LIMITS, arrays, strict=True):
        setattr(model, attribute, values)
    return Robot(model=model, collision_model=geom, **state)


def _file_digest(path: Path) -> str:
    """SHA-256 hex digest of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_robot(name: str) -> Robot:
    """Load a shipped robot model by name (one of :func:`available_robots`).

    Examples
    --------
    >>> robot = load_robot("arm7")
    >>> robot.n_dofs, robot.end_effector
    (7, 'ee')
    """
    check_choice("name", name, available_robots())
    return load_robot_from_file(model_path(name), name=name)


def load_robot_from_file(
    path: str | Path,
    *,
    name: str | None = None,
    end_effector: str | None = None,
    package_dirs: tuple[str, ...] = (),
) -> Robot:
    """Load a fixed-base robot from an MJCF (``.xml``) or URDF (``.urdf``) file.

    Parameters
    ----------
    path : str or Path
        The model file; the format is chosen from the root element (``<mujoco>`` or
        ``<robot>``).
    name : str, optional
        Robot name (default: the file's model name).
    end_effector : str, optional
        Default end-effector frame. Default: the sites whose name ends in ``ee`` (MJCF),
        else the last frame of the model.
    package_dirs : tuple of str
        Where URDF ``package://`` mesh paths are resolved.

    A URDF ``<mimic>`` joint is no DoF of the robot (:class:`MimicJoint`,
    ``Robot.mimic_joints``): its primary's position and velocity limits are narrowed so
    that ``multiplier * q_primary + offset`` stays within the mimic's own limits.

    Raises
    ------
    ModelError
        The file is missing, malformed, uses an unsupported feature (named: e.g. a URDF
        ``<capsule>`` geometry, which urdfdom drops), or a joint's
        lower position limit exceeds its upper one (joint and values named); a URDF mimic
        joint that follows a mimic, an unknown or a fixed joint, comes before its primary
        in Pinocchio's joint order, sits on a fixed joint, or whose limits no position of
        its primary satisfies (both joints named).
    InvalidInputError
        ``end_effector`` is not a frame of the model (valid names listed).
    """
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"robot model file {str(path)!r} does not exist")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ModelError(f"{path.name}: not well-formed XML ({exc})") from exc
    if root.tag == "mujoco":
        return _load_mjcf(path, root, name, end_effector)
    if root.tag == "robot":
        return _load_urdf(path, root, name, end_effector, package_dirs)
    raise ModelError(
        f"{path.name}: unknown robot format with root element <{root.tag}>; "
        "expected <mujoco> (MJCF) or <robot> (URDF)"
    )


# --- MJCF ----------------------------------------------------------------------------

def _check_unit(path: Path, what: str, text: str | None, n: int = 3) -> None:
    if text is None:
        return
    try:
        values = [float(v) for v in text.split()]
    except ValueError as exc:
        raise ModelError(f"{path.name}: {what} {text!r} is not numeric") from exc
    norm = math.sqrt(sum(v * v for v in values[:n]))
    if len(values) < n or abs(norm - 1.0) > _UNIT_TOL:
        raise ModelError(
            f"{path.name}: {what} {text!r} is not a unit vector (norm {norm:.6g}); "
            "Pinocchio's MJCF reader needs unit axes: normalise it"
        )


def check_mjcf(path: Path, root: ET.Element) -> None:
    """Raise ModelError for the MJCF features Pinocchio's reader gets wrong or rejects."""
    for tag in ("frame", "replicate", "include", "freejoint", "composite", "flexcomp",
                "attach"):
        found = root.find(f".//{tag}")
        if found is not None:
            raise ModelError(
                f"{path.name}: <{tag}> is not supported (Pinocchio's MJCF reader); "
                "flatten the model into nested <body> elements"
            )
    worldbody = root.find("worldbody")
    static = [] if worldbody is None else [g.get("name", "<unnamed>")
                                            for g in worldbody.findall("geom")]
    if static:
        raise ModelError(
            f"{path.name}: <geom> {static} directly under <worldbody> is static world "
            "geometry: Pinocchio attaches it to the robot's base, so the collision checker "
            "would never check it against the links while MuJoCo would; remove it from the "
            "robot model and give it as scene obstacles (the validation gets the scene too)")
    bodies = [] if worldbody is None else worldbody.findall("body")
    if len(bodies) != 1:
        names = [b.get("name", "<unnamed>") for b in bodies]
        raise ModelError(
            f"{path.name}: expected exactly one top-level <body> under <worldbody>, found "
            f"{len(bodies)} {names}; Pinocchio reads only the first: put the robot under "
            "one root body"
        )
    for joint in root.iter("joint"):
        label = f"joint {joint.get('name', '<unnamed>')!r}"
        kind = joint.get("type", "hinge")
        if kind not in ("hinge", "slide"):
            raise ModelError(
                f"{path.name}: {label} has type {kind!r}; only fixed-base robots with "
                "'hinge' or 'slide' joints are supported (no free or ball joints)"
            )
        _check_unit(path, f"{label} axis", joint.get("axis"))
    for element in root.iter():
        if "axisangle" in element.attrib:
            label = f"<{element.tag} name={element.get('name', '<unnamed>')!r}> axisangle"
            _check_unit(path, label, element.get("axisangle"))


def _actuator_force_bound(mj: Any, a: int) -> float:
    """Largest ``|actuator_force|`` actuator ``a`` can produce (before its gear), or inf.

    MuJoCo's actuator force is ``gain * input + bias``, then clamped to ``forcerange`` if
    ``forcelimited``. A motor-like actuator (fixed gain, no bias: ``<motor>``, a
    ``<general>`` with only ``gainprm``) is bounded by ``|gain| * ctrlrange`` when
    ``ctrllimited`` (or by ``actrange`` for an activation-driven one with ``actlimited``;
    a filter's activation stays within the control range too). A servo (``<position>``,
    ``<velocity>``, any bias or state-dependent gain) has ``ctrlrange`` as a range of
    targets, not of forces: only ``forcerange`` bounds it.
    """
    bound = math.inf
    # (int(): a numpy integer compared with a MuJoCo enum by ``in`` is never equal.)
    if (int(mj.actuator_gaintype[a]) == int(mujoco.mjtGain.mjGAIN_FIXED)
            and int(mj.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_NONE)):
        gain = abs(float(mj.actuator_gainprm[a, 0]))
        dyn = int(mj.actuator_dyntype[a])
        if dyn != int(mujoco.mjtDyn.mjDYN_NONE) and mj.actuator_actlimited[a]:
            bound = gain * float(np.max(np.abs(mj.actuator_actrange[a])))
        elif mj.actuator_ctrllimited[a] and dyn in _INPUT_BOUNDED_BY_CTRL:
            bound = gain * float(np.max(np.abs(mj.actuator_ctrlrange[a])))
    if mj.actuator_forcelimited[a]:
        bound = min(bound, float(np.max(np.abs(mj.actuator_forcerange[a]))))
    return bound


def _actuator_torque_limits(mj: Any) -> FloatArray:
    """(njnt,) torque limit per joint [N m or N] from the MJCF's actuators.

    The joint torque is the sum over the actuators with a joint transmission of ``gear *
    actuator_force``, so the limit is the sum of ``|gear| *`` :func:`_actuator_force_bound`,
    clipped by the joint's ``actuatorfrcrange`` when ``actuatorfrclimited`` (MuJoCo clamps
    the summed actuator force on the joint to it). Asymmetric ranges count by their larger
    magnitude. A joint without actuators, or with an unbounded one, gets inf (or its
    actuatorfrcrange).
    """
    tau_max = np.zeros(mj.njnt)
    driven = np.zeros(mj.njnt, dtype=bool)
    for a in range(mj.nu):
        if int(mj.actuator_trntype[a]) not in _JOINT_TRANSMISSIONS:
            continue
        joint = int(mj.actuator_trnid[a, 0])
        tau_max[joint] += abs(float(mj.actuator_gear[a, 0])) * _actuator_force_bound(mj, a)
        driven[joint] = True
    tau_max[~driven] = np.inf
    for j in np.flatnonzero(mj.jnt_actfrclimited):
        tau_max[j] = min(tau_max[j], float(np.max(np.abs(mj.jnt_actfrcrange[j]))))
    return tau_max


def _mujoco_limits(mj: Any, joint_names: tuple[str, ...], path: Path) -> tuple[
        FloatArray, FloatArray, FloatArray, FloatArray]:
    """(q_min, q_max, v_max, tau_max) from a compiled MuJoCo model, in Pinocchio order."""
    n = len(joint_names)
    if mj.njnt != n:
        raise ModelError(f"{path.name}: MuJoCo has {mj.njnt} joints, Pinocchio {n}")
    q_min = np.full(n, -np.inf)
    q_max = np.full(n, np.inf)
    v_max = np.full(n, np.inf)
    for j in range(n):
        mj_name = mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_JOINT, j)
        if mj_name and mj_name != joint_names[j]:
            raise ModelError(
                f"{path.name}: joint order differs between MuJoCo ({mj_name!r}) and "
                f"Pinocchio ({joint_names[j]!r}) at index {j}"
            )
        if mj.jnt_limited[j]:
            q_min[j], q_max[j] = mj.jnt_range[j]
    tau_max = _actuator_torque_limits(mj)
    index = {name: j for j, name in enumerate(joint_names)}
    for k in range(mj.nnumeric):
        key = mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_NUMERIC, k) or ""
        if not key.startswith(_VELOCITY_PREFIX):
            continue
        joint_name = key[len(_VELOCITY_PREFIX):]
        if joint_name not in index:
            raise ModelError(
                f"{path.name}: <numeric name={key!r}> names no joint; joints: "
                + ", ".join(joint_names)
            )
        value = float(mj.numeric_data[mj.numeric_adr[k]])
        if not value > 0:
            raise ModelError(f"{path.name}: <numeric name={key!r}> must be > 0, got {value}")
        v_max[index[joint_name]] = value
    return q_min, q_max, v_max, tau_max


def _load_mjcf(path: Path, root: ET.Element, name: str | None,
               end_effector: str | None) -> Robot:
    check_mjcf(path, root)
    try:
        mj = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        raise ModelError(f"{path.name}: MuJoCo cannot compile the model: {exc}") from exc
    try:
        model = pin.buildModelFromMJCF(str(path))
        geom = pin.buildGeomFromMJCF(model, str(path), pin.GeometryType.COLLISION)
    except (RuntimeError, ValueError) as exc:
        raise ModelError(f"{path.name}: Pinocchio cannot read the model: {exc}") from exc
    _check_joints(model, path)
    joint_names = _independent_joint_names(model)
    limits = _mujoco_limits(mj, joint_names, path)
    _check_placements_agree(model, mj, path, limits)
    convex_mesh_geometries(geom, path)
    check_mesh_hulls_agree(model, geom, mj, path)
    sites = tuple(
        f.name for f in model.frames
        if f.type == pin.FrameType.OP_FRAME and f.name.endswith("ee")
    )
    filtered = mjcf_filtered_pairs(model, geom, mj, path)
    return _make_robot(name or root.get("model") or path.stem, model, geom, path, path,
                       limits, end_effector, sites, filtered,
                       mjcf_explicit_pairs(model, geom, mj))


def _check_placements_agree(model: Any, mj: Any, path: Path,
                            limits: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
                            tol: float = 1e-6) -> None:
    """Raise ModelError unless Pinocchio and MuJoCo place every named body at the same
    world pose (at the reference configuration and at a second one inside the limits):
    what Pinocchio's MJCF reader silently gets wrong (a pose on the root body, which it
    ignores) would otherwise make the collision checker and the MuJoCo validation
    disagree about the same trajectory."""
    data = model.createData()
    mjd = mujoco.MjData(mj)
    lo, hi = limits[0], limits[1]
    q_ref = np.array(mj.qpos0, dtype=float)
    bounded = np.isfinite(lo) & np.isfinite(hi)
    q_mid = q_ref + 0.3
    q_mid[bounded] = 0.6 * lo[bounded] + 0.4 * hi[bounded]  # (inside the limits)
    bodies = [(f.name, i) for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY]
    for q in (q_ref, q_mid):
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        mjd.qpos[:] = q
        mujoco.mj_kinematics(mj, mjd)
        for name, i in bodies:
            b = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, name)
            if b < 0:
                continue
            ours = data.oMf[i]
            gap = float(np.linalg.norm(np.asarray(ours.translation) - mjd.xpos[b]))
            turn = float(np.abs(np.asarray(ours.rotation) - mjd.xmat[b].reshape(3, 3)).max())
            if gap > tol or turn > 1e-6:
                raise ModelError(
                    f"{path.name}: Pinocchio places body {name!r} at "
                    f"{np.round(ours.translation, 6).tolist()} and MuJoCo at "
                    f"{np.round(mjd.xpos[b], 6).tolist()} (rotations differ by {turn:.2g}); "
                    "Pinocchio's MJCF reader ignores a pos/quat/euler on the root <body>: "
                    "give the root body the identity pose and move the offset into its "
                    "child bodies and geoms (or into the scene)")


# --- URDF ----------------------------------------------------------------------------

_URDF_MOVING = ("revolute", "prismatic")
_CLIP_TOL = 1e-12  # [rad or m] a mimic range exceeded by less than this is not clipped


class _MimicTag(NamedTuple):
    """A parsed ``<mimic>`` element (before Pinocchio builds the model)."""

    name: str
    primary: str
    multiplier: float
    offset: float
    kind: str


def _mimic_number(path: Path, joint: str, element: ET.Element, attribute: str,
                  default: float) -> float:
    text = element.get(attribute)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise ModelError(f"{path.name}: joint {joint!r} <mimic {attribute}={text!r}> must be a "
                         "finite number")
    return value


#: The URDF geometry elements urdfdom reads, with their required attributes.
_URDF_SHAPES = {"box": ("size",), "cylinder": ("radius", "length"), "sphere": ("radius",),
                "mesh": ("filename",)}


def _check_urdf_geometries(path: Path, root: ET.Element) -> None:
    """Refuse the ``<collision>`` / ``<visual>`` geometry urdfdom cannot read.

    urdfdom (Pinocchio's URDF reader) only prints an error to stderr for a geometry it
    does not know (``<capsule>``, a ROS 2 / Gazebo extension) or lacking a required
    attribute, and drops that link's collision geometry (a bad ``<visual>`` drops it
    too); of a ``<geometry>`` with several shapes it reads the first only: the robot
    would load with links the collision checker cannot see.

    Raises
    ------
    ModelError
        Naming the link, the element and what it lacks; for a capsule, suggesting a
        cylinder with a sphere at each end (or a mesh).
    """
    for link in root.findall("link"):
        name = link.get("name", "<unnamed>")
        for tag in ("collision", "visual"):
            for element in link.findall(tag):
                where = f"{path.name}: link {name!r} <{tag}>"
                geometries = element.findall("geometry")
                shapes = list(geometries[0]) if len(geometries) == 1 else []
                if len(shapes) != 1:
                    raise ModelError(
                        f"{where} must hold one <geometry> with one shape "
                        f"({', '.join(_URDF_SHAPES)}); found {len(geometries)} <geometry> "
                        f"and {len(shapes)} shapes (the URDF reader drops the link's "
                        "geometry without one and ignores all but the first): give each "
                        "shape its own <collision>")
                shape = shapes[0]
                if shape.tag not in _URDF_SHAPES:
                    hint = (" (a capsule: a <cylinder> of the same radius and length with a "
                            "<sphere> <collision> at each end, or a <mesh>)"
                            if shape.tag == "capsule" else "")
                    raise ModelError(
                        f"{where} has a <{shape.tag}> geometry, which the URDF reader "
                        f"(urdfdom) does not know and would drop with the link's collision "
                        f"geometry; use one of {', '.join(_URDF_SHAPES)}{hint}")
                missing = [a for a in _URDF_SHAPES[shape.tag] if shape.get(a) is None]
                if missing:
                    raise ModelError(
                        f"{where} <{shape.tag}> lacks the attribute(s) {', '.join(missing)}: "
                        "the URDF reader (urdfdom) would drop the link's collision geometry")


def _parse_urdf_joints(path: Path, root: ET.Element) -> dict[str, _MimicTag]:
    """Check the URDF's joint types and parse its ``<mimic>`` elements (by mimic name).

    Only the ``<joint>`` children of ``<robot>`` are joints (a ``<transmission>`` names
    its joints with ``<joint>`` elements too).

    Raises
    ------
    ModelError
        A joint type other than revolute, prismatic, fixed; a ``<mimic>`` on a fixed
        joint, without a ``joint`` attribute, naming an unknown or fixed joint, or
        naming itself or a joint that is itself a mimic (a chain of mimics); a non-numeric
        ``multiplier`` / ``offset``.
    """
    kinds: dict[str, str] = {}
    tags: dict[str, _MimicTag] = {}
    for joint in root.findall("joint"):
        name = joint.get("name", "<unnamed>")
        kind = joint.get("type", "")
        if kind not in (*_URDF_MOVING, "fixed"):
            raise ModelError(
                f"{path.name}: joint {name!r} has type {kind!r}; "
                "only 'revolute', 'prismatic' and 'fixed' joints are supported "
                "(no continuous, floating or planar joints)"
            )
        kinds[name] = kind
        mimic = joint.find("mimic")
        if mimic is None:
            continue
        if kind == "fixed":
            raise ModelError(f"{path.name}: fixed joint {name!r} has a <mimic>: a fixed "
                             "joint has no position to follow another joint with; remove it")
        primary = mimic.get("joint")
        if not primary:
            raise ModelError(f"{path.name}: joint {name!r} has a <mimic> without a 'joint' "
                             "attribute (the joint it follows)")
        tags[name] = _MimicTag(name, primary, _mimic_number(path, name, mimic, "multiplier", 1.0),
                               _mimic_number(path, name, mimic, "offset", 0.0), kind)
    for tag in tags.values():
        if tag.primary not in kinds:
            raise ModelError(
                f"{path.name}: joint {tag.name!r} mimics joint {tag.primary!r}, which is not "
                "a joint of the model; joints: " + ", ".join(repr(k) for k in kinds))
        if kinds[tag.primary] not in _URDF_MOVING:
            raise ModelError(f"{path.name}: joint {tag.name!r} mimics the fixed joint "
                             f"{tag.primary!r}; a mimic must follow a revolute or prismatic "
                             "joint")
        if tag.primary == tag.name:
            raise ModelError(f"{path.name}: joint {tag.name!r} mimics itself; name the joint "
                             "it follows in <mimic joint=...>, or remove the <mimic>")
        if tag.primary in tags:
            root_tag = tags[tag.primary]
            raise ModelError(
                f"{path.name}: joint {tag.name!r} mimics joint {tag.primary!r}, which itself "
                f"mimics {root_tag.primary!r}: chains of mimic joints are not supported "
                f"(Pinocchio); let {tag.name!r} mimic {root_tag.primary!r} directly with "
                f"multiplier {tag.multiplier * root_tag.multiplier:g} and offset "
                f"{tag.multiplier * root_tag.offset + tag.offset:g}")
    return tags


def _order_advice(root: ET.Element, tag: _MimicTag) -> str:
    """How to get a mimic's primary before it in Pinocchio's joint order.

    Pinocchio adds joints depth first, a link's child joints (fixed ones included) in name
    order, so the order is decided at the link where the two joints' chains part: by the
    names of the two joints leaving it (the tops of the two branches).
    """
    parent_link: dict[str, str] = {}
    for joint in root.findall("joint"):
        parent = joint.find("parent")
        parent_link[joint.get("name", "")] = "" if parent is None else parent.get("link", "")
    joint_into = {c.get("link", ""): j.get("name", "") for j in root.findall("joint")
                  for c in j.findall("child")}

    def chain(joint: str) -> list[str]:  # the joint and the joints above it, bottom up
        out = [joint]
        while (above := joint_into.get(parent_link.get(out[-1], ""))) and above not in out:
            out.append(above)
        return out

    above_mimic, above_primary = chain(tag.name), chain(tag.primary)
    if tag.name in above_primary:
        swap = (f"let {tag.primary!r} mimic {tag.name!r} (multiplier "
                f"{1.0 / tag.multiplier:g}, offset {-tag.offset / tag.multiplier:g})"
                if tag.multiplier != 0.0 else "give the primary its own chain")
        return (f"{tag.name!r} is above its primary on the chain, so no renaming helps: {swap}")
    links = {parent_link.get(j, "") for j in above_primary}
    for top in above_mimic:
        link = parent_link.get(top, "")
        if link in links:
            other = next(j for j in above_primary if parent_link.get(j, "") == link)
            return (f"their branches part at link {link!r}, where joint {top!r}"
                    f"{_towards(top, tag.name)} sorts before {other!r}"
                    f"{_towards(other, tag.primary)}: rename {other!r} or {top!r} so that "
                    f"{other!r} sorts first")
    return f"make {tag.primary!r} precede {tag.name!r}"


def _towards(top: str, joint: str) -> str:
    """``" (towards 'joint')"`` unless the branch's top joint is that joint."""
    return "" if top == joint else f" (towards {joint!r})"


def _build_urdf_model(path: Path, root: ET.Element,
                      tags: dict[str, _MimicTag]) -> tuple[Any, Any]:
    """``(model, plain)``: the Pinocchio model with mimic joints, and the model without
    them (every joint independent, with its own limits as Pinocchio read them)."""
    try:
        plain = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        raise ModelError(f"{path.name}: Pinocchio cannot read the model: {exc}") from exc
    if not tags:
        return plain, plain
    for tag in tags.values():
        # (Pinocchio adds joints depth first; a mimic needs its primary added before it)
        if plain.getJointId(tag.primary) > plain.getJointId(tag.name):
            raise ModelError(
                f"{path.name}: mimic joint {tag.name!r} comes before its primary "
                f"{tag.primary!r} in Pinocchio's joint order (depth first, a link's child "
                "joints by name), and Pinocchio needs the primary first; "
                + _order_advice(root, tag))
    try:
        model = pin.buildModelFromUrdf(str(path), mimic=True)
    except (RuntimeError, ValueError) as exc:
        raise ModelError(f"{path.name}: Pinocchio cannot read the mimic joints: {exc}") from exc
    return model, plain


def _mimic_joints(path: Path, model: Any, plain: Any, tags: dict[str, _MimicTag],
                  joint_names: tuple[str, ...]) -> tuple[MimicJoint, ...]:
    """The :class:`MimicJoint` records of a model built with mimic joints, checked against
    the file (each is a ``JointModelMimic`` with the file's multiplier and offset)."""
    out = []
    for j in range(1, model.njoints):
        name = str(model.names[j])
        joint = model.joints[j]
        is_mimic = joint.shortname() == "JointModelMimic"
        if is_mimic != (name in tags):
            raise ModelError(f"{path.name}: Pinocchio made joint {name!r} a "
                             f"{joint.shortname()}, the file {'a' if name in tags else 'no'} "
                             "mimic joint")
        if not is_mimic:
            continue
        tag = tags[name]
        mimic = joint.extract()
        if (abs(float(mimic.scaling) - tag.multiplier) > 1e-12 * (1 + abs(tag.multiplier))
                or abs(float(mimic.offset) - tag.offset) > 1e-12 * (1 + abs(tag.offset))):
            raise ModelError(f"{path.name}: Pinocchio read mimic joint {name!r} as multiplier "
                             f"{mimic.scaling:g}, offset {mimic.offset:g}; the file says "
                             f"{tag.multiplier:g}, {tag.offset:g}")
        iq = int(plain.joints[plain.getJointId(name)].idx_q)
        out.append(MimicJoint(name, tag.primary, joint_names.index(tag.primary),
                              tag.multiplier, tag.offset, tag.kind,
                              float(plain.lowerPositionLimit[iq]),
                              float(plain.upperPositionLimit[iq])))
    return tuple(out)


def _limits_with_mimics(path: Path, limits: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
                        mimics: tuple[MimicJoint, ...], plain: Any,
                        joint_names: tuple[str, ...]) -> tuple[
                            FloatArray, FloatArray, FloatArray, FloatArray]:
    """The primaries' limits narrowed so that every mimic joint stays within its own.

    With ``q_m = m q_p + o`` and the mimic's limits ``[lo_m, hi_m]``, the primary is
    restricted to ``[(lo_m - o) / m, (hi_m - o) / m]`` (ends swapped for ``m < 0``)
    intersected with its own range (a mimic range exceeded by less than 1e-12 is left
    alone), and its velocity limit to ``v_m / |m|``. The torque limit stays the primary
    joint's own.

    Raises
    ------
    ModelError
        No primary position keeps a mimic within its limits (the ranges are disjoint, or
        ``m = 0`` and the offset is outside them): both joints and ranges named.
    """
    q_min, q_max, v_max, tau_max = (np.array(x, dtype=float) for x in limits)
    # (what sets each primary's current lower / upper limit: its own limits or a mimic)
    lower_by: dict[int, MimicJoint | None] = {}
    upper_by: dict[int, MimicJoint | None] = {}
    for mimic in mimics:
        i, m, o = mimic.primary_index, mimic.multiplier, mimic.offset
        lo_m, hi_m = mimic.q_min, mimic.q_max
        if m == 0.0:
            if not lo_m - _CLIP_TOL <= o <= hi_m + _CLIP_TOL:
                raise ModelError(
                    f"{path.name}: mimic joint {mimic.name!r} (limits [{lo_m:g}, {hi_m:g}]) "
                    f"follows {_affine(mimic)}, a constant outside its limits, for any "
                    f"position of {joint_names[i]!r}: fix the limits, multiplier or offset")
            continue
        ends = sorted(((lo_m - o) / m, (hi_m - o) / m))
        slack = _CLIP_TOL / abs(m)
        if ends[0] > q_min[i] + slack:
            q_min[i] = ends[0]
            lower_by[i] = mimic
        if ends[1] < q_max[i] - slack:
            q_max[i] = ends[1]
            upper_by[i] = mimic
        v_m = float(plain.velocityLimit[plain.joints[plain.getJointId(mimic.name)].idx_v])
        if v_m > 0:
            v_max[i] = min(v_max[i], v_m / abs(m))
        if q_min[i] > q_max[i]:  # (this mimic against what set the other end)
            other = upper_by.get(i) if lower_by.get(i) is mimic else lower_by.get(i)
            p = joint_names[i]
            if other is None:
                raise ModelError(
                    f"{path.name}: {_mimic_needs(mimic)}, outside the limits of {p!r} "
                    f"[{limits[0][i]:g}, {limits[1][i]:g}]: fix the limits, multiplier or "
                    "offset")
            raise ModelError(
                f"{path.name}: mimic joints {mimic.name!r} and {other.name!r} conflict: "
                f"{_mimic_needs(mimic)}, {_mimic_needs(other)}, and no position of {p!r} "
                "satisfies both: fix the limits, multipliers or offsets")
    return q_min, q_max, v_max, tau_max


def _affine(mimic: MimicJoint) -> str:
    """``"m * 'primary' + o"`` (``- |o|`` for a negative offset, none for 0)."""
    o = mimic.offset
    tail = f" + {o:g}" if o > 0 else f" - {-o:g}" if o < 0 else ""
    return f"{mimic.multiplier:g} * {mimic.primary!r}{tail}"


def _mimic_needs(mimic: MimicJoint) -> str:
    """``"mimic joint 'x' (limits [.., ..], follows m * 'p' + o) needs 'p' in [lo, hi]"``:
    the primary positions that keep a mimic (multiplier != 0) within its limits."""
    m, o = mimic.multiplier, mimic.offset
    lo, hi = sorted(((mimic.q_min - o) / m + 0.0, (mimic.q_max - o) / m + 0.0))  # (no -0)
    return (f"mimic joint {mimic.name!r} (limits [{mimic.q_min:g}, {mimic.q_max:g}], follows "
            f"{_affine(mimic)}) needs {mimic.primary!r} in [{lo:g}, {hi:g}]")


def _load_urdf(path: Path, root: ET.Element, name: str | None, end_effector: str | None,
               package_dirs: tuple[str, ...]) -> Robot:
    _check_urdf_geometries(path, root)
    tags = _parse_urdf_joints(path, root)
    model, plain = _build_urdf_model(path, root, tags)
    try:
        geom = pin.buildGeomFromUrdf(model, str(path), pin.GeometryType.COLLISION,
                                     package_dirs=list(package_dirs))
    except (RuntimeError, ValueError) as exc:
        raise ModelError(f"{path.name}: Pinocchio cannot read the model: {exc}") from exc
    _check_joints(model, path)
    convex_mesh_geometries(geom, path)
    joint_names = _independent_joint_names(model)
    limits = (
        np.array(model.lowerPositionLimit, dtype=float),
        np.array(model.upperPositionLimit, dtype=float),
        np.where(model.velocityLimit > 0, model.velocityLimit, np.inf),
        np.where(model.effortLimit > 0, model.effortLimit, np.inf),
    )
    _check_position_limits(path, joint_names, limits[0], limits[1])
    mimics = _mimic_joints(path, model, plain, tags, joint_names)
    if mimics:
        _check_position_limits(path, tuple(mj.name for mj in mimics),
                               np.array([mj.q_min for mj in mimics]),
                               np.array([mj.q_max for mj in mimics]))
        limits = _limits_with_mimics(path, limits, mimics, plain, joint_names)
    return _make_robot(name or root.get("name") or path.stem, model, geom, None, path,
                       limits, end_effector, (), mimics=mimics, package_dirs=package_dirs)


# --- common --------------------------------------------------------------------------

def _independent_joint_names(model: Any) -> tuple[str, ...]:
    """Names of the joints of a Pinocchio model that have configuration coordinates, in
    configuration order (a mimic joint has none)."""
    return tuple(str(model.names[j]) for j in range(1, model.njoints) if model.joints[j].nq > 0)


def _check_joints(model: Any, path: Path) -> None:
    """Raise ModelError unless every joint is 1-DoF (nq = nv = 1) or a mimic joint (nq =
    nv = 0, following a 1-DoF joint), and at least one joint is independent."""
    if model.nq < 1:
        raise ModelError(f"{path.name}: the model has no joints")
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.shortname() == "JointModelMimic" and joint.nq == 0 and joint.nv == 0:
            continue
        if joint.nq != 1 or joint.nv != 1:
            raise ModelError(
                f"{path.name}: joint {model.names[j]!r} ({joint.shortname()}) has nq="
                f"{joint.nq}, nv={joint.nv}; only 1-DoF revolute/prismatic joints are supported"
            )


def compute_adjacent_pairs(model: Any, geom: Any) -> tuple[tuple[str, str], ...]:
    """Geometry name pairs on the same joint or on a joint and its parent joint."""
    objects = geom.geometryObjects
    pairs = []
    for a in range(len(objects)):
        ja = objects[a].parentJoint
        for b in range(a + 1, len(objects)):
            jb = objects[b].parentJoint
            if ja == jb or model.parents[ja] == jb or model.parents[jb] == ja:
                pairs.append((objects[a].name, objects[b].name))
    return tuple(pairs)


def _check_position_limits(path: Path, joint_names: tuple[str, ...], q_min: FloatArray,
                           q_max: FloatArray) -> None:
    """Raise ModelError naming every joint whose lower limit exceeds its upper one (or is
    NaN): URDF readers accept ``lower > upper``, and nothing built on the limits (the
    mid-range configuration, random configurations, limit checks) would mean anything.
    MuJoCo refuses such a ``range`` itself (``range[0] should be smaller than
    range[1]``), so this fires for URDF files."""
    bad = np.flatnonzero(~(q_min <= q_max))
    if bad.size:
        listed = "; ".join(f"joint {joint_names[j]!r}: lower {q_min[j]:g} > upper "
                           f"{q_max[j]:g}" for j in bad)
        raise ModelError(f"{path.name}: inverted position limits ({listed}); the lower "
                         "limit must not exceed the upper one: swap them")


def _last_frame_name(model: Any) -> str:
    """Name of the last frame of the model that its name resolves to (:meth:`Robot.frame_id`):
    the default end effector, so that it names exactly that frame (a joint named like
    its body resolves to the body)."""
    by_name = _frame_indices_by_name(model)
    for i in range(len(model.frames) - 1, -1, -1):
        name = model.frames[i].name
        try:
            if _pick_frame(model, name, by_name[name], None) == i:
                return str(name)
        except InvalidInputError:
            continue
    return str(model.frames[len(model.frames) - 1].name)


def _make_robot(name: str, model: Any, geom: Any, mjcf: Path | None, source: Path,
                limits: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
                end_effector: str | None, end_effectors: tuple[str, ...],
                filtered: tuple[tuple[str, str], ...] = (),
                explicit: tuple[tuple[str, str], ...] = (), *,
                mimics: tuple[MimicJoint, ...] = (),
                package_dirs: tuple[str, ...] = ()) -> Robot:
    q_min, q_max, v_max, tau_max = (np.array(x, dtype=float) for x in limits)
    joint_names = _independent_joint_names(model)
    _check_position_limits(source, joint_names, q_min, q_max)
    model.lowerPositionLimit = q_min
    model.upperPositionLimit = q_max
    model.velocityLimit = v_max
    model.effortLimit = tau_max
    freeze(q_min, q_max, v_max, tau_max)
    frames = tuple(f.name for f in model.frames)
    if end_effector is None:
        end_effector = end_effectors[0] if end_effectors else _last_frame_name(model)
    elif end_effector not in frames:
        raise InvalidInputError(
            "end_effector", "one of " + ", ".join(repr(f) for f in dict.fromkeys(frames)),
            repr(end_effector))
    else:  # (several frames of one type with that name: named in the error)
        _pick_frame(model, end_effector, _frame_indices_by_name(model)[end_effector], None,
                    "end_effector")
    base = tuple(g.name for g in geom.geometryObjects if g.parentJoint == 0)
    return Robot(
        name=name,
        model=model,
        collision_model=geom,
        mjcf_path=mjcf,
        n_dofs=int(model.nv),
        joint_names=joint_names,
        q_min=q_min,
        q_max=q_max,
        v_max=v_max,
        tau_max=tau_max,
        end_effector=end_effector,
        adjacent_pairs=tuple(p for p in dict.fromkeys(compute_adjacent_pairs(model, geom)
                                                      + filtered)
                             if frozenset(p) not in {frozenset(e) for e in explicit}),
        base_links=base,
        end_effectors=end_effectors or (end_effector,),
        source_path=source,
        filtered_pairs=filtered,
        mimic_joints=mimics,
        package_dirs=tuple(str(d) for d in package_dirs),
        source_digest=_file_digest(source),
    )
