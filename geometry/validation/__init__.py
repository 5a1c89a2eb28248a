"""promplan.geometry.validation: simulate a planned joint trajectory in MuJoCo and report.

>>> from promplan.geometry.robot import load_robot
>>> from promplan.geometry.validation import validate_trajectory
>>> report = validate_trajectory(load_robot("arm7"), None, Q, 2.0)  # doctest: +SKIP

See :func:`validate_trajectory` for the options, :class:`ValidationReport` for the
result, :func:`render_frames` and :func:`plot_tracking` for pictures.
"""

from promplan.geometry.validation.plot import plot_tracking
from promplan.geometry.validation.reference import Reference, resample_reference, waypoint_times
from promplan.geometry.validation.render import RenderError, render_frames, save_png
from promplan.geometry.validation.report import (
    ContactSummary,
    LimitViolation,
    PairClearance,
    TrackingError,
    ValidationReport,
)
from promplan.geometry.validation.scene_model import (
    CONTROLLERS,
    SimulationModel,
    build_simulation_model,
    spec_from_robot_and_scene,
)
from promplan.geometry.validation.tracking import SimulationTrace, simulate_tracking
from promplan.geometry.validation.validate import validate_trajectory

__all__ = [
    "CONTROLLERS",
    "ContactSummary",
    "LimitViolation",
    "PairClearance",
    "Reference",
    "RenderError",
    "SimulationModel",
    "SimulationTrace",
    "TrackingError",
    "ValidationReport",
    "build_simulation_model",
    "plot_tracking",
    "render_frames",
    "resample_reference",
    "save_png",
    "simulate_tracking",
    "spec_from_robot_and_scene",
    "validate_trajectory",
    "waypoint_times",
]
