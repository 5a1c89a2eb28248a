"""``plan``: the whole pipeline in one call.

demonstrations (or a ProMP) -> fit -> constrained conditioning on the goal/via-points
under the robot's joint limits (chance-constrained with ``alpha``) and, when the scene
has obstacles, a clearance of every link from them -> the mean joint trajectory ->
collision check in the scene (self-collision included) -> optional MuJoCo validation,
over the movement's duration. The request's
deadline is checked between stages and, through the shared :class:`Context`, passed
into every stage's solver as ``deadline=context.solver_deadline`` (EM iterations, SQP
iterations and refinement rounds, collision chunks, simulation steps), so a late plan
stops inside the stage that runs out of time. ``timings_ms`` says where the time went.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from pydantic import Field

from promplan.service.errors import Infeasible, InvalidRequest
from promplan.service.operations import Context, Operation
from promplan.service.operations.collision import CollisionReply, CollisionRequest, check_collision
from promplan.service.operations.constrained import (
    LIMIT_STEPS,
    ConstrainedReply,
    ConstrainedRequest,
    RobotClearanceModel,
    TaskViaPointModel,
    check_robot_dofs,
    solve_request,
)
from promplan.service.operations.promp import FitPrompRequest, ObservationModel, ProMPModel, fit
from promplan.service.operations.validation import ValidateReply, ValidateRequest, validate
from promplan.service.operations.world import scene_from_params
from promplan.service.schemas import Flag, Integer, Matrix, Model, Real, Vector
from promplan.solvers.constrained import WarmStart
from promplan.solvers.promp import ProMP
from promplan.validation import FloatArray

__all__ = ["PlanReply", "PlanRequest", "plan"]


class PlanRequest(Model):
    """What to plan: ``demos`` (each (n_j, n_dofs) [rad]) or a fitted ``promp``; a joint
    ``goal (n_dofs,)`` [rad] and/or ``start``, extra ``via_points``, or an end-effector
    ``task_goal (3,)`` [m]; the ``scene``; ``alpha`` chance level.

    ``duration`` [s] is the movement's: the fit's, and the one the velocity limits and
    the validation assume; with a ``promp`` and no ``duration`` it is the ProMP's own
    (a given one re-times the ProMP). With obstacles in the ``scene`` the conditioning
    keeps every link ``clearance.d_safe`` [m] from them (default
    :class:`RobotClearanceModel`: 0.02 m); a plan that collides with itself is
    conditioned again keeping the robot's links apart too (unless
    ``clearance.self_collision`` is given: true applies it from the start, false never),
    the link pairs ``clearance.self_d_safe`` apart (default ``min(d_safe, 0.02)`` m;
    when that re-conditioning is infeasible the first plan stays, ``ok`` false, and
    ``conditioning.message`` says why, naming the pairs).
    ``avoid_collisions`` false only checks (obstacles and self).
    """

    robot: str = "arm7"
    scene: dict[str, Any] | None = None
    demos: list[Matrix] | None = Field(default=None, min_length=1, max_length=10_000)
    promp: ProMPModel | None = None
    n_basis: Integer = Field(default=10, ge=2, le=200)
    start: Vector | None = None
    goal: Vector | None = None
    task_goal: Vector | None = None
    via_points: list[ObservationModel] = Field(default_factory=list, max_length=1_000)
    alpha: Real | None = Field(default=None, gt=0, lt=0.5)
    n_steps: Integer = Field(default=100, ge=2, le=10_000)
    duration: Real = Field(default=2.0, gt=0, le=600)
    avoid_collisions: Flag = True
    clearance: RobotClearanceModel | None = None
    validate_in_mujoco: Flag = False


class PlanReply(Model):
    """``ok`` (conditioning solved, collision free, and validated if asked), the
    trajectory ``Q (n_steps, n_dofs)`` [rad] with its ``std``, and each stage's reply.

    ``collision`` checks the path MuJoCo executes (:func:`executed_path`: ``Q``, or the
    plan's mean at :data:`LIMIT_STEPS` phases when ``n_steps`` is smaller), self pairs
    included and swept between its waypoints (:data:`SWEPT_RESOLUTION`)."""

    ok: Flag
    Q: Matrix
    std: Matrix
    conditioning: ConstrainedReply
    collision: CollisionReply
    validation: ValidateReply | None
    timings_ms: dict[str, float]


def plan(request: PlanRequest, context: Context) -> PlanReply:
    """Run the pipeline (each stage is the corresponding operation, called with this
    ``context``: each passes ``context.solver_deadline`` into its library call)."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    def lap(stage: str) -> None:
        nonlocal t0
        now = time.perf_counter()
        timings[stage] = (now - t0) * 1e3
        t0 = now
        context.check_deadline(stage)

    from promplan.service.operations.world import robot_by_name

    robot = robot_by_name(request.robot)
    promp = request.promp
    duration = request.duration
    if request.demos is not None and promp is None:
        # one column per joint of the robot (its limits, clearance and goal), checked
        # before the fit
        for j, demo in enumerate(request.demos):
            if demo.ndim == 2 and demo.shape[1] != robot.n_dofs:
                raise InvalidRequest(
                    f"demos[{j}] has {demo.shape[1]} columns, the robot {request.robot!r} "
                    f"{robot.n_dofs} joints: one column per joint", field="params.demos")
        promp = fit(FitPrompRequest(demos=request.demos, n_basis=request.n_basis,
                                    duration=duration), context).promp
        lap("fit")
    elif promp is None or request.demos is not None:
        raise InvalidRequest("give exactly one of demos and promp", field="params.demos")
    elif "duration" in request.model_fields_set:  # re-time the given ProMP
        promp = promp.model_copy(update={"duration": duration})
    else:
        duration = promp.duration
    check_robot_dofs(promp.n_dofs, robot, "params.promp.n_dofs")
    for name, value in (("start", request.start), ("goal", request.goal)):
        if value is not None and value.shape[0] != promp.n_dofs:
            raise InvalidRequest(f"{name} must hold one value per DoF ({promp.n_dofs}), "
                                 f"got {value.shape[0]}", field=f"params.{name}")
    if request.task_goal is not None and request.task_goal.shape[0] != 3:
        raise InvalidRequest("task_goal must be an end-effector position (3,) [m], got "
                             f"{request.task_goal.shape[0]} values", field="params.task_goal")
    via = list(request.via_points)
    # the start and goal are via-points of the conditioning: conflicts name them as the
    # request does
    names: dict[str, str] = {}
    for name, value, phase in (("start", request.start, 0.0), ("goal", request.goal, 1.0)):
        if value is not None:
            names[f"via_point[{len(via)}]"] = name
            via.append(ObservationModel(phase=phase, value=value))
    task = [] if request.task_goal is None else [
        TaskViaPointModel(phase=1.0, position=request.task_goal)]

    warm: list[WarmStart] = []  # the first conditioning's, for the second
    # The limit grid, whatever the output sampling (n_steps): LIMIT_STEPS phases, refined
    # where the check along the movement finds an excess (the library's limits_along);
    # the re-conditioning starts from the first one's refined grid.
    grid: list[FloatArray] = [np.linspace(0.0, 1.0, LIMIT_STEPS)]

    def condition(clearance: RobotClearanceModel | None, again: str = ""
                  ) -> tuple[ConstrainedReply, CollisionReply, ProMP]:
        sub = ConstrainedRequest(
            promp=promp, via_points=via, task_via_points=task, robot=request.robot,
            robot_limits=True, scene=request.scene, clearance=clearance,
            alpha=request.alpha, steps=LIMIT_STEPS, n_steps=request.n_steps)
        # The re-conditioning with self-clearance starts from the first plan (the same
        # limits, steps and via-points: only the clearance rows differ), which already
        # holds the limits; from the prior's mean it restored them first.
        reply, result = solve_request(sub, context, warm[0] if warm else None, names,
                                      grid[0])
        grid[0] = result.grid
        if result.warm_start is not None and not warm:
            warm.append(result.warm_start)
        lap(f"condition{again}")
        # the path MuJoCo executes (the plan's mean at LIMIT_STEPS phases when n_steps is
        # coarser), swept between its waypoints: a self-collision between 4 coarse
        # waypoints went unseen (QA6a: -4.7 mm at n_steps 4, ok true)
        collision = check_collision(CollisionRequest(
            robot=request.robot, scene=request.scene, Q=executed_path(result.promp, reply.mean),
            self_collision=True, swept_resolution=SWEPT_RESOLUTION), context)
        lap(f"collision{again}")
        return reply, collision, result.promp

    obstacles = {o.name for o in scene_from_params(request.scene).obstacles}
    base = request.clearance or RobotClearanceModel()
    # self pairs: the user's choice if given, else added only when the plan needs them
    # (they cost a distance Jacobian per pair and phase)
    self_on_demand = "self_collision" not in base.model_fields_set
    clearance = None
    if request.avoid_collisions and (obstacles or base.self_collision):
        clearance = base
    conditioned, collision, posterior = condition(clearance)
    hits_itself = any(other not in obstacles for _, other in collision.colliding_pairs)
    if request.avoid_collisions and self_on_demand and hits_itself:
        # it collides with itself: condition again, avoiding that too (the self pairs
        # at clearance.self_d_safe, default min(d_safe, 0.02 m)). Infeasible, e.g. links
        # closer than that at a pinned start: the first plan stays, whose self-collision
        # the reply reports, ok false, and the conditioning's message says why.
        stage = "condition with self-clearance"
        try:
            conditioned, collision, posterior = condition(
                base.model_copy(update={"self_collision": True}), " with self-clearance")
        except Infeasible as exc:
            lap(stage)
            why = (f"{stage} (self_d_safe {base.self_margin():.3g} m) failed, the plan "
                   f"above collides with itself: {exc}")
            message = f"{conditioned.message}; {why}" if conditioned.message else why
            conditioned = conditioned.model_copy(update={"message": message})
    Q, std = conditioned.mean, conditioned.std
    if Q is None or std is None:
        raise InvalidRequest("n_steps must be >= 2", field="params.n_steps")
    validation = None
    if request.validate_in_mujoco:
        validation = validate(ValidateRequest(
            robot=request.robot, scene=request.scene, Q=executed_path(posterior, Q),
            duration=duration), context)
        lap("validation")
    ok = (conditioned.status == "solved" and collision.collision_free
          and (validation is None or validation.success))
    return PlanReply(ok=ok, Q=Q, std=std, conditioning=conditioned, collision=collision,
                     validation=validation, timings_ms=timings)


#: Cartesian step [m] of the collision check between the executed path's waypoints.
SWEPT_RESOLUTION = 0.01


def executed_path(posterior: ProMP, Q: FloatArray | None) -> FloatArray:
    """The joint path MuJoCo executes: the returned waypoints ``Q (n_steps, d)`` [rad]
    when there are at least :data:`LIMIT_STEPS`, else the plan's mean sampled at
    ``LIMIT_STEPS`` phases (of ``posterior``, the conditioned ProMP the waypoints
    sample). The plan is the conditioned ProMP, whose limits hold along
    the whole movement; a spline through a few coarse waypoints overshoots them (5
    waypoints of a 0.5 s plan: 1.64 rad/s over the velocity limit)."""
    if Q is not None and Q.shape[0] >= LIMIT_STEPS:
        return Q
    return posterior.mean_trajectory(np.linspace(0.0, 1.0, LIMIT_STEPS))


OPERATIONS = (
    Operation("plan", "the whole pipeline: fit, constrained conditioning, collision check, "
              "MuJoCo validation", PlanRequest, PlanReply, plan),
)
