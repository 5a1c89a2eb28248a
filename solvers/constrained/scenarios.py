"""Reproducible problem setups shared by the tests, the benchmark and the docs.

``frank_2d(n_obstacles)`` rebuilds the 2D setups of Frank et al. (Constrained ProMPs,
T-RO 2022): a 2-DoF point ProMP with 10 basis functions fitted to demonstrations that
go from (0, 0) to (3, 0) with a random sideways bulge, evaluated on 101 steps, with 1 to
3 circular obstacles of radius 0.3 to 0.6 placed on (or next to) the prior's mean path,
a via-point and a wall.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from promplan.validation import FloatArray

__all__ = ["Frank2D", "frank_2d", "point_demos"]


class Frank2D(NamedTuple):
    """A 2D setup: prior ProMP, circle centres (K, 2) and radii (K,), via-points, walls."""

    promp: Any
    centers: FloatArray
    radii: FloatArray
    via_points: tuple[Any, ...]
    walls: tuple[Any, ...]
    steps: int


def point_demos(n_demos: int = 30, n_steps: int = 101, seed: int = 0) -> FloatArray:
    """Demonstrations (n_demos, n_steps, 2): ``x = 3 t + sum_k a_k sin(k pi t)``,
    ``y = sum_k b_k sin(k pi t)`` (k = 1..8, amplitudes 0.05 / sqrt(k), 0.15 / sqrt(k))."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n_steps)
    k = np.arange(1, 9)
    modes = np.sin(np.pi * k[None, :] * t[:, None])  # (n_steps, 5)
    ay = (0.15 / np.sqrt(k)) * rng.standard_normal((n_demos, k.size))
    ax = (0.05 / np.sqrt(k)) * rng.standard_normal((n_demos, k.size))
    x = 3.0 * t[None, :] + ax @ modes.T
    y = ay @ modes.T
    return np.stack([x, y], axis=-1)


def frank_2d(n_obstacles: int = 1, *, seed: int = 0, n_basis: int = 10,
             n_steps: int = 101) -> Frank2D:
    """The setup with ``n_obstacles`` in {1, 2, 3} circles (radius 0.3 to 0.6)."""
    from promplan.solvers.constrained.limits import Wall
    from promplan.solvers.promp import Observation, fit_promp

    promp = fit_promp(point_demos(seed=seed, n_steps=n_steps), n_basis).promp
    centers = np.array([[1.5, 0.02], [0.6, -0.35], [2.3, -0.75]])[:n_obstacles]
    radii = np.array([0.4, 0.3, 0.6])[:n_obstacles]
    vias = (Observation(0.75, np.array([2.3, 0.15])),)
    walls = (Wall(np.array([0.0, 1.0]), 1.2, "wall"),)
    return Frank2D(promp, centers, radii, vias, walls, n_steps)


class ArmReaching(NamedTuple):
    """Workload C1: arm7, a 20-basis ProMP of 20 reaching demos, a new goal, obstacles."""

    robot: Any
    promp: Any
    scene: Any
    goal: Any
    steps: int


def reaching_demos(n_demos: int = 20, n_steps: int = 100, seed: int = 0) -> FloatArray:
    """Joint demos (n_demos, n_steps, 7): minimum-jerk reaches from a fixed start to
    perturbed goals, each with a random sin(pi t) bump per joint [rad]."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n_steps)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    q0 = np.array([0.0, -0.6, 0.0, -1.8, 0.0, 1.2, 0.0])
    dq = np.array([0.9, 0.5, 0.2, 0.6, 0.1, -0.4, 0.3])
    goals = q0 + dq + 0.1 * rng.standard_normal((n_demos, 7))
    bumps = 0.1 * rng.standard_normal((n_demos, 7))
    return (q0[None, None, :] + (goals - q0)[:, None, :] * s[None, :, None]
            + bumps[:, None, :] * np.sin(np.pi * t)[None, :, None])


def arm_reaching(n_obstacles: int = 1, *, n_steps: int = 100, n_basis: int = 20,
                 radius: float = 0.06, seed: int = 0) -> ArmReaching:
    """Workload C1 of workloads.md: spheres on the end-effector's prior mean path
    (phases 0.5, 0.35, 0.7), a new goal (phase 1) offset from the prior's end."""
    from promplan.geometry.kinematics import frame_positions
    from promplan.geometry.robot import load_robot
    from promplan.geometry.scene import Obstacle, Scene
    from promplan.solvers.promp import Observation, fit_promp

    robot = load_robot("arm7")
    promp = fit_promp(reaching_demos(n_steps=n_steps, seed=seed), n_basis,
                      duration=2.0).promp
    phases = np.array([0.5, 0.35, 0.7])[:n_obstacles]
    centers = frame_positions(robot, promp.mean_trajectory(phases))
    obstacles = []
    for i, c in enumerate(centers):
        pose = np.eye(4)
        pose[:3, 3] = c
        obstacles.append(Obstacle.sphere(f"ball{i}", radius, pose))
    end = promp.mean_trajectory(np.array([1.0]))[0]
    goal = Observation(1.0, end + np.array([0.1, -0.05, 0.05, 0.05, 0.0, 0.05, -0.1]))
    return ArmReaching(robot, promp, Scene(tuple(obstacles)), goal, n_steps)
