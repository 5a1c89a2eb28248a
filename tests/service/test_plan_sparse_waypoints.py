"""``plan`` with few returned waypoints judges the movement, not the waypoints: a
self-collision between 4 coarse waypoints is found and conditioned away (QA6a: the
crossing arms of bimanual14 at -4.7 mm between them, returned ok)."""

from __future__ import annotations

import numpy as np

from promplan.geometry.clik import solve_clik
from promplan.geometry.collision import CollisionChecker
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Scene
from promplan.service.operations import call
from promplan.service.operations.promp import promp_from_model

Q0 = np.r_[0, -0.6, 0, -1.8, 0, 1.2, 0, 0, -0.6, 0, -1.8, 0, 1.2, 0]


def _crossing_demos(robot: object) -> tuple[list[np.ndarray], np.ndarray]:
    """Demos reaching both hands towards each other (min-jerk from Q0 to IK goals), and
    a goal whose arms cross."""
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, 100)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    demos, goals = [], []
    for _ in range(25):
        targets = np.array([[-0.55, 0.2, 0.95], [-0.55, -0.2, 0.95]])
        ik = solve_clik(robot, targets + 0.08 * rng.standard_normal((2, 3)),  # type: ignore[arg-type]
                        frame=("left_ee", "right_ee"), q0=Q0)
        if not ik.success:
            continue
        bump = 0.05 * rng.standard_normal(14)
        demos.append(Q0 + (ik.q - Q0) * s[:, None] + bump * np.sin(np.pi * t)[:, None])
        goals.append(ik.q)
    goal = solve_clik(robot, np.array([[-0.5, -0.1, 0.82], [-0.5, 0.1, 1.02]]),  # type: ignore[arg-type]
                      frame=("left_ee", "right_ee"), q0=np.mean(goals, axis=0))
    assert goal.success and len(demos) >= 15
    return demos, goal.q


def test_a_self_collision_between_coarse_waypoints_is_avoided() -> None:
    robot = load_robot("bimanual14")
    demos, goal = _crossing_demos(robot)
    reply = call("plan", {"robot": "bimanual14", "demos": demos, "n_basis": 8,
                          "goal": goal, "n_steps": 4})
    assert reply.Q.shape == (4, 14)
    assert "condition with self-clearance" in reply.timings_ms
    assert reply.ok and reply.collision.collision_free
    assert len(reply.collision.in_collision) == 200  # the executed path was checked
    # the plan itself (its mean, densely) keeps its links apart
    mean = promp_from_model(reply.conditioning.promp).mean_trajectory(
        np.linspace(0.0, 1.0, 20001))
    checker = CollisionChecker(robot, Scene(()), self_collision=True)
    assert float(checker.check(mean, witnesses=False).distance.min()) >= 0.02 - 1e-4
