"""Closed-loop inverse kinematics for redundant robots (math.md, "Closed-loop inverse kinematics").

- :mod:`~promplan.geometry.clik.pseudoinverse`: plain, damped and filtered pseudoinverses.
- :mod:`~promplan.geometry.clik.secondary`: null-space tasks (joint limits, posture).
- :mod:`~promplan.geometry.clik.options`: :class:`CLIKOptions`.
- :mod:`~promplan.geometry.clik.solver`: :func:`solve_clik`, :class:`CLIKSolver`.
- :mod:`~promplan.geometry.clik.trajectory`: :func:`solve_clik_trajectory` (task-space
  trajectory to joint trajectory, warm-started waypoint to waypoint).
- :mod:`~promplan.geometry.clik.results`: :class:`IKResult`, :class:`TrajectoryIKResult`.
"""

from promplan.geometry.clik.options import CLIKOptions
from promplan.geometry.clik.pseudoinverse import (
    METHODS,
    PseudoInverse,
    compute_pseudoinverse,
    filter_singular_values,
)
from promplan.geometry.clik.results import IKResult, TrajectoryIKResult
from promplan.geometry.clik.secondary import SECONDARY_TASKS, compute_secondary_motion
from promplan.geometry.clik.solver import CLIKSolver, solve_clik
from promplan.geometry.clik.trajectory import solve_clik_trajectory

__all__ = [
    "METHODS",
    "SECONDARY_TASKS",
    "CLIKOptions",
    "CLIKSolver",
    "IKResult",
    "PseudoInverse",
    "TrajectoryIKResult",
    "compute_pseudoinverse",
    "compute_secondary_motion",
    "filter_singular_values",
    "solve_clik",
    "solve_clik_trajectory",
]
