"""MuJoCo validation of a 2 s plan at 1 kHz on the shipped 7-DoF arm (issue 6's goal: < 100 ms).

Workload: ``arm7``, a minimum-jerk motion through 101 waypoints over 2 s, simulated at
``sim_dt = 1 ms`` (2000 steps) among a sphere, a box, a cylinder and a floor half-space
(28 link-obstacle pairs), with every check on: tracking error, contacts, planned and
executed position / velocity limits, torque limits, and near-miss clearance from
the exact per-pair minimum of ``mj_geomDistance`` over all 2001 samples. Rows switch the
clearance off, change the controller, add a plan that runs into an obstacle (contacts
recorded every step), and time the parts (the clearance's branch and bound against
calling ``mj_geomDistance`` for every pair at every sample). Wall and CPU time are both
given: on a shared, loaded machine the CPU time is the better estimate of a quiet run.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from benchmarks.common import median_time, print_table
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene
from promplan.geometry.validation import (
    build_simulation_model,
    resample_reference,
    simulate_tracking,
    validate_trajectory,
    waypoint_times,
)
from promplan.geometry.validation.clearance import compute_pair_minima

GOAL_MS = 100.0


def _pose(p: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def workload() -> tuple[Any, np.ndarray, Scene, Scene]:
    """(robot, Q (101, 7) [rad], scene beside the path, scene with an obstacle on it)."""
    robot = load_robot("arm7")
    s = np.linspace(0.0, 1.0, 101)[:, None]
    qa = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.2, 0.0])
    qb = np.array([1.0, -0.3, 0.5, -1.0, 0.5, 0.6, 1.0])
    Q = qa + (qb - qa) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    beside = Scene((
        Obstacle.sphere("ball", 0.1, _pose([0.5, -0.4, 0.9])),
        Obstacle.box("crate", [0.15, 0.15, 0.1], _pose([0.6, 0.5, 0.3])),
        Obstacle.cylinder("post", 0.05, 1.0, _pose([-0.5, 0.3, 0.5])),
        Obstacle.halfspace("floor"),
    ))
    on_path = beside.with_obstacles(Obstacle.sphere("blocker", 0.08,
                                                    _pose([-0.333, -0.268, 1.01])))
    return robot, Q, beside, on_path


def _cpu_time(fn: Callable[[], Any], repeat: int) -> float:
    """Median CPU time of ``fn()`` [s] (``time.process_time``): robust to a loaded machine."""
    fn()
    samples = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        samples.append(time.process_time() - t0)
    return statistics.median(samples)


def _brute_force_minima(sim: Any, trace: Any, cap: float) -> np.ndarray:
    """``mj_geomDistance`` of every pair at every sample (what the bound avoids)."""
    m = sim.model
    d = mujoco.MjData(m)
    pairs = [(int(a), int(b)) for a, b in sim.distance_pairs]
    best = np.full(len(pairs), cap)
    mujoco.mj_kinematics(m, d)  # the static obstacles' poses
    geoms = sim.monitored_geoms
    for k in range(len(trace.t)):
        d.geom_xpos[geoms] = trace.geom_xpos[k]
        d.geom_xmat[geoms] = trace.geom_xmat[k]
        row = [mujoco.mj_geomDistance(m, d, a, b, cap, None) for a, b in pairs]
        np.minimum(best, row, out=best)
    return best


def main(quick: bool = False) -> None:
    """Print the validation timing table (median of >= 7 runs after a warm-up)."""
    repeat = 3 if quick else 7
    robot, Q, beside, on_path = workload()
    cases: list[tuple[str, Any, dict[str, Any]]] = [
        ("computed torque, all checks (exact clearance of every pair)", beside, {}),
        ("computed torque, all checks but the clearance (distances=False)", beside,
         {"distances": False}),
        ("position servos, all checks", beside, {"controller": "position"}),
        ("computed torque, all checks, obstacle on the path (contacts)", on_path, {}),
    ]
    rows = []
    for label, scene, options in cases:
        def run(scene: Any = scene, options: dict[str, Any] = options) -> Any:
            return validate_trajectory(robot, scene, Q, 2.0, keep_trace=False, **options)

        report = run()
        wall = median_time(run, repeat=repeat)
        cpu = _cpu_time(run, repeat)
        rows.append([label, report.n_steps, len(report.clearances), len(report.contacts),
                     f"{1e3 * wall:.1f}", f"{1e3 * cpu:.1f}",
                     "yes" if 1e3 * wall < GOAL_MS else "no"])
    sim = build_simulation_model(robot, beside)
    ref = resample_reference(waypoint_times(len(Q), 2.0), Q, sim.sim_dt)
    trace = simulate_tracking(sim, ref)
    minima = compute_pair_minima(sim.model, sim.distance_pairs, sim.monitored_geoms,
                                 trace.geom_xpos, trace.geom_xmat, 1.0)
    assert np.allclose(minima.distance, _brute_force_minima(sim, trace, 1.0), atol=1e-5)
    parts = [
        ("(part) compiling robot + scene with MjSpec",
         lambda: build_simulation_model(robot, beside)),
        ("(part) simulating 2000 steps with contacts and geom poses",
         lambda: simulate_tracking(sim, ref)),
        (f"(part) clearance by branch and bound ({minima.evaluations} distance calls)",
         lambda: compute_pair_minima(sim.model, sim.distance_pairs, sim.monitored_geoms,
                                     trace.geom_xpos, trace.geom_xmat, 1.0)),
        (f"(part) clearance by brute force ({len(trace.t) * len(sim.distance_pairs)} calls)",
         lambda: _brute_force_minima(sim, trace, 1.0)),
    ]
    for label, fn in parts:
        rows.append([label, "-", "-", "-", f"{1e3 * median_time(fn, repeat=repeat):.2f}",
                     f"{1e3 * _cpu_time(fn, repeat):.2f}", "-"])
    print_table(
        "MuJoCo validation of a 2 s plan at 1 kHz (arm7, 4 obstacles, 28 link-obstacle pairs)",
        ["case", "steps", "pairs", "contact pairs", "wall median [ms]", "CPU median [ms]",
         f"wall < {GOAL_MS:.0f} ms"],
        rows,
    )


if __name__ == "__main__":
    main()
