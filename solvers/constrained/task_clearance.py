"""Task via-points the obstacle clearance makes impossible, proven before the SQP.

A task via-point puts frame f at ``p*`` (each coordinate within the tolerance, so
within ``tau = sqrt(3)`` times it [m]) at phase
``x_i``. A collision geometry g on f's own joint keeps, whatever the configuration, its
distance ``e = max(0, d(p_f, g))`` from the frame's point (measured once, in the joint's
frame). Signed distances are 1-Lipschitz in a point, and a set is no farther from an
obstacle O than any of its points (in penetration too: separating g needs a translation
at least as long as its deepest point's depth), so every configuration that meets the
point has

    sd(g(q), O) <= sd(p_f(q), O) + e <= sd(p*, O) + tau + e.

When that bound is below ``d_safe - max(tau, swept_tolerance)`` (what the clearance
accepts on and between its grid phases), no configuration meets both the point and the
clearance of the pair (g, O) (at a phase its grid spans: the clearance holds on and
between its grid phases): the request is infeasible, and the SQP says so at once
(QA6a: a goal inside an obstacle ended ``not_converged`` after 100 iterations).
``sd(p*, O)`` is coal's point distance (exact on primitives and convex meshes); pairs
with a non-convex mesh obstacle are left to the SQP (coal's mesh penetration depth is
per triangle, so no bound on it is proven here). A chance-tightened clearance only asks
for more, so the proof holds for it too.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from promplan.solvers.constrained.result import Conflict

__all__ = ["proven_task_clearance_conflicts"]


def proven_task_clearance_conflicts(nonlinear: Sequence[Any], tolerance: float
                                    ) -> tuple[tuple[Conflict, ...], str]:
    """The conflicts of task via-points with robot clearances among ``nonlinear`` (the
    SQP's nonlinear constraints) that no configuration can meet (module docstring),
    and why, one clause a point; ``((), "")`` when none is proven.

    Each proven point gives two conflicts: the task point (``side="equal"``, ``item``
    its index) and the clearance pair (``side="lower"``, ``item`` the pair's index),
    both at the point's phase, ``weight`` the shortfall [m] below ``d_safe``.
    """
    from promplan.solvers.constrained.robot_clearance import RobotClearance
    from promplan.solvers.constrained.viapoints import TaskViaPointConstraint

    tasks = [nl for nl in nonlinear if isinstance(nl, TaskViaPointConstraint)]
    clearances = [nl for nl in nonlinear if isinstance(nl, RobotClearance)]
    conflicts: list[Conflict] = []
    reasons: list[str] = []
    for task in tasks:
        for clearance in clearances:
            if clearance.checker.robot is not task.robot:
                continue
            accepted = clearance.d_safe - max(tolerance, clearance.swept_tolerance)
            lo, hi = float(np.min(clearance.phase)), float(np.max(clearance.phase))
            for i, point in enumerate(task.points):
                if not lo <= point.phase <= hi:  # (the clearance holds on [lo, hi] only)
                    continue
                # (the SQP meets each coordinate within the tolerance: a ball of sqrt(3))
                found = _closest_pair_bound(clearance, point.frame, point.position,
                                            float(np.sqrt(3.0)) * tolerance)
                if found is None or not found[1] < accepted:
                    continue
                pair, bound = found
                gap = clearance.d_safe - bound
                conflicts += [Conflict(task.name, "equal", i, (point.phase,), gap),
                              Conflict(clearance.name, "lower", pair, (point.phase,), gap)]
                reasons.append(
                    f"point {i} (phase {point.phase:g}) puts its frame where "
                    f"{clearance.pair_name(pair)} is at most {bound:.3g} m apart, below "
                    f"the clearance {clearance.d_safe:g} m")
    return tuple(conflicts), "; ".join(reasons)


def _closest_pair_bound(clearance: Any, frame: str | None, target: Any, tolerance: float
                        ) -> tuple[int, float] | None:
    """``(pair, bound)``: the clearance pair (robot geometry on the frame's joint,
    convex obstacle) with the smallest bound ``sd(p*, O) + tau + e`` on its signed
    distance when the frame is within ``tau`` of ``target``; None without such a pair."""
    import coal

    from promplan.geometry.collision.coal_backend import point_distance

    checker = clearance.checker
    robot, pairs = checker.robot, checker.pairs
    f = robot.model.frames[robot.frame_id(frame or robot.end_effector)]
    geoms = robot.collision_model.geometryObjects
    n_robot = pairs.n_robot_geoms
    obstacles = checker.scene.obstacles
    offset: dict[int, float] = {}  # robot geometry -> e [m]
    best: tuple[int, float] | None = None
    for k in range(pairs.n_obstacle_pairs):
        g, o = int(pairs.first[k]), int(pairs.second[k]) - n_robot
        if bool(pairs.is_self[k]) or geoms[g].parentJoint != f.parentJoint:
            continue
        ob = obstacles[o]
        if ob.shape == "mesh" and not ob.convex:
            continue
        if g not in offset:
            placement = geoms[g].placement  # (in the joint's frame, as the frame's)
            pose = coal.Transform3s(np.array(placement.rotation),
                                    np.array(placement.translation))
            offset[g] = max(0.0, point_distance(np.array(f.placement.translation),
                                                geoms[g].geometry, pose))
        bound = point_distance(target, *_placed(ob)) + tolerance + offset[g]
        if best is None or bound < best[1]:
            best = (k, bound)
    return best


#: coal geometry and pose per obstacle (by identity; the obstacle kept with them).
_PLACED: dict[int, tuple[Any, Any, Any]] = {}


def _placed(obstacle: Any) -> tuple[Any, Any]:
    """coal geometry and pose of an obstacle (immutable: a convex mesh's hull is built
    once, not at every solve; the last 256 obstacles are kept)."""
    import coal

    from promplan.geometry.collision.shapes import coal_geometry

    entry = _PLACED.get(id(obstacle))
    if entry is None or entry[0] is not obstacle:
        if len(_PLACED) >= 256:
            _PLACED.clear()
        entry = (obstacle, coal_geometry(obstacle), coal.Transform3s(
            np.array(obstacle.pose[:3, :3]), np.array(obstacle.pose[:3, 3])))
        _PLACED[id(obstacle)] = entry
    return entry[1], entry[2]
