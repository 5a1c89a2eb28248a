"""Closed-loop inverse kinematics for redundant robots (math.md, "Closed-loop inverse kinematics").

One iteration (discrete CLIK, unit time step) is

    dq = J^# (alpha e) + (I - J^+ J) dq_0,        q <- clip(q + dq, q_min, q_max)

with ``e = [p_d - p(q); w log(R_d R(q)^T)]`` (the orientation rows only with an orientation
target; ``w`` [m/rad] weights them), ``J`` the frame Jacobian in world-aligned axes (rows
matching ``e``), ``J^#`` the pseudoinverse chosen by ``options.method`` ("pinv", "dls",
"filtered": :mod:`promplan.geometry.clik.pseudoinverse`) and ``dq_0`` a secondary task
(:mod:`promplan.geometry.clik.secondary`) projected exactly into the null space.

Joint limits are respected by construction (limit-aware clamping): when ``q + dq`` would
cross a limit, that joint is clamped to the limit, its motion is removed from the task
(``e <- alpha e - J_c dq_c``) and the step is recomputed with the remaining joints, up to n
times. Steps are scaled to ``||dq||_inf <= max_step``; a step that increases the error is
undone and retried with half its size (backtracking), so full steps (alpha = 1) cannot
oscillate. The secondary motion fades proportionally to the task error below
``secondary_fade`` so it cannot create an error floor (second-order leakage), and the
regularisation (lambda of damped least squares,
sigma_0 of the filter) fades the same way below ``regularisation_fade``, so the last
iterations are Newton steps: near a singularity a fixed damping would slow the final
convergence to a crawl (per-iteration factor ``lambda^2 / (sigma^2 + lambda^2)``). Above
that error the inverses are exactly those of math.md; set it to 0 to keep them fixed.

A stall (the error did not shrink by ``stall_ratio`` over ``stall_window`` iterations, or
the iteration budget of an attempt ran out) triggers a restart from a random configuration
within the limits, drawn from a generator seeded by ``options.seed`` (deterministic).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from promplan.errors import InvalidInputError
from promplan.geometry.clik.options import CLIKOptions
from promplan.geometry.clik.pseudoinverse import (
    condition_of,
    gains_and_rank,
    inverse_condition,
)
from promplan.geometry.clik.results import IKResult
from promplan.geometry.clik.secondary import SecondaryTask
from promplan.geometry.kinematics import jacobian_from_pinocchio
from promplan.geometry.robot import Robot
from promplan.validation import FloatArray, as_array

__all__ = ["CLIKOptions", "CLIKSolver", "check_rotation", "solve_clik"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def check_rotation(name: str, value: Any) -> FloatArray:
    """Validate a rotation matrix ``(3, 3)`` (orthonormal to 1e-6, determinant +1)."""
    R = as_array(name, value, (3, 3))
    if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-6 or np.linalg.det(R) <= 0.0:
        raise InvalidInputError(name, "a rotation matrix (orthonormal, det +1)",
                                f"R^T R - I up to {np.max(np.abs(R.T @ R - np.eye(3))):.3g}, "
                                f"det {np.linalg.det(R):.3g}")
    return R


class CLIKSolver:
    """A reusable CLIK solver for one robot, task frame(s) and options (owns its buffers).

    Not thread-safe (one Pinocchio ``Data``); a solve is deterministic: its restarts draw
    from a generator seeded with ``options.seed`` afresh for every solve.

    Parameters
    ----------
    robot : Robot
    frame : str or sequence of str, optional
        Task frame (default ``robot.end_effector``), or several frames solved together
        (stacked tasks, e.g. ``("left_ee", "right_ee")`` of the bimanual robot): targets
        are then ``(k, 3)`` positions and ``(k, 3, 3)`` orientations.
    options : CLIKOptions, optional
    """

    def __init__(self, robot: Robot, frame: str | Sequence[str] | None = None,
                 options: CLIKOptions | None = None) -> None:
        self.robot = robot
        self.options = options or CLIKOptions()
        self.single = frame is None or isinstance(frame, str)
        if frame is None:
            frames: tuple[str, ...] = (robot.end_effector,)
        elif isinstance(frame, str):
            frames = (frame,)
        else:
            frames = tuple(frame)
            if not frames:
                raise InvalidInputError("frame", "a frame name or a non-empty sequence of them",
                                        "an empty sequence")
        self.frames = frames
        self.frame = frames[0]
        self.frame_ids = tuple(robot.frame_id(f) for f in frames)
        self.data = robot.model.createData()
        if self.options.q_rest is None:
            self.q_rest = robot.q_mid
        else:
            self.q_rest = as_array("options.q_rest", self.options.q_rest, (robot.n_dofs,))
        self.secondary = SecondaryTask(self.options.secondary, self.options.secondary_gain,
                                       robot.q_min, robot.q_max, self.q_rest)

    def start_configuration(self, q0: Any) -> FloatArray:
        """Validated start ``(n,)`` (default mid-range)."""
        if q0 is None:
            return self.robot.q_mid.copy()
        return as_array("q0", q0, (self.robot.n_dofs,), copy=True)

    def check_targets(self, position: Any, orientation: Any, name: str = "position",
                      orientation_name: str = "orientation") -> tuple[
                          FloatArray, FloatArray | None]:
        """Validated targets as ``(k, 3)`` positions and ``(k, 3, 3)`` rotations or None.

        One frame: ``position (3,)``, ``orientation (3, 3)``; k frames: ``(k, 3)``,
        ``(k, 3, 3)``.
        """
        k = len(self.frames)
        if self.single:
            p = as_array(name, position, (3,)).reshape(1, 3)
            if orientation is None:
                return p, None
            return p, check_rotation(orientation_name, orientation).reshape(1, 3, 3)
        p = as_array(name, position, (k, 3))
        if orientation is None:
            return p, None
        R = as_array(orientation_name, orientation, (k, 3, 3))
        for i in range(k):
            check_rotation(f"{orientation_name}[{i}]", R[i])
        return p, R

    def solve(self, position: Any, orientation: Any = None, q0: Any = None) -> IKResult:
        """Solve for one target (validated); see :func:`solve_clik`."""
        p, R = self.check_targets(position, orientation)
        q = self.start_configuration(q0)
        return self.solve_unchecked(p, R, q, self.robot.q_min, self.robot.q_max)

    # -- the iteration (inputs trusted) -------------------------------------------------

    def _error(self, q: FloatArray, p: FloatArray, R: FloatArray | None) -> tuple[
            FloatArray, FloatArray, float, float]:
        """(e, J, position error, orientation error) at ``q``; targets ``(k, 3)``, ``(k, 3, 3)``.

        The errors are the largest over the frames.
        """
        model, data = self.robot.model, self.data
        if len(self.frame_ids) == 1:
            fid = self.frame_ids[0]
            jacobians = [jacobian_from_pinocchio(
                pin.computeFrameJacobian(model, data, q, fid, _LWA), model.nv)]
            poses = [data.oMf[fid]]
        else:
            pin.computeJointJacobians(model, data, q)
            poses = [pin.updateFramePlacement(model, data, fid) for fid in self.frame_ids]
            jacobians = [jacobian_from_pinocchio(pin.getFrameJacobian(model, data, fid, _LWA),
                                                 model.nv) for fid in self.frame_ids]
        ep = p - np.array([pose.translation for pose in poses])
        err_p = float(np.sqrt(np.max(np.sum(ep * ep, axis=1))))
        linear = [J6[:3] for J6 in jacobians]
        if R is None:
            return ep.ravel(), np.vstack(linear), err_p, 0.0
        eo = np.array([pin.log3(R[i] @ pose.rotation.T) for i, pose in enumerate(poses)])
        err_o = float(np.sqrt(np.max(np.sum(eo * eo, axis=1))))
        w = self.options.orientation_weight
        J = np.vstack(linear + [w * J6[3:] for J6 in jacobians])
        return np.concatenate((ep.ravel(), w * eo.ravel())), J, err_p, err_o

    def _direction(self, J: FloatArray, residual: FloatArray, dq0: FloatArray | None,
                   scale: float) -> tuple[FloatArray, float]:
        """``J^# residual + (I - J^+ J) dq0`` by matrix-vector products on the thin SVD.

        ``scale`` in (0, 1] multiplies the regularisation (lambda, sigma_0).
        """
        opt = self.options
        u, sigma, vt = np.linalg.svd(J, full_matrices=False)
        gains, effective, rank = gains_and_rank(sigma, opt.method, scale * opt.damping,
                                                scale * opt.sigma0, opt.nu)
        dq: FloatArray = vt.T @ (gains * (u.T @ residual))
        if dq0 is not None:
            v_range = vt[:rank]
            dq += dq0 - v_range.T @ (v_range @ dq0)
        return dq, condition_of(effective)

    def _step(self, q: FloatArray, e: FloatArray, J: FloatArray, err: float,
              lo: FloatArray, hi: FloatArray, max_step: float) -> tuple[FloatArray, float]:
        """Limit-aware step ``dq`` and the inverse's condition number (module docstring)."""
        opt = self.options
        dq0 = None
        if self.secondary.active:
            dq0 = self.secondary.motion(q)
            if err < opt.secondary_fade:
                dq0 *= err / opt.secondary_fade
        task = opt.gain * e
        scale = 1.0
        if err < opt.regularisation_fade:
            scale = max(err / opt.regularisation_fade, 1e-12)
        dq, condition = self._direction(J, task, dq0, scale)
        free = None
        for _ in range(q.size):
            biggest = float(np.max(np.abs(dq)))
            if biggest > max_step:
                dq *= max_step / biggest
            new = q + dq
            over = (new > hi) | (new < lo)
            if free is not None:
                over &= free
            if not over.any():
                break
            dq[over] = np.minimum(np.maximum(new[over], lo[over]), hi[over]) - q[over]
            free = ~over if free is None else free & ~over
            if not free.any():
                break
            fixed = ~free
            dq[free], _ = self._direction(J[:, free], task - J[:, fixed] @ dq[fixed],
                                          None if dq0 is None else dq0[free], scale)
        return np.minimum(np.maximum(q + dq, lo), hi) - q, condition

    def solve_unchecked(self, p: FloatArray, R: FloatArray | None, q: FloatArray,
                        lo: FloatArray, hi: FloatArray) -> IKResult:
        """CLIK from ``q (n,)`` within the box ``[lo, hi]`` (inputs already validated).

        ``p (k, 3)`` and ``R (k, 3, 3)`` or None are the targets of the k task frames
        (as returned by :meth:`check_targets`).
        """
        opt = self.options
        q = np.clip(q, lo, hi)
        w = opt.orientation_weight
        best: tuple[float, FloatArray, float, float, FloatArray] | None = None
        iterations = 0
        worst_condition = 0.0
        low = np.where(np.isfinite(lo), lo, -np.pi)
        high = np.where(np.isfinite(hi), hi, np.pi)
        rng: np.random.Generator | None = None
        for attempt in range(opt.restarts + 1):
            if attempt > 0:
                # seeded per solve: the same problem gives the same answer whatever came before
                rng = rng or np.random.default_rng(opt.seed)
                q = rng.uniform(low, high)
            history: list[float] = []
            max_step = opt.max_step
            previous: tuple[FloatArray, FloatArray, FloatArray, float, float] | None = None
            for k in range(opt.max_iterations + 1):
                e, J, err_p, err_o = self._error(q, p, R)
                err = float(np.hypot(err_p, w * err_o))
                if previous is not None and err > previous[3]:
                    # overshoot: back to the previous iterate, with half the last step
                    q, e, J, err, last = previous
                    max_step = 0.5 * last
                    previous = None
                else:
                    max_step = opt.max_step
                    if best is None or err < best[0]:
                        best = (err, q.copy(), err_p, err_o, J)
                    if err_p <= opt.position_tolerance and err_o <= opt.orientation_tolerance:
                        return self._result(q, True, err_p, err_o, iterations, attempt, J,
                                            worst_condition)
                    history.append(err)
                    if (len(history) > opt.stall_window
                            and err > opt.stall_ratio * history[-1 - opt.stall_window]):
                        break
                if k == opt.max_iterations:
                    break
                dq, condition = self._step(q, e, J, err, lo, hi, max_step)
                worst_condition = max(worst_condition, condition)
                previous = (q, e, J, err, float(np.max(np.abs(dq))))
                q = q + dq
                iterations += 1
        assert best is not None
        _, q_best, err_p, err_o, J = best
        return self._result(q_best, False, err_p, err_o, iterations, opt.restarts, J,
                            worst_condition)

    def _result(self, q: FloatArray, success: bool, err_p: float, err_o: float,
                iterations: int, restarts: int, J: FloatArray,
                max_inverse_condition: float) -> IKResult:
        opt = self.options
        sigma = np.linalg.svd(J, compute_uv=False)
        condition = float(sigma[0] / sigma[-1]) if sigma[-1] > 0 else float("inf")
        final = inverse_condition(sigma, opt.method, opt.damping, opt.sigma0, opt.nu)
        q = q.copy()
        q.setflags(write=False)
        return IKResult(q, success, err_p, err_o, iterations, restarts, condition,
                        max(max_inverse_condition, final))


def solve_clik(
    robot: Robot,
    position: Any,
    orientation: Any = None,
    *,
    q0: Any = None,
    frame: str | Sequence[str] | None = None,
    options: CLIKOptions | None = None,
) -> IKResult:
    """Joint configuration placing ``frame`` at a target, by closed-loop inverse kinematics.

    Parameters
    ----------
    robot : Robot
    position : (3,) [m]
        Target position of the frame origin in the world; ``(k, 3)`` for k frames.
    orientation : (3, 3), optional
        Target rotation matrix of the frame (world), ``(k, 3, 3)`` for k frames; position
        only when None.
    q0 : (n,) [rad], optional
        Start configuration (default ``robot.q_mid``).
    frame : str or sequence of str, optional
        Task frame (default ``robot.end_effector``) or frames solved together.
    options : CLIKOptions, optional

    Returns
    -------
    IKResult
        The best configuration found; ``success`` tells whether it meets the tolerances.

    Raises
    ------
    InvalidInputError
        Bad shapes, NaN, a non-rotation orientation, an unknown frame (valid names listed).
    """
    return CLIKSolver(robot, frame, options).solve(position, orientation, q0)
