"""Constrained conditioning of ProMPs: via-points, limits, chance constraints, clearance.

The public entry point is :func:`condition_constrained` (see docs/constrained.md and
math.md, "Constrained conditioning (the QP)"). The weight-space pieces
(:mod:`.problem`, :mod:`.qp`, :mod:`.sqp`, :mod:`.infeasibility`) import no geometry;
robot-space pieces (task via-points, :mod:`.robot_clearance`, :mod:`.evaluation`) import
``promplan.geometry`` lazily.
"""

from promplan.solvers.constrained.clearance import PointClearance
from promplan.solvers.constrained.conditioning import (
    condition_constrained,
    kappa_from_alpha,
    phase_grid,
)
from promplan.solvers.constrained.contextual import condition_contextual_constrained
from promplan.solvers.constrained.evaluation import ViolationReport, estimate_violation_rate
from promplan.solvers.constrained.limits import LIMIT_TOLERANCE, JointLimits, Wall
from promplan.solvers.constrained.limits_along import LIMIT_CHECK_STEPS, LIMIT_ROUNDS
from promplan.solvers.constrained.problem import (
    ConstrainedProblem,
    ConstraintBlock,
    Linearization,
    NonlinearConstraint,
)
from promplan.solvers.constrained.qp import QPOptions
from promplan.solvers.constrained.result import (
    STATUSES,
    Conflict,
    ConstrainedResult,
    Residuals,
    Timings,
    WarmStart,
)
from promplan.solvers.constrained.sqp import SQPOptions, solve_constrained_problem
from promplan.solvers.constrained.viapoints import TaskViaPoint

__all__ = [
    "LIMIT_CHECK_STEPS",
    "LIMIT_ROUNDS",
    "LIMIT_TOLERANCE",
    "STATUSES",
    "Conflict",
    "ConstrainedProblem",
    "ConstrainedResult",
    "ConstraintBlock",
    "JointLimits",
    "Linearization",
    "NonlinearConstraint",
    "PointClearance",
    "QPOptions",
    "Residuals",
    "SQPOptions",
    "TaskViaPoint",
    "Timings",
    "ViolationReport",
    "Wall",
    "WarmStart",
    "condition_constrained",
    "condition_contextual_constrained",
    "estimate_violation_rate",
    "kappa_from_alpha",
    "phase_grid",
    "solve_constrained_problem",
]
