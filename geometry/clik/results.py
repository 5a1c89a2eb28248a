"""Result types of the CLIK solvers (immutable NamedTuples of read-only arrays)."""

from __future__ import annotations

from typing import NamedTuple

from promplan.validation import FloatArray

__all__ = ["IKResult", "TrajectoryIKResult"]


class IKResult(NamedTuple):
    """Outcome of one CLIK solve.

    Attributes
    ----------
    q : (n,) [rad]
        Final configuration (within the joint limits).
    success : bool
        Position (and orientation, if targeted) errors within tolerance.
    position_error : float [m]
        ``||p_target - p(q)||``.
    orientation_error : float [rad]
        ``||log(R_target R(q)^T)||`` (0 without an orientation target).
    iterations : int
        CLIK iterations over all attempts.
    restarts : int
        Random restarts used (0: solved from the start configuration).
    condition : float
        Condition number of the task Jacobian at ``q``.
    inverse_condition : float
        Largest condition number of the effective singular values of the applied
        pseudoinverse over the iterations (bounded for the filtered inverse).
    """

    q: FloatArray
    success: bool
    position_error: float
    orientation_error: float
    iterations: int
    restarts: int
    condition: float
    inverse_condition: float


class TrajectoryIKResult(NamedTuple):
    """Outcome of a task-space trajectory to joint trajectory solve (one row per waypoint).

    Attributes
    ----------
    Q : (N, n) [rad]
        Joint trajectory.
    success : (N,) bool
    position_error : (N,) [m]
    orientation_error : (N,) [rad]
    iterations : (N,) int
    restarts : (N,) int
    condition : (N,)
    inverse_condition : (N,)
    """

    Q: FloatArray
    success: FloatArray
    position_error: FloatArray
    orientation_error: FloatArray
    iterations: FloatArray
    restarts: FloatArray
    condition: FloatArray
    inverse_condition: FloatArray

    @property
    def all_succeeded(self) -> bool:
        """Whether every waypoint met its tolerance."""
        return bool(self.success.all())
