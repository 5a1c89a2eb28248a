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
