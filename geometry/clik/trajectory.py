"""Task-space trajectory to joint trajectory by CLIK, warm-started waypoint to waypoint.

Each waypoint k is solved by :class:`~promplan.geometry.clik.solver.CLIKSolver` from the
solution of waypoint k-1 (the first from ``q0``), so consecutive configurations stay on one
branch of the redundancy. With ``dt`` given, waypoint k > 0 is also confined to the box
``|q_k - q_{k-1}| <= v_max dt`` intersected with the position limits, so the joint
trajectory respects the velocity limits [rad/s] at that sampling period; a waypoint that is
then unreachable is reported (``success[k] = False``) rather than jumped to. Restarts at a
waypoint draw within that box.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from promplan.geometry.clik.results import IKResult, TrajectoryIKResult
from promplan.geometry.clik.solver import CLIKOptions, CLIKSolver, check_rotation
from promplan.geometry.robot import Robot
from promplan.validation import as_array, check_range, freeze

__all__ = ["solve_clik_trajectory"]


def solve_clik_trajectory(
    robot: Robot,
    positions: Any,
    orientations: Any = None,
    *,
    q0: Any = None,
    frame: str | None = None,
    options: CLIKOptions | None = None,
    dt: float | None = None,
) -> TrajectoryIKResult:
    """Joint trajectory tracking a task-space trajectory of ``frame``.

    Parameters
    ----------
    robot : Robot
    positions : (N, 3) [m]
        Target positions of the frame origin.
    orientations : (N, 3, 3), optional
        Target rotation matrices (position only when None).
    q0 : (n,) [rad], optional
        Start configuration of the first waypoint (default ``robot.q_mid``).
    frame : str, optional
        Task frame (default ``robot.end_effector``).
    options : CLIKOptions, optional
    dt : float > 0 [s], optional
        Sampling period; bounds each joint step by ``v_max dt``.

    Returns
    -------
    TrajectoryIKResult
        One row per waypoint.
    """
    P = as_array("positions", positions, (None, 3))
    n_points = P.shape[0]
    Rs = None
    if orientations is not None:
        Rs = as_array("orientations", orientations, (n_points, 3, 3))
        for k in range(n_points):
            check_rotation(f"orientations[{k}]", Rs[k])
    if dt is not None:
        dt = check_range("dt", dt, 0.0, low_open=True)
    solver = CLIKSolver(robot, frame, options)
    q = solver.start_configuration(q0)
    results: list[IKResult] = []
    for k in range(n_points):
        lo, hi = robot.q_min, robot.q_max
        if dt is not None and k > 0:
            lo = np.maximum(lo, q - robot.v_max * dt)
            hi = np.minimum(hi, q + robot.v_max * dt)
        out = solver.solve_unchecked(P[k], None if Rs is None else Rs[k], q, lo, hi)
        results.append(out)
        q = np.array(out.q)
    fields = [np.array([getattr(r, name) for r in results]) for name in IKResult._fields]
    Q = fields[0].reshape(n_points, robot.n_dofs)
    arrays = [Q, *fields[1:]]
    freeze(*arrays)
    return TrajectoryIKResult(*arrays)
