"""Null-space secondary tasks for CLIK: joint-limit avoidance and a preferred posture.

Each task returns the joint motion ``dq_0 (n,)`` [rad per iteration] that the solver
projects into the null space of the main task, ``dq = J^# (alpha e) + (I - J^+ J) dq_0``
(math.md, "Closed-loop inverse kinematics").

- ``"joint_limits"``: ``dq_0 = -k_0 (q - q_mid) / (q_range / 2)``, the negative gradient
  (scaled) of ``H(q) = sum_i ((q_i - q_mid,i) / (q_range,i / 2))^2 / 2``, which is 1/2 at a
  limit and 0 mid-range; joints without finite limits are left alone.
- ``"posture"``: ``dq_0 = -k_0 (q - q_rest)``.
- ``"none"``: no secondary task.
"""

from __future__ import annotations

import numpy as np

from promplan.validation import FloatArray

__all__ = ["SECONDARY_TASKS", "SecondaryTask", "compute_secondary_motion"]

SECONDARY_TASKS = ("joint_limits", "posture", "none")


class SecondaryTask:
    """A null-space task with its constants precomputed (``motion(q)`` is called per iteration).

    Parameters
    ----------
    kind : {"joint_limits", "posture", "none"}
    gain : float >= 0
        k_0.
    q_min, q_max : (n,)
        The robot's position limits (not a per-waypoint box).
    q_rest : (n,)
        The posture of the ``"posture"`` task.
    """

    def __init__(self, kind: str, gain: float, q_min: FloatArray, q_max: FloatArray,
                 q_rest: FloatArray) -> None:
        self.active = kind != "none" and gain != 0.0
        if kind == "posture":
            self.scale = np.full(q_rest.shape, -gain)
            self.center = np.array(q_rest, dtype=float)
        else:
            finite = np.isfinite(q_min) & np.isfinite(q_max)
            half = np.where(finite, 0.5 * (q_max - q_min), 1.0)
            self.scale = np.where(finite, -gain / half, 0.0)
            self.center = np.where(finite, 0.5 * (q_max + q_min), 0.0)

    def motion(self, q: FloatArray) -> FloatArray:
        """``dq_0 (n,)`` at ``q (n,)``."""
        if not self.active:
            return np.zeros_like(q)
        out: FloatArray = self.scale * (q - self.center)
        return out


def compute_secondary_motion(kind: str, q: FloatArray, gain: float, q_min: FloatArray,
                             q_max: FloatArray, q_rest: FloatArray) -> FloatArray:
    """Secondary joint motion ``dq_0 (n,)`` for task ``kind`` at ``q (n,)`` (see module doc)."""
    return SecondaryTask(kind, gain, q_min, q_max, q_rest).motion(q)
