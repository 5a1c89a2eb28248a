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

from collections.abc import Sequence
from typing import Any

import numpy as np

from promplan.deadline import Deadline, check_deadline
from promplan.geometry.clik.results import IKResult, TrajectoryIKResult
from promplan.geometry.clik.solver import CLIKOptions, CLIKSolver
from promplan.geometry.robot import Robot
from promplan.validation import as_array, check_range, freeze

__all__ = ["solve_clik_trajectory"]


def solve_clik_trajectory(
    robot: Robot,
    positions: Any,
    orientations: Any = None,
    *,
    q0: Any = None,
    frame: str | Sequence[str] | None = None,
    options: CLIKOptions | None = None,
    dt: float | None = None,
    deadline: Deadline | None = None,
) -> TrajectoryIKResult:
    """Joint trajectory tracking a task-space trajectory of ``frame``.

    Parameters
    ----------
    robot : Robot
    positions : (N, 3) [m]
        Target positions of the frame origin; ``(N, k, 3)`` for k frames.
    orientations : (N, 3, 3), optional
        Target rotation matrices, ``(N, k, 3, 3)`` for k frames (position only when None).
    q0 : (n,) [rad], optional
        Start configuration of the first waypoint (default ``robot.q_mid``).
    frame : str or sequence of str, optional
        Task frame (default ``robot.end_effector``) or frames solved together.
    options : CLIKOptions, optional
    dt : float > 0 [s], optional
        Sampling period; bounds each joint step by ``v_max dt``.
    deadline : Deadline, optional
        Wall-clock budget (:class:`promplan.deadline.Deadline`, absolute ``time.time()``
        [s]), checked before every waypoint's solve; None: no budget.

    Returns
    -------
    TrajectoryIKResult
        One row per waypoint.

    Raises
    ------
    DeadlineReached
        ``deadline`` passed before a waypoint (stage ``"CLIK waypoint k"``).
    """
    solver = CLIKSolver(robot, frame, options)
    k_frames = len(solver.frames)
    frame_shape: tuple[int, ...] = () if solver.single else (k_frames,)
    P = as_array("positions", positions, (None, *frame_shape, 3))
    n_points = P.shape[0]
    Rs = None
    if orientations is not None:
        Rs = as_array("orientations", orientations, (n_points, *frame_shape, 3, 3))
    targets = [
        solver.check_targets(P[k], None if Rs is None else Rs[k], f"positions[{k}]",
                             f"orientations[{k}]")
        for k in range(n_points)
    ]
    if dt is not None:
        dt = check_range("dt", dt, 0.0, low_open=True)
    q = solver.start_configuration(q0)
    results: list[IKResult] = []
    for k, (p, R) in enumerate(targets):
        check_deadline(deadline, f"CLIK waypoint {k}")
        lo, hi = robot.q_min, robot.q_max
        if dt is not None and k > 0:
            lo = np.maximum(lo, q - robot.v_max * dt)
            hi = np.minimum(hi, q + robot.v_max * dt)
        out = solver.solve_unchecked(p, R, q, lo, hi)
        results.append(out)
        q = np.array(out.q)
    fields = [np.array([getattr(r, name) for r in results]) for name in IKResult._fields]
    Q = fields[0].reshape(n_points, robot.n_dofs)
    arrays = [Q, *fields[1:]]
    freeze(*arrays)
    return TrajectoryIKResult(*arrays)
