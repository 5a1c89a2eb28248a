"""The demo end to end: a real in-process Zenoh server, real solvers, real MuJoCo."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from promplan.clients.demo.pipeline import run_demo
from promplan.clients.demo.scenario import DemoTask


def test_demo_plans_around_the_obstacle_and_validates(tmp_path: Path) -> None:
    task = DemoTask()
    lines: list[str] = []
    report = run_demo(tmp_path, task=task, iterations=3, n_rollouts=12, workers=1,
                      log=lines.append)
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["final"] == json.loads(json.dumps(report["final"]))
    cond = report["conditioning"]
    # The goal-only plan runs through the sphere; the clearance-constrained one does not.
    assert cond["goal_only"]["status"] == "solved"
    assert not cond["goal_only"]["collision_free"]
    assert cond["with_clearance"]["status"] == "solved"
    assert cond["with_clearance"]["min_distance_m"] >= task.d_safe - 1e-3
    final = report["final"]
    assert final["collision_free"] and final["mujoco_success"], final["mujoco_reasons"]
    assert final["goal_error_m"] < 0.01
    # REPS history: one record per update plus the final mean, KL at epsilon.
    assert len(report["reps"]) == 4
    assert all(abs(h["sample_kl"] - 0.5) < 1e-6 for h in report["reps"][:-1])
    assert np.isfinite([h["mean_cost"] for h in report["reps"]]).all()
    for name in ("distributions.png", "learning_curve.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert any(line.startswith("[7/7]") for line in lines)
