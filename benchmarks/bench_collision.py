"""Collision benchmark: a 100-waypoint arm7 trajectory against 10 primitive obstacles.

Goals (issue 5): yes/no <= 2 ms, all signed distances <= 5 ms; a scene with a
1k-triangle mesh obstacle added is reported; both backends ("coal", "fcl"). Distance
Jacobians with self pairs: every pair (``select="all"``) against only the entries within
``NEAR`` of contact (``select=mask``, what RobotClearance asks for). The
trajectory is collision free (the yes/no query cannot stop early: the worst case), the
checker is built once (as in a planning loop) and its build time is reported apart.

Run: ``cd /work/main && PYTHONPATH=. .venv/bin/python -m benchmarks collision``
"""

from __future__ import annotations

import time
from functools import partial
from typing import Any

import numpy as np

from benchmarks.common import median_time, print_table
from promplan.geometry.collision import (
    CollisionChecker,
    SweptResolution,
    motion_bound_matrix,
)
from promplan.geometry.collision.swept import interior_configurations
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene, pose_from_position_quaternion

__all__ = ["main", "make_workload"]

N_WAYPOINTS = 100
N_OBSTACLES = 10
CLEARANCE = 0.02  # [m] obstacles keep at least this distance to the trajectory
CONSERVATIVE = SweptResolution(contact_tolerance=1e-3)
NEAR = 0.12  # [m] a masked Jacobian entry: d_safe 0.02 + activation 0.1 (RobotClearance)


def _trajectory(robot: Any) -> np.ndarray:
    """A smooth 100-waypoint joint trajectory between two seeded configurations."""
    rng = np.random.default_rng(0)
    lo, hi = robot.q_min * 0.6, robot.q_max * 0.6
    q0, q1 = rng.uniform(lo, hi), rng.uniform(lo, hi)
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, N_WAYPOINTS))
    Q: np.ndarray = q0 + s[:, None] * (q1 - q0)
    return Q


def _candidates(rng: np.random.Generator) -> list[Obstacle]:
    out = []
    for k in range(200):
        p = rng.uniform([-0.9, -0.9, 0.05], [0.9, 0.9, 1.3])
        T = pose_from_position_quaternion(p, rng.normal(size=4))
        out.append([
            Obstacle.sphere(f"sphere{k}", float(rng.uniform(0.04, 0.12)), T),
            Obstacle.box(f"box{k}", rng.uniform(0.03, 0.12, size=3), T),
            Obstacle.capsule(f"capsule{k}", float(rng.uniform(0.02, 0.06)),
                             float(rng.uniform(0.1, 0.4)), T),
            Obstacle.cylinder(f"cylinder{k}", float(rng.uniform(0.02, 0.06)),
                              float(rng.uniform(0.1, 0.4)), T),
        ][k % 4])
    return out


def make_workload() -> tuple[Any, np.ndarray, Scene, Scene]:
    """``(robot, Q (100, 7), scene of 10 primitives, same + a 1040-triangle torus mesh)``.

    Obstacles are seeded random primitives kept only if they stay ``CLEARANCE`` away from
    the trajectory, so several lie close to the arm's path and none touches it.
    """
    import trimesh

    robot = load_robot("arm7")
    Q = _trajectory(robot)
    rng = np.random.default_rng(1)
    kept: list[Obstacle] = []
    for ob in _candidates(rng):
        d = CollisionChecker(robot, Scene((ob,))).check(Q, witnesses=False).distance
        if d is not None and d.min() > CLEARANCE and d.min() < 0.4:
            kept.append(ob)
        if len(kept) == N_OBSTACLES:
            break
    primitives = Scene(tuple(kept))
    torus = trimesh.creation.torus(0.15, 0.04, major_sections=40, minor_sections=13)
    for z in np.linspace(0.2, 1.2, 21):
        mesh = Obstacle.mesh("torus", torus.vertices, torus.faces,
                             pose_from_position_quaternion([0.45, -0.35, z], [0.9, 0.4, 0, 0]))
        d = CollisionChecker(robot, Scene((mesh,))).check(Q, witnesses=False).distance
        if d is not None and d.min() > CLEARANCE:
            break
    return robot, Q, primitives, primitives.with_obstacles(mesh)


def _time_queries(checker: CollisionChecker, Q: np.ndarray, sweep: SweptResolution,
                  repeat: int) -> tuple[float, float, float, float, float]:
    """Median seconds of: yes/no, distances, distances + witnesses, swept yes/no (fixed
    subdivision and conservative advancement)."""
    def yes_no() -> bool:
        return checker.in_collision(Q)

    def distances() -> object:
        return checker.check(Q, witnesses=False)

    def full() -> object:
        return checker.check(Q)

    def swept() -> bool:
        return checker.in_collision(Q, swept_resolution=sweep)

    def advance() -> bool:
        return checker.in_collision(Q, swept_resolution=CONSERVATIVE)

    few = max(3, repeat // 2)
    return (median_time(yes_no, repeat=repeat), median_time(distances, repeat=repeat),
            median_time(full, repeat=repeat), median_time(swept, repeat=few),
            median_time(advance, repeat=few))


def _jacobian_table(robot: Any, Q: np.ndarray, scene: Scene, repeat: int) -> None:
    """Distance Jacobians of the 10-primitive scene with self pairs: all vs masked."""
    rows = []
    for backend in ("coal", "fcl"):
        checker = CollisionChecker(robot, scene, backend=backend, self_collision=True)
        near = np.asarray(checker.check(Q, witnesses=False).distance) <= NEAR
        times = [median_time(partial(checker.distance_jacobians, Q, select=select),
                             repeat=repeat) for select in ("all", near, "closest")]
        rows.append([backend, len(checker.pairs), f"{near.sum()} of {near.size}",
                     *(f"{t * 1e3:.2f}" for t in times)])
    print_table(
        "Distance Jacobians: arm7 + self pairs, 100 waypoints, 10 primitives (ms; distances "
        "of every pair included)",
        ["backend", "pairs", f"masked entries (d <= {NEAR} m)", 'select="all"',
         "select=mask", 'select="closest"'],
        rows,
    )


def main(quick: bool = False) -> None:
    """Print the collision benchmark tables (milliseconds per 100-waypoint trajectory)."""
    repeat = 3 if quick else 7
    robot, Q, primitives, with_mesh = make_workload()
    sweep = SweptResolution(max_cartesian_step=0.01)
    n_interior = len(interior_configurations(Q, sweep, motion_bound_matrix(robot))[0])
    rows = []
    for scene_name, scene in (("10 primitives", primitives), ("+ 1k-tri mesh", with_mesh)):
        for backend in ("coal", "fcl"):
            t0 = time.perf_counter()
            checker = CollisionChecker(robot, scene, backend=backend)
            build = time.perf_counter() - t0
            yes_no, dist, full, swept, advance = _time_queries(checker, Q, sweep, repeat)
            n_pairs = len(checker.pairs)
            rows.append([backend, scene_name, n_pairs, f"{yes_no * 1e3:.2f}",
                         f"{dist * 1e3:.2f}", f"{full * 1e3:.2f}", f"{swept * 1e3:.2f}",
                         f"{advance * 1e3:.2f}", f"{build * 1e3:.1f}"])
    print_table(
        "Collision: arm7, 100 waypoints (ms per trajectory; goals: yes/no <= 2, distances <= 5)",
        ["backend", "scene", "pairs", "yes/no", "signed distances", "+ witnesses & normals",
         f"swept yes/no (1 cm, {n_interior} extra configs)",
         "swept yes/no (conservative advancement, 1 mm)", "build checker"],
        rows,
    )
    _jacobian_table(robot, Q, primitives, repeat)
    coal = CollisionChecker(robot, with_mesh)

    def coal_yes_no() -> bool:
        return coal.in_collision(Q)

    plain = []
    for broadphase in (True, False):
        coal.backend.broadphase = broadphase  # type: ignore[attr-defined]
        plain.append(median_time(coal_yes_no, repeat=repeat))
    print_table("coal yes/no with and without broadphase culling (+ mesh scene, ms)",
                ["AABB-tree broadphase", "plain pair loop"],
                [[f"{plain[0] * 1e3:.2f}", f"{plain[1] * 1e3:.2f}"]])


if __name__ == "__main__":
    main()
