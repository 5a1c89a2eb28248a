"""Validate a planned joint trajectory by simulating it in MuJoCo: the public entry point.

:func:`validate_trajectory` compiles the robot's MJCF with the scene's obstacles
(:mod:`.scene_model`), resamples the plan at the simulation step (:mod:`.reference`),
tracks it with a computed-torque or position-servo controller (:mod:`.tracking`) and
turns the recording into a :class:`~.report.ValidationReport` (:mod:`.checks`): tracking
error, contacts and penetration per (link, obstacle), self contacts, planned and executed
joint position / velocity limits, demanded torque against the torque limits, near-miss
clearance per link-obstacle pair, and a success flag with its reasons.

The run is deterministic (MuJoCo is, single-threaded, from a fresh ``MjData``): the same
inputs give an identical report.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from promplan.deadline import Deadline, check_deadline
from promplan.errors import InvalidInputError
from promplan.geometry.robot import Robot
from promplan.geometry.scene import Scene
from promplan.geometry.validation.arguments import check_real, check_real_array, check_scene
from promplan.geometry.validation.checks import (
    compute_tracking_error,
    find_limit_violations,
    summarize_clearances,
    summarize_contacts,
)
from promplan.geometry.validation.reference import resample_reference, waypoint_times
from promplan.geometry.validation.report import ValidationReport
from promplan.geometry.validation.scene_model import (
    CONTROLLERS,
    SimulationModel,
    build_simulation_model,
)
from promplan.geometry.validation.tracking import SimulationTrace, simulate_tracking
from promplan.validation import FloatArray, check_choice

__all__ = ["MAX_STEPS", "validate_trajectory"]

MAX_STEPS = 200_000
"""Largest number of simulation steps one validation may run (200 s at 1 kHz). Memory
grows with the steps only: measured for the 7-DoF arm, the peak resident size grows by
about 1.7 MB per simulated second at 1 kHz (the per-step recording, about 1.1 kB, and
the checks' temporaries), so about 330 MB at this limit; the clearance search holds a
bounded amount whatever the number of obstacles (about 25 MB:
:data:`~promplan.geometry.validation.clearance.BOUND_ELEMENTS`,
:data:`~promplan.geometry.validation.clearance.CHUNK_ELEMENTS`)."""

_PLANNED_TOL = 1e-9  # [rad], [rad/s]: the plan itself gets no slack
_TORQUE_TOL = 1e-6  # [N m]: a demand above tau_max saturates the actuator
# [m] A clearance below -(contact_tolerance + this) is a penetration even without a MuJoCo
# contact: mj_geomDistance and the contact routines agree to MuJoCo's ccd tolerance (1e-6).
_CLEARANCE_SLACK = 1e-6


def _check_robot(robot: Any) -> Robot:
    missing = [a for a in ("name", "mjcf_path", "joint_names", "q_min", "q_max", "v_max",
                           "tau_max") if not hasattr(robot, a)]
    if missing:
        raise InvalidInputError("robot", "a promplan.geometry.robot.Robot (load_robot(...))",
                                f"{type(robot).__name__} without {', '.join(missing)}")
    checked: Robot = robot
    return checked


def _split_timing(duration: Any, t: Any) -> tuple[Any, Any]:
    """Accept ``duration`` positionally as either a scalar [s] or the times (N,) [s]."""
    if t is None and duration is not None and np.ndim(duration) == 1:
        return None, duration
    return duration, t


def validate_trajectory(
    robot: Robot,
    scene: Scene | Mapping[str, Any] | None,
    Q: Any,
    duration: Any = None,
    *,
    t: Any = None,
    Qd: Any = None,
    Qdd: Any = None,
    controller: str = "computed_torque",
    sim_dt: float = 0.001,
    frequency: float = 30.0,
    damping_ratio: float = 1.0,
    distances: bool = True,
    distance_cap: float = 1.0,
    clearance_threshold: float = 0.02,
    require_clearance: bool = False,
    tracking_tolerance: float = 0.05,
    position_tolerance: float = 1e-3,
    velocity_tolerance: float = 1e-2,
    contact_tolerance: float = 0.0,
    keep_trace: bool = True,
    deadline: Deadline | None = None,
) -> ValidationReport:
    """Simulate the plan ``Q`` on ``robot`` among ``scene``'s obstacles and report.

    Parameters
    ----------
    robot : Robot
        A robot with an MJCF model (``load_robot("arm7")``).
    scene : Scene, dict or None
        Obstacles (None: none); a dict is read with ``Scene.from_dict`` (the JSON format).
    Q : (N, n) [rad]
        Planned joint positions, N >= 2 waypoints, n = ``robot.n_dofs``.
    duration : float [s] or (N,) [s], optional
        Total duration (waypoints evenly spread), or the waypoint times; exactly one of
        ``duration`` and ``t``.
    t : (N,) [s], optional
        Strictly increasing waypoint times (shifted to start at 0).
    Qd, Qdd : (N, n) [rad/s, rad/s^2], optional
        Waypoint velocities / accelerations: the reference is then the cubic / quintic
        Hermite spline through them (else a not-a-knot cubic spline through ``Q``).
    controller : str
        ``"computed_torque"`` (default) or ``"position"``.
    sim_dt : float
        Simulation step [s], in (0, 0.01].
    frequency, damping_ratio : float
        Error dynamics of the controller: natural frequency [rad/s] and damping ratio.
    distances : bool
        Compute each link-obstacle pair's minimum distance over all samples (exact per
        sample, ``mj_geomDistance`` with a branch and bound) for the clearance.
    distance_cap : float
        Distances are exact up to this value [m] (farther pairs report the cap).
    clearance_threshold : float
        A pair closer than this [m] (but not penetrating) is a near miss; at most
        ``distance_cap``.
    require_clearance : bool
        Count near misses as failures.
    tracking_tolerance : float
        Largest acceptable absolute tracking error [rad].
    position_tolerance, velocity_tolerance : float
        Allowed excess beyond the position [rad] and velocity [rad/s] limits of the
        executed motion (MuJoCo's limits are soft) and of the interpolating spline between
        waypoints; the given waypoints ``Q`` (and ``Qd``) themselves get none.
    contact_tolerance : float
        Contacts shallower than this [m] are ignored (0: any penetration counts); so are
        negative clearances above ``-contact_tolerance`` (a pair whose clearance says it
        penetrated deeper is a failure even if MuJoCo reported no contact for it).
    keep_trace : bool
        Attach the per-step :class:`SimulationTrace` to the report (for plots, renders).
    deadline : Deadline, optional
        Wall-clock budget (:class:`promplan.deadline.Deadline`, absolute ``time.time()``
        [s]): checked before the model is built, every
        :data:`~promplan.geometry.validation.tracking.CHECK_EVERY` (250) simulation
        steps and before each link-obstacle pair's clearance search. None: no budget.

    Returns
    -------
    ValidationReport

    Raises
    ------
    InvalidInputError
        Bad shapes, NaN, unknown controller (valid ones listed), bad options, a ``scene``
        that is not a Scene, a dict or None.
    ModelError
        The robot has no usable MJCF.
    SceneError
        A malformed obstacle.
    SolverError
        MuJoCo failed to compile the model.
    DeadlineReached
        ``deadline`` passed; ``stage`` is ``"MuJoCo model build"``, ``"simulation step
        k"`` or ``"clearance pair p of P"``.
    """
    robot = _check_robot(robot)
    scene = check_scene(scene, allow_dict=True)
    controller = check_choice("controller", controller, CONTROLLERS)
    n = len(robot.joint_names)
    sizes: dict[str, int] = {}
    Q_arr = check_real_array("Q", Q, ("N", n), sizes=sizes)
    if Q_arr.shape[0] < 2:
        raise InvalidInputError("Q", f"at least 2 waypoints of shape (N, {n})",
                                f"shape {Q_arr.shape}")
    Qd_arr = None if Qd is None else check_real_array("Qd", Qd, ("N", n), sizes=sizes)
    Qdd_arr = None if Qdd is None else check_real_array("Qdd", Qdd, ("N", n), sizes=sizes)
    duration, t = _split_timing(duration, t)
    t_arr = waypoint_times(Q_arr.shape[0], duration, t)
    sim_dt = check_real("sim_dt", sim_dt, 0.0, 0.01, low_open=True)
    if t_arr[-1] < sim_dt:
        raise InvalidInputError("duration", f"at least one simulation step (sim_dt = {sim_dt} s)",
                                f"{t_arr[-1]} s")
    n_steps = round(float(t_arr[-1]) / sim_dt)
    if n_steps > MAX_STEPS:
        raise InvalidInputError("duration", f"at most {MAX_STEPS} simulation steps of "
                                f"sim_dt = {sim_dt} s ({MAX_STEPS * sim_dt:.6g} s; raise "
                                "sim_dt for a longer plan)",
                                f"{n_steps} steps ({t_arr[-1]} s)")
    frequency = check_real("frequency", frequency, 0.0, low_open=True)
    damping_ratio = check_real("damping_ratio", damping_ratio, 0.0, low_open=True)
    distance_cap = check_real("distance_cap", distance_cap, 0.0, low_open=True)
    clearance_threshold = check_real("clearance_threshold", clearance_threshold, 0.0,
                                      distance_cap)
    tracking_tolerance = check_real("tracking_tolerance", tracking_tolerance, 0.0)
    position_tolerance = check_real("position_tolerance", position_tolerance, 0.0)
    velocity_tolerance = check_real("velocity_tolerance", velocity_tolerance, 0.0)
    contact_tolerance = check_real("contact_tolerance", contact_tolerance, 0.0)

    check_deadline(deadline, "MuJoCo model build")
    sim = build_simulation_model(robot, scene, controller=controller, sim_dt=sim_dt,
                                 q0=Q_arr[0], servo_frequency=frequency,
                                 servo_damping_ratio=damping_ratio)
    ref = resample_reference(t_arr, Q_arr, sim_dt, Qd=Qd_arr, Qdd=Qdd_arr)
    trace = simulate_tracking(sim, ref, frequency=frequency, damping_ratio=damping_ratio,
                              record_poses=bool(distances), deadline=deadline)
    return _build_report(
        robot, sim, trace, t_arr, Q_arr, Qd_arr, distance_cap=distance_cap,
        clearance_threshold=clearance_threshold, require_clearance=bool(require_clearance),
        tracking_tolerance=tracking_tolerance, position_tolerance=position_tolerance,
        velocity_tolerance=velocity_tolerance, contact_tolerance=contact_tolerance,
        keep_trace=bool(keep_trace), deadline=deadline,
    )


def _samples_at(t: FloatArray, times: FloatArray, tol: float) -> npt.NDArray[np.bool_]:
    """(K,) mask of the samples of the sorted ``t`` within ``tol`` [s] of one of ``times``."""
    right = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
    left = right - 1
    nearest = np.where(np.abs(t[left] - times) <= np.abs(t[right] - times), left, right)
    mask = np.zeros(len(t), dtype=bool)
    mask[nearest[np.abs(t[nearest] - times) <= tol]] = True
    return mask


def _build_report(robot: Robot, sim: SimulationModel, trace: SimulationTrace,
                  t_way: FloatArray, Q: FloatArray, Qd: FloatArray | None, *,
                  distance_cap: float, clearance_threshold: float, require_clearance: bool,
                  tracking_tolerance: float, position_tolerance: float,
                  velocity_tolerance: float, contact_tolerance: float,
                  keep_trace: bool, deadline: Deadline | None = None) -> ValidationReport:
    names = tuple(robot.joint_names)
    q_min, q_max = np.asarray(robot.q_min, float), np.asarray(robot.q_max, float)
    v_max, tau_max = np.asarray(robot.v_max, float), np.asarray(robot.tau_max, float)
    t = trace.t
    # The plan's own samples get no slack; the spline between them gets the executed
    # tolerances (a not-a-knot spline may overshoot a waypoint that sits on a limit). A
    # spline sample at a waypoint's time is that waypoint: each time counts once.
    between = ~_samples_at(t, t_way, 1e-6 * sim.sim_dt)
    planned_t = np.concatenate([t_way, t[between]])
    planned_q = np.vstack([Q, trace.q_ref[between]])
    q_tol = np.concatenate([np.full(len(t_way), _PLANNED_TOL),
                            np.full(len(planned_t) - len(t_way), position_tolerance)])
    if Qd is None:
        planned_qd_t, planned_qd = t, trace.qd_ref
        v_tol: float | FloatArray = velocity_tolerance
    else:
        planned_qd_t, planned_qd = planned_t, np.vstack([Qd, trace.qd_ref[between]])
        v_tol = np.concatenate([np.full(len(t_way), _PLANNED_TOL),
                                np.full(len(planned_t) - len(t_way), velocity_tolerance)])
    violations = [
        *find_limit_violations("position", "planned", planned_t, planned_q, q_min, q_max,
                               names, q_tol),
        *find_limit_violations("velocity", "planned", planned_qd_t, planned_qd, -v_max, v_max,
                               names, v_tol),
        *find_limit_violations("position", "executed", t, trace.q, q_min, q_max, names,
                               position_tolerance),
        *find_limit_violations("velocity", "executed", t, trace.qd, -v_max, v_max, names,
                               velocity_tolerance),
        *find_limit_violations("torque", "executed", t, trace.tau_command, -tau_max, tau_max,
                               names, _TORQUE_TOL),
    ]
    tracking = compute_tracking_error(t, trace.q, trace.q_ref)
    contacts, self_contacts = summarize_contacts(sim, trace, contact_tolerance)
    clearances = summarize_clearances(sim, trace, contacts, clearance_threshold, distance_cap,
                                      deadline)
    near = tuple((c.link, c.obstacle) for c in clearances if c.near_miss)
    # A pair that penetrates by the clearance measure without any MuJoCo contact (which
    # the contact summary would have reported) still fails the plan.
    in_contact = {(c.link, c.other) for c in contacts}
    unseen = [c for c in clearances if (c.link, c.obstacle) not in in_contact
              and c.min_distance < -(contact_tolerance + _CLEARANCE_SLACK)]
    depths = [*(c.max_penetration for c in (*contacts, *self_contacts)),
              *(-c.min_distance for c in unseen)]
    notes = (*sim.notes,
             *(f"mesh obstacle {name!r} is not convex: MuJoCo collides its convex hull"
               for name in sim.non_convex_meshes))
    reasons: list[str] = []
    diverged = trace.diverged_step >= 0
    if diverged:
        reasons.append(f"simulation diverged (MuJoCo bad acceleration) at "
                       f"t={t[trace.diverged_step]:.3f} s")
    reasons += [c.describe("contact") for c in contacts]
    reasons += [c.describe("self contact") for c in self_contacts]
    reasons += [f"penetration {c.link} - {c.obstacle}: clearance {1e3 * c.min_distance:.2f} mm "
                f"at t={c.time:.3f} s (mj_geomDistance; MuJoCo reported no contact)"
                for c in unseen]
    reasons += [v.describe() for v in violations]
    if tracking.worst > tracking_tolerance:
        j = int(np.argmax(tracking.max))
        reasons.append(f"tracking error of {names[j]} {tracking.worst:.3g} rad exceeds the "
                       f"tolerance {tracking_tolerance:.3g} rad at "
                       f"t={tracking.time_of_max[j]:.3f} s")
    if require_clearance:
        reasons += [f"near miss {c.link} - {c.obstacle}: clearance {1e3 * c.min_distance:.1f} mm "
                    f"< {1e3 * clearance_threshold:.1f} mm at t={c.time:.3f} s"
                    for c in clearances if c.near_miss]
    return ValidationReport(
        robot=str(robot.name), controller=sim.controller, sim_dt=sim.sim_dt,
        duration=float(t[-1]), n_steps=len(t) - 1, joint_names=names, tracking=tracking,
        contacts=contacts, self_contacts=self_contacts,
        max_penetration=float(max(depths, default=0.0)), violations=tuple(violations),
        clearances=clearances,
        min_clearance=min((c.min_distance for c in clearances), default=None),
        clearance_threshold=clearance_threshold, near_misses=near, diverged=diverged,
        notes=notes, success=not reasons, reasons=tuple(reasons),
        trace=trace if keep_trace else None,
    )
