"""``validate``: simulate a joint trajectory in MuJoCo and report tracking, contacts,
limit violations and clearance."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from promplan.geometry.validation import validate_trajectory
from promplan.service.operations import Context, Operation
from promplan.service.operations.world import robot_by_name, scene_from_params, trajectory_for
from promplan.service.schemas import Flag, Matrix, Model, Real

__all__ = ["ValidateReply", "ValidateRequest", "validate"]


class ValidateRequest(Model):
    """Plan ``Q (N, n_dofs)`` [rad] executed over ``duration`` [s] by ``robot`` among
    ``scene``'s obstacles, tracked by ``controller`` at ``sim_dt`` [s]."""

    robot: str = "arm7"
    scene: dict[str, Any] | None = None
    Q: Matrix
    duration: Real = Field(gt=0, le=600)
    controller: Literal["computed_torque", "position"] = "computed_torque"
    sim_dt: Real = Field(default=0.001, gt=0, le=0.01)
    clearance_threshold: Real = Field(default=0.02, ge=0)
    require_clearance: Flag = False
    tracking_tolerance: Real = Field(default=0.05, gt=0)


class ValidateReply(Model):
    """``success`` and its ``reasons``; ``report`` is ``ValidationReport.to_dict()``."""

    success: Flag
    reasons: list[str]
    report: dict[str, Any]


def validate(request: ValidateRequest, context: Context) -> ValidateReply:
    """Simulate the plan in MuJoCo (geometry.validation.validate_trajectory)."""
    robot = robot_by_name(request.robot)
    scene = scene_from_params(request.scene)
    Q = trajectory_for(robot, request.Q)
    context.check_deadline("validate")
    report = validate_trajectory(robot, scene, Q, request.duration,
                                 controller=request.controller, sim_dt=request.sim_dt,
                                 clearance_threshold=request.clearance_threshold,
                                 require_clearance=request.require_clearance,
                                 tracking_tolerance=request.tracking_tolerance,
                                 keep_trace=False, deadline=context.solver_deadline)
    return ValidateReply(success=bool(report.success), reasons=list(report.reasons),
                         report=report.to_dict())


OPERATIONS = (
    Operation("validate", "simulate a joint trajectory in MuJoCo and report",
              ValidateRequest, ValidateReply, validate),
)
