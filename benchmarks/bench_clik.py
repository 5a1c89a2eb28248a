"""CLIK on seeded random reachable targets: our pseudoinverses side by side with pink.

Targets are the end-effector positions (and poses) of ``arm7`` at 200 random in-limit
configurations (seed 0); every solver starts from the mid-range configuration and must
reach 1e-6 m (and 1e-6 rad for poses) within the joint limits. Ours use their default
restarts on stall (seeded); pink (pin-pink, QP-based differential IK with its configuration
limits, solver OSQP, dt = 1, position cost 1, orientation cost 0 or 1) runs up to 100 steps
from the same start on the same targets in the same run. Time per solve is the median over
the targets after a warm-up solve.

A second table runs the three pseudoinverses along a task-space line that leaves the
workspace through the stretched-arm singularity and comes back (math.md: behaviour
through a singularity).
"""

from __future__ import annotations

import statistics
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from benchmarks.common import have, print_table
from promplan.geometry.clik import (
    METHODS,
    CLIKOptions,
    CLIKSolver,
    solve_clik,
    solve_clik_trajectory,
)
from promplan.geometry.kinematics import frame_poses
from promplan.geometry.robot import Robot, load_robot

__all__ = ["main"]

TOLERANCE = 1e-6
PINK_MAX_STEPS = 100

Solve = Callable[[np.ndarray], tuple[bool, int]]


def _run(solve: Solve, targets: np.ndarray) -> tuple[int, float, float]:
    """(successes, median seconds per solve, median iterations) over ``targets``."""
    solve(targets[0])
    times, iterations, successes = [], [], 0
    for T in targets:
        t0 = time.perf_counter()
        ok, its = solve(T)
        times.append(time.perf_counter() - t0)
        iterations.append(its)
        successes += int(ok)
    return successes, statistics.median(times), statistics.median(iterations)


def _ours(robot: Robot, method: str, orientation: bool, restarts: int) -> Solve:
    solver = CLIKSolver(robot, options=CLIKOptions(method=method, restarts=restarts,
                                                   position_tolerance=TOLERANCE,
                                                   orientation_tolerance=TOLERANCE))

    def solve(T: np.ndarray) -> tuple[bool, int]:
        p, R = solver.check_targets(T[:3, 3], T[:3, :3] if orientation else None)
        r = solver.solve_unchecked(p, R, robot.q_mid.copy(), robot.q_min, robot.q_max)
        return r.success, r.iterations

    return solve


def _pink(robot: Robot, orientation: bool) -> Solve:
    import pink
    import pinocchio as pin
    from pink.tasks import FrameTask

    frame = robot.end_effector

    def solve(T: np.ndarray) -> tuple[bool, int]:
        configuration = pink.Configuration(robot.model, robot.model.createData(),
                                           robot.q_mid.copy())
        task = FrameTask(frame, position_cost=1.0, orientation_cost=1.0 if orientation else 0.0)
        target = pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
        task.set_target(target)
        for step in range(PINK_MAX_STEPS + 1):
            pose = configuration.get_transform_frame_to_world(frame)
            err_p = np.linalg.norm(pose.translation - target.translation)
            err_o = np.linalg.norm(pin.log3(target.rotation @ pose.rotation.T))
            if err_p <= TOLERANCE and (not orientation or err_o <= TOLERANCE):
                return True, step
            if step == PINK_MAX_STEPS:
                break
            try:
                velocity = pink.solve_ik(configuration, [task], 1.0, solver="osqp")
            except Exception:  # pink raises on limit violations / QP failures: a failure
                return False, step
            configuration.integrate_inplace(velocity, 1.0)
        return False, PINK_MAX_STEPS

    return solve


def through_singularity(robot: Robot, quick: bool) -> None:
    """Track a vertical line that leaves the workspace past the stretched singularity."""
    s = np.linspace(0.0, 1.0, 31 if quick else 61)
    top = float(frame_poses(robot, np.zeros((1, robot.n_dofs)))[0, 2, 3])
    z = 1.0 + (top + 0.06 - 1.0) * np.sin(np.pi * s)  # peaks 6 cm beyond the reach
    P = np.stack([np.full_like(s, 0.05), np.zeros_like(s), z], axis=1)
    q0 = np.asarray(solve_clik(robot, P[0]).q)
    shoulder = frame_poses(robot, np.zeros((1, robot.n_dofs)), "link2")[0, :3, 3]
    reachable = int(np.sum(np.linalg.norm(P - shoulder, axis=1) <= top - shoulder[2]))
    rows: list[list[Any]] = []
    for method in METHODS:
        opts = CLIKOptions(method=method, restarts=0, secondary="none")
        t0 = time.perf_counter()
        res = solve_clik_trajectory(robot, P, q0=q0, options=opts)
        seconds = time.perf_counter() - t0
        rows.append([
            method, f"{int(res.success.sum())}/{len(s)}", float(res.position_error.max()),
            float(np.abs(np.diff(res.Q, axis=0)).max()), float(res.inverse_condition.max()),
            int(res.iterations.sum()), seconds * 1e3,
        ])
    print_table(
        f"CLIK through a singularity: arm7 tracking a vertical line to 6 cm beyond its reach "
        f"and back ({len(s)} waypoints, {reachable} reachable; no restarts)",
        ["method", "waypoints reached", "max error [m]", "max joint step [rad]",
         "max inverse condition", "iterations", "ms total"],
        rows,
    )


def main(quick: bool = False) -> None:
    """Print success rate and median time per solve for each method and for pink."""
    robot = load_robot("arm7")
    n_targets = 40 if quick else 200
    targets = frame_poses(robot, robot.random_configurations(n_targets,
                                                             np.random.default_rng(0)))
    for orientation in (False, True):
        rows: list[list[Any]] = []
        candidates: list[tuple[str, Solve]] = [
            (f"promplan {method}", _ours(robot, method, orientation, restarts=10))
            for method in METHODS
        ]
        candidates.append(("promplan filtered, no restarts",
                           _ours(robot, "filtered", orientation, restarts=0)))
        if have("pink"):
            candidates.append(("pink (OSQP)", _pink(robot, orientation)))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for label, solve in candidates:
                ok, seconds, iters = _run(solve, targets)
                rows.append([label, f"{ok}/{n_targets}", seconds * 1e3, iters])
        task = "position + orientation" if orientation else "position"
        print_table(
            f"CLIK, arm7, {n_targets} random reachable targets ({task}, tol 1e-6), "
            "from mid-range",
            ["solver", "success", "median ms / solve", "median iterations"],
            rows,
        )
    through_singularity(robot, quick)


if __name__ == "__main__":
    main()
