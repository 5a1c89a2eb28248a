"""``check_collision``: collision and signed distance of a joint trajectory in a scene."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field

from promplan.geometry.collision import check_trajectory
from promplan.service.operations import Context, Operation
from promplan.service.operations.world import robot_by_name, scene_from_params, trajectory_for
from promplan.service.schemas import Flag, Integer, Matrix, Model, Real, Vector

__all__ = ["CollisionReply", "CollisionRequest", "check_collision"]


class CollisionRequest(Model):
    """Trajectory ``Q (N, n_dofs)`` [rad] of ``robot`` among ``scene``'s obstacles (scene
    JSON format, inline meshes); ``swept_resolution`` [m] also checks between waypoints."""

    robot: str = "arm7"
    scene: dict[str, Any] | None = None
    Q: Matrix
    backend: Literal["coal", "fcl"] = "coal"
    distances: Flag = True
    swept_resolution: Real | None = Field(default=None, gt=0)
    self_collision: Flag = False


class CollisionReply(Model):
    """Per-waypoint flags; ``min_distance (N,)`` [m] and the closest pair per waypoint
    (with ``distances``); ``pair_names`` (robot geometry, obstacle) per checked pair."""

    collision_free: Flag
    in_collision: list[bool]
    first_collision: Integer | None
    pair_names: list[tuple[str, str]]
    colliding_pairs: list[tuple[str, str]]
    min_distance: Vector | None = None
    closest_pair: list[int] | None = None
    swept_collision: list[bool] | None = None


def check_collision(request: CollisionRequest, context: Context) -> CollisionReply:
    """Check the trajectory (coal by default, exact signed distances)."""
    robot = robot_by_name(request.robot)
    scene = scene_from_params(request.scene)
    Q = trajectory_for(robot, request.Q)
    context.check_deadline("check_collision")
    report = check_trajectory(robot, scene, Q, backend=request.backend,
                              distances=request.distances, witnesses=False,
                              swept_resolution=request.swept_resolution,
                              self_collision=request.self_collision,
                              deadline=context.solver_deadline)
    names = [tuple(p) for p in report.pair_names]
    hits = np.flatnonzero(report.in_collision)
    colliding = np.flatnonzero(np.any(report.pair_collision, axis=0))
    has_d = request.distances and report.distance is not None and report.distance.shape[1]
    return CollisionReply(
        collision_free=bool(report.collision_free),
        in_collision=[bool(b) for b in report.in_collision],
        first_collision=int(hits[0]) if hits.size else None,
        pair_names=names,  # type: ignore[arg-type]
        colliding_pairs=[names[i] for i in colliding],  # type: ignore[misc]
        min_distance=report.min_distance if has_d else None,
        closest_pair=[int(i) for i in report.closest_pair] if has_d else None,
        swept_collision=None if report.swept is None
        else [bool(b) for b in report.swept.collision],
    )


OPERATIONS = (
    Operation("check_collision",
              "collision flags and signed distances of a joint trajectory in a scene",
              CollisionRequest, CollisionReply, check_collision),
)
