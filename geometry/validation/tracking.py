"""Track a joint reference in MuJoCo and record what happened, step by step.

Two controllers (``SimulationModel.controller``), both with error dynamics of natural
frequency ``w`` and damping ratio ``zeta`` (``e = q_ref - q``):

- ``"computed_torque"``: ``tau = (M(q) + h D) a + c(q, qd) - f_passive(q, qd)`` with
  ``a = qdd_ref + w^2 e + 2 zeta w de``: ``M`` applied as ``mj_mulM`` (sparse), ``c`` is
  ``qfrc_bias`` (Coriolis, centrifugal, gravity), ``f_passive`` the joint springs and
  dampers, and ``h D`` (step times joint damping) compensates the implicit integration of
  the damping, so that ``qdd = a`` exactly in the integrator. The controller uses
  ``mj_step1`` / ``mj_step2``, so ``M`` and ``c`` are those of the current state (not one
  step stale). It is not told about contacts: a contact disturbs it as it would a real one.
- ``"position"``: MuJoCo position servos (``kp = M_jj w^2``, ``kv = 2 zeta w M_jj``,
  integrated implicitly) with gravity compensation through the actuators; the target is
  ``q_ref + (kv / kp) qd_ref``, i.e. the servo torque is ``kp e + kv de + g(q)``.

Per step the loop records the state, the demanded (unsaturated) and applied torques, the
contacts MuJoCo found (``d.contact[:d.ncon]``), and optionally the world pose of every
geom (for the clearance, :mod:`.clearance`). Everything else (errors, violations,
distances, summaries) is computed afterwards from these arrays.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import mujoco
import numpy as np
import numpy.typing as npt

from promplan.deadline import Deadline
from promplan.errors import InvalidInputError, ModelError
from promplan.geometry.validation.arguments import check_real
from promplan.geometry.validation.reference import Reference
from promplan.geometry.validation.scene_model import SimulationModel
from promplan.validation import FloatArray, freeze

__all__ = ["CHECK_EVERY", "SimulationTrace", "simulate_tracking"]

IntArray = npt.NDArray[np.int64]

CHECK_EVERY = 250
"""Simulation steps between two deadline checks (a few ms of simulation for an arm)."""


class SimulationTrace(NamedTuple):
    """What one simulation recorded (read-only arrays).

    Attributes
    ----------
    t : (K+1,) [s]
        Sample times; sample k is the state at the start of step k.
    q_ref, qd_ref : (K+1, n) [rad, rad/s]
        The reference.
    q, qd : (K+1, n) [rad, rad/s]
        Executed positions and velocities (NaN after a divergence).
    tau_command : (K+1, n) [N m]
        Torque the controller demanded, before actuator saturation.
    tau_applied : (K+1, n) [N m]
        Joint torque the actuators applied (saturated, ``qfrc_actuator``).
    contact_step : (C,) int
        Step index of every MuJoCo contact found.
    contact_geoms : (C, 2) int
        Its geom ids.
    contact_dist : (C,) [m]
        Its signed distance (negative: penetration).
    contact_pos : (C, 3) [m]
        Its world position.
    geom_xpos : (K+1, G, 3) [m]
        World position of each ``SimulationModel.monitored_geoms`` geom per sample
        (``(0, G, 3)`` unless requested).
    geom_xmat : (K+1, G, 9)
        Its world orientation (row-major rotation) per sample.
    diverged_step : int
        First step at which MuJoCo reported a bad (NaN, inf or huge) acceleration or
        control, ``-1`` if none; the samples after it are NaN.
    """

    t: FloatArray
    q_ref: FloatArray
    qd_ref: FloatArray
    q: FloatArray
    qd: FloatArray
    tau_command: FloatArray
    tau_applied: FloatArray
    contact_step: IntArray
    contact_geoms: IntArray
    contact_dist: FloatArray
    contact_pos: FloatArray
    geom_xpos: FloatArray
    geom_xmat: FloatArray
    diverged_step: int


class _Recorder:
    """Preallocated buffers for the per-step records."""

    def __init__(self, n_samples: int, n: int, n_geoms: int, poses: bool) -> None:
        self.q = np.full((n_samples, n), np.nan)
        self.qd = np.full((n_samples, n), np.nan)
        self.tau_command = np.full((n_samples, n), np.nan)
        self.tau_applied = np.full((n_samples, n), np.nan)
        self.contact_step: list[IntArray] = []
        self.contact_geoms: list[IntArray] = []
        self.contact_dist: list[FloatArray] = []
        self.contact_pos: list[FloatArray] = []
        n_poses = n_samples if poses else 0
        self.geom_xpos = np.zeros((n_poses, n_geoms, 3))
        self.geom_xmat = np.zeros((n_poses, n_geoms, 9))

    def record_contacts(self, d: Any, k: int) -> None:
        contact = d.contact
        count = len(contact.dist)
        self.contact_step.append(np.full(count, k, dtype=np.int64))
        self.contact_geoms.append(np.array(contact.geom, dtype=np.int64))
        self.contact_dist.append(np.array(contact.dist, dtype=float))
        self.contact_pos.append(np.array(contact.pos, dtype=float))

    def trace(self, ref: Reference, diverged_step: int) -> SimulationTrace:
        def cat(parts: list[Any], shape: tuple[int, ...], dtype: type) -> Any:
            return np.concatenate(parts) if parts else np.zeros(shape, dtype=dtype)

        arrays = (
            self.q, self.qd, self.tau_command, self.tau_applied,
            cat(self.contact_step, (0,), np.int64), cat(self.contact_geoms, (0, 2), np.int64),
            cat(self.contact_dist, (0,), float), cat(self.contact_pos, (0, 3), float),
            self.geom_xpos, self.geom_xmat,
        )
        freeze(*arrays)
        return SimulationTrace(ref.t, ref.q, ref.qd, *arrays, diverged_step=diverged_step)


def _check_layout(sim: SimulationModel) -> None:
    m = sim.model
    n = sim.n_dofs
    identity = np.arange(n)
    if not (m.nq == m.nv == m.nu == n and np.array_equal(sim.qpos_index, identity)
            and np.array_equal(sim.dof_index, identity)
            and np.array_equal(sim.actuator_index, identity)):
        raise ModelError(
            "the validation needs an MJCF whose only joints are the robot's 1-DoF joints, in "
            f"the robot's order: nq={m.nq}, nv={m.nv}, nu={m.nu} for {n} robot joints"
        )


def simulate_tracking(
    sim: SimulationModel,
    ref: Reference,
    *,
    frequency: float = 30.0,
    damping_ratio: float = 1.0,
    record_poses: bool = True,
    deadline: Deadline | None = None,
) -> SimulationTrace:
    """Run the controller of ``sim`` on ``ref`` from the reference's initial state.

    Parameters
    ----------
    sim : SimulationModel
        Compiled robot + scene (its ``sim_dt`` must be the reference's step).
    ref : Reference
        From :func:`~promplan.geometry.validation.reference.resample_reference`.
    frequency : float
        Natural frequency ``w`` of the computed-torque error dynamics [rad/s] (the
        position servos' gains were fixed when ``sim`` was built).
    damping_ratio : float
        Damping ratio ``zeta`` of the computed-torque error dynamics.
    record_poses : bool
        Record the monitored geoms' world poses per sample (needed for the clearance).
    deadline : Deadline, optional
        Wall-clock budget (:class:`promplan.deadline.Deadline`), checked every
        :data:`CHECK_EVERY` simulation steps (stage ``"simulation step k"``); None: none.

    Returns
    -------
    SimulationTrace
        Deterministic: the same inputs give bit-identical arrays (with or without a
        deadline that does not pass).

    Raises
    ------
    InvalidInputError
        A reference not sampled at the model's step; ``frequency`` or ``damping_ratio``
        not a positive number (a bool is none).
    DeadlineReached
        ``deadline`` passed during the simulation.
    """
    _check_layout(sim)
    frequency = check_real("frequency", frequency, 0.0, low_open=True)
    damping_ratio = check_real("damping_ratio", damping_ratio, 0.0, low_open=True)
    m = sim.model
    if len(ref.t) < 2 or not np.isclose(ref.t[1] - ref.t[0], m.opt.timestep, rtol=1e-9,
                                        atol=0.0):
        raise InvalidInputError("ref", f"a reference sampled every sim_dt = {m.opt.timestep} s "
                                "(resample_reference with the model's step)",
                                f"{len(ref.t)} samples"
                                + (f", step {ref.t[1] - ref.t[0]}" if len(ref.t) > 1 else ""))
    d = mujoco.MjData(m)
    n = sim.n_dofs
    K = len(ref.t) - 1
    monitored = sim.monitored_geoms
    record_poses = record_poses and len(monitored) > 0
    # A contiguous id range (the usual case: a robot's geoms follow the world's) is a
    # slice, copied faster than a gather.
    select: slice | IntArray = monitored
    if record_poses and np.array_equal(monitored, np.arange(monitored[0], monitored[-1] + 1)):
        select = slice(int(monitored[0]), int(monitored[-1]) + 1)
    rec = _Recorder(K + 1, n, len(monitored), record_poses)
    qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
    xpos, xmat = d.geom_xpos, d.geom_xmat
    qpos[:] = ref.q[0]
    qvel[:] = ref.qd[0]
    bad_acc = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
    bad_ctrl = d.warning[mujoco.mjtWarning.mjWARN_BADCTRL]
    computed_torque = sim.controller == "computed_torque"
    kp_ct, kd_ct = frequency**2, 2.0 * damping_ratio * frequency
    # a_k = feedforward_k - kp q - kd qd, with the reference part precomputed.
    feedforward = ref.qdd + kp_ct * ref.q + kd_ct * ref.qd
    h_damping = m.opt.timestep * m.dof_damping
    damped = bool(np.any(h_damping))
    target = ref.q + (sim.kv / np.where(sim.kp > 0, sim.kp, 1.0)) * ref.qd
    bias, passive, actuator = d.qfrc_bias, d.qfrc_passive, d.qfrc_actuator
    tau_command, tau_applied = rec.tau_command, rec.tau_applied
    Ma = np.zeros(n)
    gravcomp = np.zeros((K + 1, n))
    diverged = -1
    for k in range(K + 1):
        if deadline is not None and k % CHECK_EVERY == 0:
            deadline.check(f"simulation step {k}")
        mujoco.mj_step1(m, d)  # kinematics, collisions, M, bias, passive at state k
        rec.q[k] = qpos
        rec.qd[k] = qvel
        if d.ncon:
            rec.record_contacts(d, k)
        if record_poses:
            rec.geom_xpos[k] = xpos[select]
            rec.geom_xmat[k] = xmat[select]
        if computed_torque:
            a = feedforward[k] - kp_ct * qpos - kd_ct * qvel
            mujoco.mj_mulM(m, d, Ma, a)
            tau = Ma + bias - passive
            if damped:
                tau += h_damping * a
            tau_command[k] = tau
            ctrl[:] = tau
        else:
            gravcomp[k] = d.qfrc_gravcomp
            ctrl[:] = target[k]
        if k == K:
            mujoco.mj_fwdActuation(m, d)
            tau_applied[k] = actuator
            break
        mujoco.mj_step2(m, d)
        tau_applied[k] = actuator
        if bad_acc.number or bad_ctrl.number:
            diverged = k
            rec.q[k + 1:] = np.nan
            rec.qd[k + 1:] = np.nan
            break
    if not computed_torque:
        rec.tau_command[:] = sim.kp * (target - rec.q) - sim.kv * rec.qd + gravcomp
    return rec.trace(ref, diverged)
