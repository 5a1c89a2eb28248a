"""Compile a robot's MJCF and a :class:`~promplan.geometry.scene.Scene` into one MuJoCo model.

The robot's own MJCF (``Robot.mjcf_path``) is read with :class:`mujoco.MjSpec`; every
scene obstacle becomes a static geom of the world body (box, sphere, capsule, cylinder,
a half-space as an infinite plane, a mesh from its vertices and faces); the robot's
actuators are replaced by the ones the chosen controller needs (one per joint):

- ``"computed_torque"``: a torque motor per joint, ``ctrlrange = ±tau_max``;
- ``"position"``: a MuJoCo position servo per joint (``kp``, ``kv``; ``forcerange =
  ±tau_max``) with gravity compensation routed through the actuators
  (``body.gravcomp = 1``, ``joint.actgravcomp``), so the saturation bounds the sum.

The integrator is ``implicitfast`` (joint damping and the servos' ``kv`` integrated
implicitly, stable on the light wrist at 1 kHz) and the time step is ``sim_dt``.
Geom bookkeeping (which geom belongs to which link, which to which obstacle, which
link-obstacle pairs need distances) is precomputed once, so the simulation loop only
does array look-ups.

MuJoCo facts this relies on (architecture.md): contacts and joint limits are soft, so
they are detected from ``d.contact`` (``dist < 0``) and from ``qpos`` against the limits,
not prevented; geoms of bodies welded to the world (the robot's base links and all
obstacles) never collide with each other; a mesh collides as its convex hull.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from promplan.errors import ModelError, SceneError, SolverError
from promplan.geometry.robot import Robot, compute_adjacent_pairs
from promplan.geometry.robot_geometry import body_frame
from promplan.geometry.scene import Scene
from promplan.geometry.validation.arguments import check_real, check_real_array, check_scene
from promplan.validation import FloatArray, check_choice, freeze

__all__ = [
    "CONTROLLERS",
    "OBSTACLE_PREFIX",
    "OVERRIDDEN_FLAGS",
    "SimulationModel",
    "build_simulation_model",
    "spec_from_robot_and_scene",
]

CONTROLLERS: tuple[str, ...] = ("computed_torque", "position")
"""Valid controller names."""

OBSTACLE_PREFIX = "scene/"
"""MuJoCo geom names of scene obstacles are ``OBSTACLE_PREFIX + obstacle.name``."""

IntArray = npt.NDArray[np.int64]

OVERRIDDEN_FLAGS: tuple[tuple[Any, str, str], ...] = (
    (mujoco.mjtDisableBit.mjDSBL_CONTACT, "contact", "contacts"),
    (mujoco.mjtDisableBit.mjDSBL_CONSTRAINT, "constraint", "constraints (contacts included)"),
    (mujoco.mjtDisableBit.mjDSBL_ACTUATION, "actuation", "actuation"),
    (mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL, "clampctrl",
     "control clamping (the torque saturation)"),
)
"""``(MuJoCo disable bit, MJCF <flag> attribute, what it switches off)`` of the options
a robot's MJCF may disable that the validation enables again: with contacts or
constraints off MuJoCo detects no contact at all, without actuation the controller drives
nothing, without control clamping the torque motors do not saturate at ``tau_max``.
Physics switches such as gravity, springs, dampers or joint limits are the user's model
and are kept."""

_OBSTACLE_RGBA = (0.85, 0.25, 0.25, 0.6)
_PLANE_RGBA = (0.55, 0.55, 0.6, 1.0)


@dataclass(frozen=True, eq=False)
class SimulationModel:
    """A compiled MuJoCo model of robot + scene, with its index bookkeeping.

    Attributes
    ----------
    model : mujoco.MjModel
        The compiled model (time step ``sim_dt``, integrator ``implicitfast``).
    controller : str
        One of :data:`CONTROLLERS`; decides the actuators.
    joint_names : tuple of str
        The robot's joints, in the robot's configuration order.
    qpos_index, dof_index, actuator_index : (n,) int
        Address of joint j in ``qpos``, in ``qvel``, and its actuator.
    link_names : tuple of str
        Robot bodies that carry collision geoms (MuJoCo body names = link names).
    obstacle_names : tuple of str
        Scene obstacles (their scene names), then any collision geoms of the robot's
        MJCF world body (their geom names).
    geom_link : (ngeom,) int
        Index into ``link_names`` of each geom's link, ``-1`` for non-robot geoms.
    geom_obstacle : (ngeom,) int
        Index into ``obstacle_names``, ``-1`` for geoms that are no obstacle.
    distance_pairs : (P, 2) int
        ``(robot geom, obstacle geom)`` pairs whose distance is monitored: collidable
        robot geoms on moving bodies against collidable obstacle geoms.
    monitored_geoms : (G,) int
        Sorted ids of the robot geoms in ``distance_pairs`` (their poses are recorded).
    kp, kv : (n,)
        Position-servo gains [N m/rad, N m s/rad] (zeros for computed torque).
    non_convex_meshes : tuple of str
        Mesh obstacles that are not convex (and not declared ``convex=True``): MuJoCo
        collides their convex hull.
    notes : tuple of str
        Options of the robot's MJCF the validation overrode (:data:`OVERRIDDEN_FLAGS`).
    """

    model: Any
    controller: str
    joint_names: tuple[str, ...]
    qpos_index: IntArray
    dof_index: IntArray
    actuator_index: IntArray
    link_names: tuple[str, ...]
    obstacle_names: tuple[str, ...]
    geom_link: IntArray
    geom_obstacle: IntArray
    distance_pairs: IntArray
    monitored_geoms: IntArray
    kp: FloatArray
    kv: FloatArray
    non_convex_meshes: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()

    @property
    def n_dofs(self) -> int:
        """Number of robot joints n."""
        return len(self.joint_names)

    @property
    def sim_dt(self) -> float:
        """Simulation time step [s]."""
        return float(self.model.opt.timestep)

    def pair_names(self, pairs: IntArray) -> list[tuple[str, str]]:
        """``(link, obstacle)`` names of ``(robot geom, obstacle geom)`` rows of ``pairs``."""
        return [(self.link_names[self.geom_link[a]], self.obstacle_names[self.geom_obstacle[b]])
                for a, b in pairs]


# ------------------------------------------------------------------ spec building


def _quat_from_rotation(R: FloatArray) -> FloatArray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R, dtype=float).reshape(9))
    return quat


def _is_convex(vertices: FloatArray, faces: npt.NDArray[Any], chunk: int = 512) -> bool:
    """Whether a triangle mesh is convex: each face plane has all vertices on one side.

    Only the convex hull's vertices need testing (they bound every other vertex); faces
    are processed in chunks so that memory stays ``O(chunk x hull vertices)``.
    """
    from scipy.spatial import ConvexHull

    extreme = vertices[ConvexHull(vertices).vertices]
    scale = float(np.ptp(vertices, axis=0).max()) or 1.0
    for start in range(0, len(faces), chunk):
        tri = vertices[faces[start:start + chunk]]
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        offsets = normals @ extreme.T - np.einsum("fk,fk->f", normals, tri[:, 0])[:, None]
        tol = 1e-9 * scale * (np.linalg.norm(normals, axis=1)[:, None] + 1e-300)
        one_side = (offsets <= tol).all(axis=1) | (offsets >= -tol).all(axis=1)
        if not one_side.all():
            return False
    return True


def _add_obstacle(spec: Any, obstacle: Any, index: int) -> bool:
    """Add one obstacle as a world geom; returns whether it is a non-convex mesh."""
    shape = getattr(obstacle, "shape", None)
    name = getattr(obstacle, "name", None)
    where = f"scene.obstacles[{index}]"
    if not isinstance(name, str) or not name:
        raise SceneError(f"{where}.name", f"expected a non-empty string, got {name!r}")
    pose = np.asarray(getattr(obstacle, "pose", np.eye(4)), dtype=float)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise SceneError(f"{where}.pose", f"expected a finite (4, 4) transform, got {pose.shape}")
    geom = spec.worldbody.add_geom()
    geom.name = OBSTACLE_PREFIX + name
    geom.pos = pose[:3, 3]
    geom.quat = _quat_from_rotation(pose[:3, :3])
    geom.rgba = _OBSTACLE_RGBA
    non_convex = False
    if shape == "box":
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = np.asarray(obstacle.half_extents, dtype=float)
    elif shape == "sphere":
        geom.type = mujoco.mjtGeom.mjGEOM_SPHERE
        geom.size = [float(obstacle.radius), 0.0, 0.0]
    elif shape in ("capsule", "cylinder"):
        geom.type = (mujoco.mjtGeom.mjGEOM_CAPSULE if shape == "capsule"
                     else mujoco.mjtGeom.mjGEOM_CYLINDER)
        geom.size = [float(obstacle.radius), 0.5 * float(obstacle.length), 0.0]
    elif shape == "halfspace":
        # A MuJoCo plane is infinite for collision; its solid side is local z < 0.
        geom.type = mujoco.mjtGeom.mjGEOM_PLANE
        geom.size = [0.0, 0.0, 0.05]
        geom.rgba = _PLANE_RGBA
    elif shape == "mesh":
        vertices = np.asarray(obstacle.vertices, dtype=float)
        faces = np.asarray(obstacle.faces, dtype=np.int64)
        spread = vertices - vertices.mean(axis=0)
        scale = float(np.abs(spread).max()) if spread.size else 0.0
        if len(vertices) < 4 or np.linalg.matrix_rank(spread, tol=1e-9 * max(scale, 1e-300)) < 3:
            raise SceneError(f"{where}.vertices", "MuJoCo collides a mesh as its convex hull, "
                             "which needs a volume: this mesh is flat (fewer than 4 "
                             "non-coplanar vertices); give it a thickness or use a box")
        mesh = spec.add_mesh()
        mesh.name = f"{OBSTACLE_PREFIX}mesh{index}"
        mesh.uservert = vertices.reshape(-1).tolist()
        mesh.userface = faces.reshape(-1).tolist()
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        geom.type = mujoco.mjtGeom.mjGEOM_MESH
        geom.meshname = mesh.name
        non_convex = not getattr(obstacle, "convex", False) and not _is_convex(vertices, faces)
    else:
        raise SceneError(f"{where}.shape", f"unknown obstacle shape {shape!r}; valid choices: "
                         "'box', 'sphere', 'capsule', 'cylinder', 'halfspace', 'mesh'")
    return non_convex


def _robot_collision_bits(spec: Any) -> tuple[int, int]:
    """OR of contype and of conaffinity over the robot's geoms (bodies below the world)."""
    contype = conaffinity = 0
    for body in spec.worldbody.bodies:
        for geom in body.find_all(mujoco.mjtObj.mjOBJ_GEOM):
            contype |= int(geom.contype)
            conaffinity |= int(geom.conaffinity)
    return contype, conaffinity


def _spec_bodies_of_geometries(spec: Any, robot: Robot) -> dict[str, Any]:
    """The MjSpec body carrying each of the robot's collision geometry objects, by name.

    Pinocchio names an unnamed MJCF geom ``<body>Geom_<i>`` and an unnamed body
    ``<parent>Bis``, so names alone cannot find them in the MJCF. Pinocchio's BODY frames
    and MuJoCo's bodies are both the MJCF's ``<body>`` elements in document order: they are
    matched by position (checked: every named MuJoCo body has the Pinocchio frame's name),
    and an unnamed MuJoCo body gets Pinocchio's name (so an ``<exclude>`` can name it and
    reports use the robot's link names). When the two lists disagree, or the robot has no
    Pinocchio models, geometry objects are matched by body name and by MJCF geom name.
    """
    bodies = list(spec.worldbody.find_all(mujoco.mjtObj.mjOBJ_BODY))
    model = getattr(robot, "model", None)
    geometry = getattr(robot, "collision_model", None)
    out: dict[str, Any] = {}
    if model is not None and geometry is not None:
        body_frames = [i for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY]
        names = [model.frames[i].name for i in body_frames]
        taken = {b.name for b in bodies if b.name}
        by_order = len(names) == len(bodies) and all(
            b.name in ("", name) for b, name in zip(bodies, names, strict=True))
        if by_order:
            for body, name in zip(bodies, names, strict=True):
                if not body.name and name not in taken:
                    body.name = name
                    taken.add(name)
            spec_of_frame = dict(zip(body_frames, bodies, strict=True))
        else:
            by_name = {b.name: b for b in bodies if b.name}
            spec_of_frame = {i: by_name[model.frames[i].name] for i in body_frames
                             if model.frames[i].name in by_name}
        for obj in geometry.geometryObjects:
            body = spec_of_frame.get(body_frame(model, int(obj.parentFrame)))
            if body is not None and body.name:
                out[obj.name] = body
    for body in bodies:  # robots without Pinocchio models: MJCF geom and body names
        for geom in body.geoms:
            if geom.name:
                out.setdefault(geom.name, body)
        if body.name:
            out.setdefault(body.name, body)
    return out


def _add_adjacent_excludes(spec: Any, robot: Robot) -> None:
    """``<exclude>`` for the robot's adjacent geometry pairs on two bodies, if missing
    (not for the pairs only the MJCF's contact filters rule out, ``Robot.filtered_pairs``).

    MuJoCo filters parent-child contacts only between moving bodies (not when the parent
    is welded to the world), so a base link and the first link would collide from the
    start without one. Geometry objects are mapped to bodies by
    :func:`_spec_bodies_of_geometries` (unnamed geoms and bodies included).
    """
    body_of = _spec_bodies_of_geometries(spec, robot)
    existing = {frozenset((e.bodyname1, e.bodyname2)) for e in spec.excludes}
    # Pairs only the MJCF's own filters rule out (not adjacent): MuJoCo filters them
    # itself, and an <exclude> of their bodies would drop their other geoms' contacts.
    filtered = set(getattr(robot, "filtered_pairs", ()))
    if filtered and hasattr(robot, "model") and hasattr(robot, "collision_model"):
        filtered -= set(compute_adjacent_pairs(robot.model, robot.collision_model))
    for a, b in getattr(robot, "adjacent_pairs", ()):
        if (a, b) in filtered:
            continue
        body_a, body_b = body_of.get(a), body_of.get(b)
        if body_a is None or body_b is None:
            continue
        pair = frozenset((body_a.name, body_b.name))
        if len(pair) < 2 or pair in existing:
            continue
        exclude = spec.add_exclude()
        exclude.bodyname1 = body_a.name
        exclude.bodyname2 = body_b.name
        existing.add(pair)


def _finite_range(limit: float) -> tuple[bool, list[float]]:
    if np.isfinite(limit) and limit > 0:
        return True, [-float(limit), float(limit)]
    return False, [0.0, 0.0]


def _add_actuators(spec: Any, robot: Robot, controller: str) -> None:
    for actuator in list(spec.actuators):
        spec.delete(actuator)
    for key in list(spec.keys):
        spec.delete(key)
    joints = {j.name: j for j in spec.joints}
    if controller == "position":
        for body in spec.worldbody.find_all(mujoco.mjtObj.mjOBJ_BODY):
            body.gravcomp = 1.0
    for j, name in enumerate(robot.joint_names):
        if name not in joints:
            raise ModelError(f"joint {name!r} of robot {robot.name!r} is not in its MJCF "
                             f"{robot.mjcf_path}; MJCF joints: " + ", ".join(joints))
        limited, force_range = _finite_range(float(robot.tau_max[j]))
        actuator = spec.add_actuator()
        actuator.name = f"validation/{name}"
        actuator.target = name
        actuator.trntype = mujoco.mjtTrn.mjTRN_JOINT
        if controller == "computed_torque":
            actuator.set_to_motor()
            actuator.ctrllimited = limited
            actuator.ctrlrange = force_range
        else:
            actuator.set_to_position(kp=1.0, kv=1.0)  # gains set after compilation
            actuator.ctrllimited = False
            joint = joints[name]
            joint.actgravcomp = True
            joint.actfrclimited = limited
            joint.actfrcrange = force_range


def spec_from_robot_and_scene(robot: Robot, scene: Scene | None, *,
                              controller: str = "computed_torque",
                              sim_dt: float = 0.001) -> tuple[Any, tuple[str, ...]]:
    """A :class:`mujoco.MjSpec` of the robot's MJCF with the scene's obstacles added.

    Parameters
    ----------
    robot : Robot
        Needs ``mjcf_path`` (a robot loaded from URDF cannot be simulated).
    scene : Scene or None
        Obstacles to add (None: none).
    controller : str
        One of :data:`CONTROLLERS` (decides the actuators).
    sim_dt : float
        Time step [s].

    Returns
    -------
    spec : mujoco.MjSpec
        Not compiled.
    non_convex_meshes : tuple of str
        Names of mesh obstacles that MuJoCo will replace by their convex hull.

    Notes
    -----
    Options of the MJCF that would blind or disarm the validation are overridden (see
    :data:`OVERRIDDEN_FLAGS`): contacts and constraints, actuation and control clamping
    are enabled, and no actuator group is disabled. :func:`build_simulation_model` lists
    what it changed in ``SimulationModel.notes``.

    Raises
    ------
    InvalidInputError
        Unknown controller (valid ones listed), ``sim_dt`` not in (0, 0.01] (or a bool).
    ModelError
        The robot has no MJCF, or MuJoCo cannot read it, or a joint is missing in it.
    SceneError
        An obstacle is malformed.
    """
    controller = check_choice("controller", controller, CONTROLLERS)
    sim_dt = check_real("sim_dt", sim_dt, 0.0, 0.01, low_open=True)
    spec, non_convex, _ = _build_spec(robot, scene, controller, sim_dt)
    return spec, non_convex


def _enable_validation_options(spec: Any) -> tuple[str, ...]:
    """Clear the MJCF's :data:`OVERRIDDEN_FLAGS` and actuator-group disabling; one note each."""
    notes = []
    for flag, attribute, what in OVERRIDDEN_FLAGS:
        if int(spec.option.disableflags) & int(flag):
            spec.option.disableflags = int(spec.option.disableflags) & ~int(flag)
            notes.append(f"the robot's MJCF disables {what} (<option><flag "
                         f"{attribute}=\"disable\"/>): the validation enables it")
    if int(spec.option.disableactuator):
        notes.append(f"the robot's MJCF disables actuator groups (<option "
                     f"actuatorgroupdisable>, bits {int(spec.option.disableactuator):#x}): the "
                     "validation's actuators need them, it enables all")
        spec.option.disableactuator = 0
    return tuple(notes)


def _build_spec(robot: Robot, scene: Scene | None, controller: str, sim_dt: float
                ) -> tuple[Any, tuple[str, ...], tuple[str, ...]]:
    """:func:`spec_from_robot_and_scene`, plus the notes of the options it overrode."""
    scene = check_scene(scene)
    path = getattr(robot, "mjcf_path", None)
    if path is None:
        raise ModelError(f"robot {getattr(robot, 'name', '?')!r} has no MJCF model "
                         "(mjcf_path is None): MuJoCo validation needs an MJCF robot")
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:
        raise ModelError(f"MuJoCo cannot read the robot MJCF {path}: {exc}") from exc
    spec.option.timestep = sim_dt
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    notes = _enable_validation_options(spec)
    contype, conaffinity = _robot_collision_bits(spec)
    _add_adjacent_excludes(spec, robot)
    _add_actuators(spec, robot, controller)
    non_convex: list[str] = []
    obstacles = () if scene is None else scene.obstacles  # (unique names: Scene checks)
    for i, obstacle in enumerate(obstacles):
        if _add_obstacle(spec, obstacle, i):
            non_convex.append(str(obstacle.name))
    # Obstacles collide with whatever the robot's geoms collide with.
    for geom in spec.worldbody.geoms:
        if geom.name.startswith(OBSTACLE_PREFIX):
            geom.contype = conaffinity or 1
            geom.conaffinity = contype or 1
    return spec, tuple(non_convex), notes


# ------------------------------------------------------------------ compilation


def _collidable(m: Any, g1: int, g2: int) -> bool:
    return bool((m.geom_contype[g1] & m.geom_conaffinity[g2])
                or (m.geom_contype[g2] & m.geom_conaffinity[g1]))


def _classify_geoms(m: Any) -> tuple[tuple[str, ...], tuple[str, ...], IntArray, IntArray,
                                     IntArray]:
    """Links, obstacles (scene ones first), geom -> link / obstacle maps, distance pairs."""
    link_names: list[str] = []
    geom_link = np.full(m.ngeom, -1, dtype=np.int64)
    geom_obstacle = np.full(m.ngeom, -1, dtype=np.int64)
    scene_geoms: list[tuple[int, str]] = []
    world_geoms: list[tuple[int, str]] = []
    for g in range(m.ngeom):
        if not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue  # visual only
        body = int(m.geom_bodyid[g])
        gname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
        if body == 0:
            if gname.startswith(OBSTACLE_PREFIX):
                scene_geoms.append((g, gname.removeprefix(OBSTACLE_PREFIX)))
            else:
                world_geoms.append((g, gname))
            continue
        bname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, body) or f"body{body}"
        if bname not in link_names:
            link_names.append(bname)
        geom_link[g] = link_names.index(bname)
    obstacles = scene_geoms + world_geoms
    for i, (g, _) in enumerate(obstacles):
        geom_obstacle[g] = i
    moving = [g for g in range(m.ngeom)
              if geom_link[g] >= 0 and m.body_weldid[m.geom_bodyid[g]] != 0]
    pairs = [(a, b) for a in moving for b, _ in obstacles if _collidable(m, a, b)]
    distance_pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    return (tuple(link_names), tuple(name for _, name in obstacles), geom_link, geom_obstacle,
            distance_pairs)


def _servo_gains(m: Any, dof_index: IntArray, q0: FloatArray, qpos_index: IntArray,
                 frequency: float, damping_ratio: float) -> tuple[FloatArray, FloatArray]:
    """kp = M_jj w^2, kv = 2 zeta w M_jj with the joint-space inertia at ``q0``."""
    d = mujoco.MjData(m)
    d.qpos[qpos_index] = q0
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)  # mujoco 4 signature: (m, d, dst)
    inertia = np.diag(M)[dof_index]
    kp: FloatArray = inertia * frequency**2
    kv: FloatArray = 2.0 * damping_ratio * frequency * inertia
    return kp, kv


def build_simulation_model(
    robot: Robot,
    scene: Scene | None = None,
    *,
    controller: str = "computed_torque",
    sim_dt: float = 0.001,
    q0: FloatArray | None = None,
    servo_frequency: float = 30.0,
    servo_damping_ratio: float = 1.0,
) -> SimulationModel:
    """Compile robot + scene into a :class:`SimulationModel` for ``controller``.

    Parameters
    ----------
    robot : Robot
        With an MJCF (``mjcf_path``).
    scene : Scene or None
        Obstacles (None or an empty scene: the robot alone).
    controller : str
        ``"computed_torque"`` (torque motors) or ``"position"`` (position servos).
    sim_dt : float
        Simulation time step [s], in (0, 0.01].
    q0 : (n,) [rad], optional
        Configuration whose joint-space inertia diagonal scales the servo gains
        (default: ``robot.q_mid``); only for ``"position"``.
    servo_frequency : float
        Servo natural frequency w [rad/s]: ``kp = M_jj w^2``, ``kv = 2 zeta w M_jj``.
    servo_damping_ratio : float
        Servo damping ratio zeta.

    Raises
    ------
    InvalidInputError
        Unknown controller (valid ones listed), bad ``sim_dt``.
    ModelError, SceneError
        See :func:`spec_from_robot_and_scene`.
    SolverError
        MuJoCo failed to compile the combined model.
    """
    controller = check_choice("controller", controller, CONTROLLERS)
    sim_dt = check_real("sim_dt", sim_dt, 0.0, 0.01, low_open=True)
    spec, non_convex, notes = _build_spec(robot, scene, controller, sim_dt)
    try:
        m = spec.compile()
    except ValueError as exc:
        raise SolverError(f"MuJoCo could not compile robot {robot.name!r} with the scene: "
                          f"{exc}") from exc
    n = len(robot.joint_names)
    qpos_index = np.empty(n, dtype=np.int64)
    dof_index = np.empty(n, dtype=np.int64)
    actuator_index = np.empty(n, dtype=np.int64)
    for j, name in enumerate(robot.joint_names):
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        qpos_index[j] = m.jnt_qposadr[jid]
        dof_index[j] = m.jnt_dofadr[jid]
        actuator_index[j] = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR,
                                              f"validation/{name}")
    kp: FloatArray = np.zeros(n)
    kv: FloatArray = np.zeros(n)
    if controller == "position":
        q_start = check_real_array("q0", robot.q_mid if q0 is None else q0, (n,))
        kp, kv = _servo_gains(m, dof_index, q_start, qpos_index,
                              check_real("servo_frequency", servo_frequency, 0.0, low_open=True),
                              check_real("servo_damping_ratio", servo_damping_ratio, 0.0,
                                          low_open=True))
        m.actuator_gainprm[actuator_index, 0] = kp
        m.actuator_biasprm[actuator_index, 1] = -kp
        m.actuator_biasprm[actuator_index, 2] = -kv
    links, obstacles, geom_link, geom_obstacle, pairs = _classify_geoms(m)
    monitored = np.unique(pairs[:, 0]).astype(np.int64)
    for arr in (qpos_index, dof_index, actuator_index, geom_link, geom_obstacle, pairs,
                monitored, kp, kv):
        freeze(arr)
    return SimulationModel(
        model=m, controller=controller, joint_names=tuple(robot.joint_names),
        qpos_index=qpos_index, dof_index=dof_index, actuator_index=actuator_index,
        link_names=links, obstacle_names=obstacles, geom_link=geom_link,
        geom_obstacle=geom_obstacle, distance_pairs=pairs, monitored_geoms=monitored,
        kp=kp, kv=kv,
        non_convex_meshes=non_convex, notes=notes,
    )
