"""Probabilistic movement primitives (ProMP): model, observations and fitting.

Public names: :class:`ProMP`, :class:`Observation`, :class:`ConditionResult`,
:func:`fit_promp`, :class:`FitResult` (see docs/primitives.md).
"""

from promplan.solvers.promp.fit import (
    FitResult,
    data_scale,
    demo_statistics,
    fit_promp,
    log_likelihood,
)
from promplan.solvers.promp.model import FORMAT, ConditionResult, ProMP
from promplan.solvers.promp.observation import Observation, stack_observations

__all__ = [
    "FORMAT",
    "ConditionResult",
    "FitResult",
    "Observation",
    "ProMP",
    "data_scale",
    "demo_statistics",
    "fit_promp",
    "log_likelihood",
    "stack_observations",
]
