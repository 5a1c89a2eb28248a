"""One valid example request per operation (tests check every registered op has one)."""

from __future__ import annotations

from typing import Any

import numpy as np


def _promp_model() -> dict[str, Any]:
    from promplan.service.operations import call

    t = np.linspace(0, 1, 30)
    demos = [np.stack([np.sin(2 * t + 0.1 * k), np.cos(t) + 0.05 * k], axis=1)
             for k in range(5)]
    return call("fit_promp", {"demos": demos, "n_basis": 6}).promp.model_dump(mode="json")


def _contextual_model() -> dict[str, Any]:
    from promplan.service.operations import call

    reply = call("fit_contextual_promp", {"demos": _demos(),
                                          "contexts": [0.1 * k for k in range(6)],
                                          "n_basis": 5})
    return reply.model.model_dump(mode="json")  # type: ignore[attr-defined]


def _demos() -> list[list[list[float]]]:
    t = np.linspace(0, 1, 30)
    return [np.stack([np.sin(2 * t + 0.1 * k), np.sin(2 * t + 0.1 * k) + 0.01 * t * k], 1
                     ).tolist() for k in range(6)]


def examples() -> dict[str, dict[str, Any]]:
    promp = _promp_model()
    t = np.linspace(0, 1, 30)
    return {
        "info": {},
        "condition_gaussian": {"mean": [0.0, 0.0], "cov": [[1.0, 0.2], [0.2, 1.0]],
                               "H": [[1.0, 0.0]], "y": [1.0]},
        "fit_promp": {"demos": [np.stack([np.sin(t + k), np.cos(t)], 1).tolist()
                                for k in range(4)], "n_basis": 5},
        "condition_promp": {"promp": promp, "observations": [
            {"phase": 1.0, "value": [0.3, 0.2]}], "n_steps": 10},
        "promp_trajectory": {"promp": promp, "n_steps": 20, "n_samples": 2},
        "fit_contextual_promp": {"demos": _demos(), "contexts": [0.1 * k for k in range(6)],
                                 "n_basis": 5},
        "condition_contextual_promp": {"model": _contextual_model(), "context": [0.25],
                                       "observations": [{"phase": 1.0, "value": [0.3, 0.2]}],
                                       "n_steps": 10},
        "fit_reduced_promp": {"demos": _demos(), "n_latent": 3, "n_basis": 5,
                              "max_iter": 20},
        "fit_joint_space_promp": {"demos": _demos(), "n_latent": 1, "n_basis": 5,
                                  "max_iter": 20},
        "reps": {"returns": np.linspace(-1, 1, 20).tolist(), "epsilon": 0.5},
        "contextual_reps": {"returns": np.sin(np.arange(20.0)).tolist(),
                            "contexts": np.cos(np.arange(40.0)).reshape(20, 2).tolist(),
                            "epsilon": 0.5},
        "dual_reps": {"returns": np.linspace(-1, 1, 20).tolist(), "epsilon": 0.5,
                      "log_ratio_bad": np.cos(np.arange(20.0)).tolist(), "xi": 0.1},
        "pi2": {"costs": np.linspace(0, 1, 10).tolist(), "h": 5.0},
        "condition_constrained": {"promp": promp, "via_points": [
            {"phase": 1.0, "value": [0.3, 0.2]}], "limits": {"position_min": [-2.0, -2.0],
                                                            "position_max": [2.0, 2.0]},
            "steps": 20, "n_steps": 10},
        "plan": {"robot": "arm7", "demos": [
            (np.outer(np.sin(np.pi * t / 2), 0.3 * np.ones(7)) + 0.02 * k).tolist()
            for k in range(4)], "n_basis": 5, "goal": [0.2] * 7, "n_steps": 20,
            "scene": SCENE},
        "check_collision": {"robot": "arm7", "Q": np.zeros((5, 7)).tolist(), "scene": SCENE},
        "validate": {"robot": "arm7", "Q": np.zeros((10, 7)).tolist(), "duration": 0.2,
                     "scene": SCENE},
    }


SCENE = {"obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.1,
                        "pose": {"position": [0.4, 0.0, 0.5], "quaternion": [1, 0, 0, 0]}}]}
