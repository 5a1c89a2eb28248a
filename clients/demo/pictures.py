"""Pictures of the demo: trajectory distributions, the learning curve, a rendered frame."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from promplan.geometry.robot import Robot
from promplan.solvers.promp import ProMP
from promplan.validation import FloatArray

__all__ = ["plot_distributions", "plot_learning_curve", "render_plan"]


def plot_distributions(path: Path, prior: ProMP, final: ProMP, demos: list[FloatArray],
                       phase: FloatArray, duration: float) -> Path:
    """Per joint: the demonstrations, the prior's and the final plan's mean +- 2 std [rad]."""
    t = phase * duration
    d = prior.n_dofs
    fig, axes = plt.subplots(d, 1, figsize=(7, 1.6 * d), sharex=True)
    for name, promp, colour in (("prior", prior, "tab:blue"), ("final", final, "tab:red")):
        mean = promp.mean_trajectory(phase)
        std = promp.std_trajectory(phase)
        for j, ax in enumerate(np.atleast_1d(axes)):
            ax.fill_between(t, mean[:, j] - 2 * std[:, j], mean[:, j] + 2 * std[:, j],
                            color=colour, alpha=0.2, lw=0)
            ax.plot(t, mean[:, j], color=colour, lw=1.5, label=name if j == 0 else None)
    for j, ax in enumerate(np.atleast_1d(axes)):
        for demo in demos:
            ax.plot(np.linspace(0, duration, len(demo)), demo[:, j], color="0.6", lw=0.5)
        ax.set_ylabel(f"q{j + 1} [rad]")
    np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    fig.suptitle("demonstrations (grey), prior ProMP and final plan (mean +- 2 std)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_learning_curve(path: Path, history: list[dict[str, Any]]) -> Path:
    """Cost of the mean and of the rollouts per REPS update."""
    it = [h["iteration"] for h in history]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(it, [h["mean_cost"] for h in history], "o-", label="cost of the mean")
    rollouts = [h for h in history if "rollout_cost_mean" in h]
    ax.plot([h["iteration"] for h in rollouts], [h["rollout_cost_mean"] for h in rollouts],
            "s--", label="mean rollout cost")
    ax.set_xlabel("REPS update")
    ax.set_ylabel("cost")
    ax.set_yscale("log")
    ax.legend()
    ax.set_title("policy search in the latent space")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def render_plan(robot: Robot, scene: dict[str, Any], Q: FloatArray, out: Path) -> list[Path]:
    """Rendered frames of the plan in its scene (headless MuJoCo); [] if no GL backend."""
    from promplan.geometry.scene import Scene
    from promplan.geometry.validation import RenderError, render_frames

    try:
        return list(render_frames(robot, Scene.from_dict(scene), Q, out, n_frames=3,
                                  width=480, height=360, azimuth=150.0, elevation=-20.0,
                                  distance=1.6, lookat=[0.3, 0.0, 0.45], prefix="frame"))
    except RenderError as exc:
        print(f"      (no rendered frame: {exc})")
        return []
