"""``condition_constrained``: the most likely ProMP under via-points, joint limits, walls,
point clearance and chance constraints (math.md, constrained conditioning, the QP).

A request with no solution is answered with the ``infeasible`` error code; its message
names the conflicting constraints (from the solver's Farkas certificate).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator, Mapping
from typing import Any, Literal

import numpy as np
from pydantic import Field

from promplan.deadline import Deadline
from promplan.errors import InvalidInputError
from promplan.service.errors import Infeasible
from promplan.service.operations import Context, Operation
from promplan.service.operations.promp import (
    ObservationModel,
    ProMPModel,
    check_output_size,
    model_from_promp,
    observations_from_models,
)
from promplan.service.operations.promp import promp_from_model as _promp
from promplan.service.schemas import Flag, Integer, Matrix, Model, Real, Vector
from promplan.solvers.constrained import (
    Conflict,
    ConstrainedResult,
    JointLimits,
    PointClearance,
    TaskViaPoint,
    Wall,
    WarmStart,
    condition_constrained,
    phase_grid,
)

__all__ = ["LIMIT_STEPS", "ConstrainedReply", "ConstrainedRequest",
           "constrained_from_request", "solve_request"]


class LimitsModel(Model):
    """Per-DoF bounds (d,): positions [rad], speed and acceleration magnitudes."""

    position_min: Vector | None = None
    position_max: Vector | None = None
    velocity_max: Vector | None = None
    acceleration_max: Vector | None = None


class WallModel(Model):
    """Half-space ``normal . y <= offset`` on the trajectory (all steps)."""

    normal: Vector
    offset: Real
    name: str = "wall"


class PointClearanceModel(Model):
    """Spheres (``centers (K, p)``, ``radii (K,)``) the point ``dofs`` must clear by
    ``d_safe`` (a point ProMP: the DoFs are coordinates)."""

    centers: Matrix
    radii: Vector
    d_safe: Real = Field(default=0.0, ge=0)
    dofs: list[Integer] | None = None


class TaskViaPointModel(Model):
    """A robot frame position [m] at ``phase`` (needs ``robot``)."""

    phase: Real = Field(ge=0, le=1)
    position: Vector
    frame: str | None = None


class RobotClearanceModel(Model):
    """Clearance of every robot link from every obstacle of the request's ``scene``:
    signed distance >= ``d_safe`` [m] (with ``self_collision`` also from the robot's
    other non-adjacent links, >= ``self_d_safe``) on ``linspace(0, 1, steps)`` (choose
    it denser than the execution
    steps), by sequential QPs on the linearised distances (pairs closer than ``d_safe +
    activation`` [m] enter each QP); ``backend`` "coal" or "fcl".

    The robot's own link pairs keep ``self_d_safe`` [m] apart, a margin of its own
    (default: the smaller of ``d_safe`` and ``SELF_D_SAFE`` = 0.02 m): the robot's
    geometry is exact, a margin for uncertain obstacles need not carry over, and some
    link pairs cannot be far apart at all (arm7's link5 and link7: never more than
    0.030 m, so a self margin above that is infeasible at every configuration)."""

    d_safe: Real = Field(default=0.02, ge=0)
    steps: Integer = Field(default=200, ge=2, le=10_000)
    activation: Real = Field(default=0.1, gt=0)
    backend: Literal["coal", "fcl"] = "coal"
    self_collision: Flag = False
    self_d_safe: Real | None = Field(default=None, ge=0)

    def self_margin(self) -> float:
        """The self pairs' clearance [m]: ``self_d_safe``, else ``min(d_safe, SELF_D_SAFE)``."""
        if self.self_d_safe is not None:
            return float(self.self_d_safe)
        return min(float(self.d_safe), SELF_D_SAFE)


SELF_D_SAFE = 0.02
"""Default largest self-clearance [m] of :class:`RobotClearanceModel` (its default
``d_safe``, which the shipped robots' link pairs can all keep)."""


class ConstrainedRequest(Model):
    """Prior ``promp`` plus constraints; ``robot`` (a shipped name) for task via-points and
    ``robot_limits``; ``alpha`` the chance level; ``steps`` the limit phase grid, refined
    until the joint limits hold along the whole movement (at the ``n_steps`` returned
    waypoints and between them, to ``LIMIT_TOLERANCE`` of the bound: the library's
    ``condition_constrained(limits_along=True)``; ``residuals["limit_excess"]`` the
    largest relative excess) unless ``limits_along`` is false (then on the grid only:
    walls always are)."""

    promp: ProMPModel
    via_points: list[ObservationModel] = Field(default_factory=list, max_length=10_000)
    task_via_points: list[TaskViaPointModel] = Field(default_factory=list, max_length=1_000)
    robot: str | None = None
    robot_limits: Flag = False
    limits: LimitsModel | None = None
    walls: list[WallModel] = Field(default_factory=list, max_length=1_000)
    point_clearance: PointClearanceModel | None = None
    scene: dict[str, Any] | None = None
    clearance: RobotClearanceModel | None = None
    alpha: Real | None = Field(default=None, gt=0, lt=0.5)
    steps: Integer = Field(default=100, ge=2, le=10_000)
    covariance: Literal["keep", "scale"] = "keep"
    n_steps: Integer = Field(default=0, ge=0, le=100_000)
    limits_along: Flag = True


class ConflictModel(Model):
    """One constraint of an infeasibility certificate (``pair``: the link/obstacle or
    link/link pair of a robot clearance row)."""

    name: str
    side: str
    item: Integer
    phases: list[float]
    weight: Real
    pair: str | None = None


class ConstrainedReply(Model):
    """``status`` ("solved", "not_converged", "solver_failed"), the ProMP, residuals
    (``min_clearance`` null without clearance) and optional mean/std ``(n_steps, d)``."""

    status: str
    promp: ProMPModel
    iterations: Integer
    objective: Real | None
    message: str
    cov_scale: Real
    residuals: dict[str, float | None]
    conflicts: list[ConflictModel]
    mean: Matrix | None = None
    std: Matrix | None = None


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _renamed(exc: InvalidInputError, prefix: str, path: str) -> InvalidInputError:
    """``exc`` naming ``path`` (+ what followed ``prefix`` in its argument): the
    library's argument names (``clearance.centers``, ``task_via_point.position``) are
    no paths of the request."""
    rest = exc.argument.removeprefix(prefix).lstrip(".") if exc.argument.startswith(
        prefix) else exc.argument
    return InvalidInputError(f"{path}.{rest}" if rest else path, exc.expected, exc.got)


def check_robot_dofs(n_dofs: int, robot: Any, field: str, what: str = "the ProMP") -> None:
    """``n_dofs`` must be the robot's joint count; else :class:`InvalidRequest` naming
    ``field`` (the limits, clearance and task points are the robot's)."""
    if n_dofs != robot.n_dofs:
        from promplan.service.errors import InvalidRequest

        raise InvalidRequest(f"{what} has {n_dofs} DoFs, the robot {robot.name!r} "
                             f"{robot.n_dofs} joints: its limits, clearance and task points "
                             f"need one DoF per joint", field=field)


def task_via_points_from_models(models: list[TaskViaPointModel], robot: Any,
                                field: str = "task_via_points") -> list[TaskViaPoint]:
    """The library task via-points of a request's list; errors name ``field[i].<name>``
    (a frame the robot does not have included, listing the valid ones)."""
    out = []
    for i, t in enumerate(models):
        try:
            point = TaskViaPoint(t.phase, t.position, t.frame)
        except InvalidInputError as exc:
            raise _renamed(exc, "task_via_point", f"{field}[{i}]") from exc
        if t.frame is not None and robot is not None:
            try:
                robot.frame_id(t.frame)
            except InvalidInputError as exc:
                raise _renamed(exc, "frame", f"{field}[{i}].frame") from exc
        out.append(point)
    return out


def constrained_from_request(request: ConstrainedRequest, robot: Any = None,
                             deadline: Deadline | None = None,
                             warm_start: WarmStart | None = None,
                             limit_phases: Any = None) -> ConstrainedResult:
    """Run ``condition_constrained`` for a request (``robot``: a loaded Robot or None;
    ``deadline``: checked in the solver's iterations, see ``condition_constrained``;
    ``warm_start``: of an earlier result with the same limits, steps and via-points;
    ``limit_phases`` (n,): the (first, with ``limits_along``) limit and wall grid
    instead of ``request.steps``; ``result.grid`` is the one solved on)."""
    return _conditioned(request, robot, deadline, warm_start, limit_phases)[0]


def request_limits(request: ConstrainedRequest, robot: Any) -> JointLimits | None:
    """The request's joint limits: ``limits`` if given, else the robot's with
    ``robot_limits`` (None: no limits)."""
    if request.limits is not None:
        lm = request.limits
        return JointLimits(lm.position_min, lm.position_max, lm.velocity_max,
                           lm.acceleration_max)
    if request.robot_limits:
        if robot is None:
            from promplan.service.errors import InvalidRequest

            raise InvalidRequest("robot_limits needs a robot", field="params.robot")
        return JointLimits.from_robot(robot)
    return None


def _pair_labels(clearance: list[Any]) -> Callable[[Conflict], str | None]:
    """The pair (``"link5/link7"``, ``"link3/ball"``) of a robot clearance conflict."""
    named = {nl.name: nl for nl in clearance if hasattr(nl, "pair_name")}

    def label(conflict: Conflict) -> str | None:
        nl = named.get(conflict.name)
        if nl is None or not 0 <= conflict.item < len(nl.pair_names):
            return None
        return str(nl.pair_name(conflict.item))

    return label


def _conditioned(request: ConstrainedRequest, robot: Any, deadline: Deadline | None,
                 warm_start: WarmStart | None, limit_phases: Any
                 ) -> tuple[ConstrainedResult, Callable[[Conflict], str | None]]:
    """:func:`constrained_from_request` and the pair labels of its conflicts."""
    prior = _promp(request.promp)
    if robot is not None and (request.robot_limits or request.clearance is not None
                              or request.task_via_points):
        check_robot_dofs(prior.n_dofs, robot, "params.promp.n_dofs")
    limits = request_limits(request, robot)
    clearance: list[Any] = []
    if request.point_clearance is not None:
        pc = request.point_clearance
        try:
            clearance.append(PointClearance(prior, pc.centers, pc.radii,
                                            phase_grid(request.steps), pc.d_safe, dofs=pc.dofs))
        except InvalidInputError as exc:
            raise _renamed(exc, "clearance", "point_clearance") from exc
    if request.clearance is not None:
        from promplan.geometry.scene import Scene
        from promplan.service.errors import InvalidRequest
        from promplan.service.operations.world import scene_from_params
        from promplan.solvers.constrained.robot_clearance import RobotClearance

        rc = request.clearance
        if robot is None:
            raise InvalidRequest("clearance needs a robot", field="params.robot")
        if request.scene is None and not rc.self_collision:
            raise InvalidRequest("clearance needs a scene (or self_collision)",
                                 field="params.scene")
        scene = scene_from_params(request.scene)
        grid = phase_grid(rc.steps)
        self_d = rc.self_margin()
        with _clearance_fields(True):
            if not rc.self_collision or self_d == rc.d_safe:  # one constraint, one margin
                clearance.append(RobotClearance(prior, robot, scene, grid, rc.d_safe,
                                                activation=rc.activation,
                                                backend=rc.backend,
                                                self_collision=rc.self_collision))
            else:  # the obstacles at d_safe, the robot's own pairs at their margin
                if scene.obstacles:
                    clearance.append(RobotClearance(prior, robot, scene, grid, rc.d_safe,
                                                    activation=rc.activation,
                                                    backend=rc.backend))
                own = RobotClearance(prior, robot, Scene(()), grid, self_d,
                                     activation=rc.activation, backend=rc.backend,
                                     self_collision=True)
                own.name = "self_clearance"
                clearance.append(own)
    via: list[Any] = observations_from_models(request.via_points, "via_points")
    via += task_via_points_from_models(request.task_via_points, robot)
    # (a backend refuses a shape at its first check, inside the conditioning)
    with _clearance_fields(request.clearance is not None):
        result = condition_constrained(
            prior, via_points=via, limits=limits,
            walls=[Wall(w.normal, w.offset, w.name) for w in request.walls],
            clearance=clearance, alpha=request.alpha,
            steps=request.steps if limit_phases is None else limit_phases, robot=robot,
            covariance=request.covariance, deadline=deadline, warm_start=warm_start,
            limits_along=request.limits_along,
            limit_check_phases=np.linspace(0.0, 1.0, max(request.n_steps, 2)))
    return result, _pair_labels(clearance)


#: Library arguments of the robot clearance that are fields of the request's
#: ``clearance`` (``steps`` is left alone: the request's own ``steps`` shares the name).
_CLEARANCE_ARGUMENTS = frozenset({"backend", "activation", "d_safe", "self_collision",
                                  "self_d_safe"})


@contextlib.contextmanager
def _clearance_fields(active: bool) -> Iterator[None]:
    """With ``active``, re-raise a library ``InvalidInputError`` naming a clearance option
    as ``clearance.<argument>`` (QA6a: fcl refusing a half-space named
    ``params.backend``, which is no request field)."""
    try:
        yield
    except InvalidInputError as exc:
        if not active or exc.argument.split(".")[0] not in _CLEARANCE_ARGUMENTS:
            raise
        raise _renamed(exc, "", "clearance") from exc


def reply_from_result(result: ConstrainedResult, n_steps: int,
                      conflict_names: Mapping[str, str] | None = None,
                      pair_labels: Callable[[Conflict], str | None] | None = None
                      ) -> ConstrainedReply:
    """The wire reply of a constrained result; ``infeasible`` raises :class:`Infeasible`.

    ``conflict_names`` renames conflicts (``{"via_point[2]": "goal"}``: ``plan`` adds
    its ``start`` and ``goal`` to the via-points, and names them as its request does);
    ``pair_labels`` gives a clearance conflict's pair (in the message too).
    """
    names_map = conflict_names or {}
    pairs = [pair_labels(c) if pair_labels is not None else None for c in result.conflicts]
    renamed = [c._replace(name=names_map.get(c.name, c.name)) for c in result.conflicts]
    conflicts = [ConflictModel(name=c.name, side=c.side, item=int(c.item),
                               phases=[float(p) for p in c.phases], weight=float(c.weight),
                               pair=pair)
                 for c, pair in zip(renamed, pairs, strict=True)]
    if result.status == "infeasible":
        names = "; ".join(str(c) + (f" [{pair}]" if pair else "")
                          for c, pair in zip(renamed, pairs, strict=True)) or "unknown"
        raise Infeasible(f"the constraints cannot hold together; conflicting: {names}. "
                         f"{result.message}".strip())
    mean = std = None
    if n_steps:
        phase = np.linspace(0.0, 1.0, n_steps)
        mean = result.promp.mean_trajectory(phase)
        std = result.promp.std_trajectory(phase)
    residuals = {k: _finite(float(v)) for k, v in result.residuals._asdict().items()}
    if result.limit_excess is not None:  # (checked along the movement: limits_along)
        residuals["limit_excess"] = float(result.limit_excess)
    return ConstrainedReply(
        status=result.status, promp=model_from_promp(result.promp),
        iterations=int(result.iterations), objective=_finite(float(result.objective)),
        message=result.message, cov_scale=float(result.cov_scale), residuals=residuals,
        conflicts=conflicts, mean=mean, std=std)


def solve_request(request: ConstrainedRequest, context: Context,
                  warm_start: WarmStart | None = None,
                  conflict_names: Mapping[str, str] | None = None,
                  limit_phases: Any = None
                  ) -> tuple[ConstrainedReply, ConstrainedResult]:
    """The reply and the library result of a request (``warm_start``: of an earlier
    result with the same limits, steps and via-points; ``conflict_names``: see
    :func:`reply_from_result`; ``limit_phases``: see :func:`constrained_from_request`);
    ``infeasible`` raises :class:`Infeasible`."""
    check_output_size("n_steps", request.n_steps * request.promp.n_dofs)
    robot = None
    if request.robot is not None:
        from promplan.service.operations.world import robot_by_name

        robot = robot_by_name(request.robot)
    context.check_deadline("condition_constrained")
    result, labels = _conditioned(request, robot, context.solver_deadline, warm_start,
                                  limit_phases)
    return reply_from_result(result, request.n_steps, conflict_names, labels), result


LIMIT_STEPS = 200
"""Phases of ``plan``'s first limit grid (refined where the check between them finds an
excess: ``condition_constrained(limits_along=True)``)."""


def constrained(request: ConstrainedRequest, context: Context) -> ConstrainedReply:
    """Constrained (chance-constrained, obstacle-aware) conditioning; with
    ``limits_along`` the joint limits hold along the whole movement (the library's
    ``condition_constrained(limits_along=True)``, ``steps`` the first grid)."""
    return solve_request(request, context)[0]


OPERATIONS = (
    Operation("condition_constrained",
              "ProMP conditioning under via-points, limits, walls, clearance, chance "
              "constraints", ConstrainedRequest, ConstrainedReply, constrained),
)
