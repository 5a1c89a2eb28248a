"""The demo's task: reaching demonstrations on the 7-DoF arm, a new goal and an obstacle.

Demonstrations are task-space reaching motions (minimum-jerk from a common start to goals
spread around a nominal goal, lifted by a vertical bump), turned into joint trajectories
by CLIK (:func:`promplan.geometry.clik.solve_clik_trajectory`). The new task moves the goal
and puts a sphere on the end-effector path of the goal-conditioned prior. A rollout's
cost combines the goal error, the joint accelerations and the clearance deficit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from promplan.geometry.clik import solve_clik, solve_clik_trajectory
from promplan.geometry.robot import Robot
from promplan.validation import FloatArray

__all__ = ["DemoTask", "make_demonstrations", "minimum_jerk", "rollout_cost"]


@dataclass(frozen=True)
class DemoTask:
    """Settings of the demo task (lengths in metres, times in seconds)."""

    n_demos: int = 15
    n_steps: int = 100
    duration: float = 3.0
    start: tuple[float, float, float] = (0.45, 0.35, 0.45)
    goal: tuple[float, float, float] = (0.45, -0.35, 0.45)
    goal_spread: float = 0.05
    bump: float = 0.12
    bump_spread: float = 0.03
    new_goal: tuple[float, float, float] = (0.5, -0.4, 0.42)
    obstacle_radius: float = 0.07
    d_safe: float = 0.03
    d_prefer: float = 0.08
    exploration: float = 50.0
    seed: int = 0


def minimum_jerk(n_steps: int) -> FloatArray:
    """Minimum-jerk profile s(t) = 10 t^3 - 15 t^4 + 6 t^5 on linspace(0, 1, n_steps)."""
    t = np.linspace(0.0, 1.0, n_steps)
    return 10 * t**3 - 15 * t**4 + 6 * t**5


def make_demonstrations(robot: Robot, task: DemoTask) -> tuple[list[FloatArray], FloatArray]:
    """Joint-space reaching demonstrations of ``robot``'s end effector.

    Returns
    -------
    demos : list of (n_steps, n_dofs) arrays [rad]
    q_start : (n_dofs,) [rad]
        The common start configuration (CLIK solution at ``task.start``).
    """
    rng = np.random.default_rng(task.seed)
    start = np.asarray(task.start)
    q_start = solve_clik(robot, start).q
    s = minimum_jerk(task.n_steps)
    dt = task.duration / (task.n_steps - 1)
    demos = []
    for _ in range(task.n_demos):
        goal = np.asarray(task.goal) + task.goal_spread * rng.standard_normal(3) * [1, 1, 0.5]
        bump = task.bump + task.bump_spread * rng.standard_normal()
        path = start + (goal - start) * s[:, None]
        path[:, 2] += bump * np.sin(np.pi * s)
        result = solve_clik_trajectory(robot, path, q0=q_start, dt=dt)
        demos.append(np.array(result.Q))
    return demos, q_start


def rollout_cost(
    ee_final: FloatArray,
    goal: FloatArray,
    qdd: FloatArray,
    min_distance: FloatArray,
    d_safe: float,
    d_prefer: float,
    dt: float,
    *,
    q: FloatArray | None = None,
    qd: FloatArray | None = None,
    q_min: FloatArray | None = None,
    q_max: FloatArray | None = None,
    v_max: FloatArray | None = None,
) -> FloatArray:
    """Cost of a batch of rollouts (lower is better).

    The constrained conditioning already meets the hard constraints (goal, limits,
    clearance >= d_safe); the policy search optimises what a QP cannot express: a
    preferred clearance margin ``d_prefer`` as a soft, non-smooth preference, traded
    against goal accuracy and effort.

    Parameters
    ----------
    ee_final : (n, 3) [m]
        End-effector position at the end of each rollout.
    goal : (3,) [m]
    qdd : (n, n_steps, n_dofs) [rad/s^2]
        Joint accelerations.
    min_distance : (n, n_steps) [m]
        Smallest signed robot-obstacle distance per waypoint.
    d_safe, d_prefer : float [m]
        Required and preferred clearance.
    dt : float [s]
    q, qd : (n, n_steps, n_dofs) [rad], [rad/s], optional
        Joint positions and velocities, penalised beyond ``q_min``/``q_max`` and
        ``v_max`` (the policy search does not see the hard limits of the QP).

    Returns
    -------
    cost : (n,)
        ``1e4 |ee - goal|^2 + 1e-3 int |qdd|^2 dt + 1e3 int max(0, d_prefer - d)^2 dt
        + 1e5 int max(0, d_safe - d)^2 dt`` + 1e5 int (limit excess)^2 dt.
    """
    goal_term = 1e4 * np.sum((ee_final - goal) ** 2, axis=1)
    effort = 1e-3 * np.sum(qdd**2, axis=(1, 2)) * dt
    margin = 1e3 * np.sum(np.maximum(0.0, d_prefer - min_distance) ** 2, axis=1) * dt
    unsafe = 1e5 * np.sum(np.maximum(0.0, d_safe - min_distance) ** 2, axis=1) * dt
    limits = np.zeros_like(goal_term)
    if q is not None and q_min is not None and q_max is not None:
        excess = np.maximum(0.0, q - q_max) + np.maximum(0.0, q_min - q)
        limits += 1e5 * np.sum(excess**2, axis=(1, 2)) * dt
    if qd is not None and v_max is not None:
        limits += 1e5 * np.sum(np.maximum(0.0, np.abs(qd) - v_max) ** 2, axis=(1, 2)) * dt
    return goal_term + effort + margin + unsafe + limits
