"""Request deadlines reach the solvers' loops: through ``serve_request`` (no Zenoh), a
long workload with a small ``deadline_ms`` comes back as a ``deadline_exceeded`` error
naming the solver's stage (an EM iteration, an SQP iteration, a collision chunk, a
simulation step) far below the end of the full run, instead of running to completion.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import pytest

from promplan.service.codec import decode, encode
from promplan.service.dispatch import serve_request
from promplan.service.operations import Limits, call, registry

LIMITS = Limits(max_request_bytes=1 << 28)


@pytest.fixture(scope="module", autouse=True)
def _loaded() -> None:
    """Import every capability before the timed requests (the first request would spend
    its budget importing MuJoCo and Pinocchio)."""
    registry()


def _serve(op: str, params: dict[str, Any], deadline_ms: float) -> dict[str, Any]:
    """The reply document of one binary request served in-process."""
    payload = encode({"schema": 1, "id": op, "deadline_ms": deadline_ms, "params": params},
                     "binary")
    reply = serve_request(op, payload, "binary", server_id="s", limits=LIMITS)
    doc = decode(reply.payload, "binary")
    assert reply.ok == ("result" in doc)
    return doc


def _stage(doc: dict[str, Any], prefix: str) -> int:
    """The number in the error message's ``<prefix> <k>`` stage (the code must be
    deadline_exceeded)."""
    assert doc["error"]["code"] == "deadline_exceeded", doc
    m = re.search(rf"deadline passed at {prefix} (\d+)", doc["error"]["message"])
    assert m, doc["error"]["message"]
    return int(m.group(1))


def _demos(n: int = 5, d: int = 2, steps: int = 50) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, steps)
    return [np.stack([np.sin(2 * np.pi * t * (1 + 0.1 * k)) * (1 + 0.2 * rng.standard_normal())
                      + 0.05 * rng.standard_normal(steps) for k in range(d)], axis=1)
            for _ in range(n)]


def test_fit_promp_em_stops_at_an_iteration_within_its_deadline() -> None:
    # tol 0 and 10,000 iterations (the request's limit) of ~0.25 ms: 2 to 3 s in full.
    params = {"demos": _demos(), "n_basis": 10, "method": "em", "max_iter": 10_000, "tol": 0.0}
    doc = _serve("fit_promp", params, deadline_ms=30)
    k = _stage(doc, "EM iteration")
    assert 1 <= k < params["max_iter"] // 20
    assert doc["id"] == "fit_promp"
    # the same request with a budget that fits gives the library's result
    short = {**params, "max_iter": 20}
    doc = _serve("fit_promp", short, deadline_ms=60_000)
    assert doc["result"]["n_iter"] == 20


@pytest.mark.parametrize(("op", "n_latent"), [("fit_reduced_promp", 4),
                                              ("fit_joint_space_promp", 1)])
def test_reduced_fits_stop_at_an_iteration_within_their_deadline(op: str,
                                                                  n_latent: int) -> None:
    params = {"demos": _demos(), "n_latent": n_latent, "n_basis": 10, "max_iter": 100_000,
              "tol": 1e-300}
    doc = _serve(op, params, deadline_ms=30)
    assert 1 <= _stage(doc, "EM iteration") < params["max_iter"] // 20


def _arm_promp() -> dict[str, Any]:
    from promplan.solvers.constrained.scenarios import reaching_demos

    demos = reaching_demos(n_demos=20, n_steps=100)
    reply = call("fit_promp", {"demos": list(demos), "n_basis": 20, "duration": 2.0})
    return reply.promp.model_dump(mode="json")  # type: ignore[attr-defined]


def test_condition_constrained_stops_at_an_sqp_iteration() -> None:
    if "condition_constrained" not in registry():
        pytest.skip("constrained library not installed")
    from promplan.geometry.kinematics import frame_positions
    from promplan.geometry.robot import load_robot
    from promplan.service.operations.promp import ProMPModel, promp_from_model

    promp = _arm_promp()
    prior = promp_from_model(ProMPModel.model_validate(promp))
    centre = frame_positions(load_robot("arm7"), prior.mean_trajectory([0.5]))[0]
    end = prior.mean_trajectory([1.0])[0]
    scene = {"obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.06,
                            "pose": {"position": centre.tolist(), "quaternion": [1, 0, 0, 0]}}]}
    params = {"promp": promp, "robot": "arm7", "robot_limits": True, "alpha": 0.05,
              "via_points": [{"phase": 1.0, "value": (end + 0.05).tolist()}],
              "scene": scene, "clearance": {"d_safe": 0.02, "steps": 100}, "steps": 100}
    # in full: 30 SQP iterations of ~30 ms (the clearance does not settle at alpha 0.05)
    doc = _serve("condition_constrained", params, deadline_ms=40)
    assert 1 <= _stage(doc, "SQP iteration") < 30


def test_check_collision_stops_at_a_chunk_of_waypoints() -> None:
    if "check_collision" not in registry():
        pytest.skip("collision library not installed")
    from promplan.geometry.robot import load_robot

    arm = load_robot("arm7")
    # 400,000 waypoints against 10 spheres: several seconds of signed distances
    n = 400_000
    Q = arm.random_configurations(n, np.random.default_rng(0))
    scene = {"obstacles": [{"name": f"ball{i}", "shape": "sphere", "radius": 0.05,
                            "pose": {"position": [0.4, 0.1 * i - 0.5, 0.5],
                                     "quaternion": [1, 0, 0, 0]}} for i in range(10)]}
    doc = _serve("check_collision", {"robot": "arm7", "Q": Q, "scene": scene},
                    deadline_ms=60)
    assert _stage(doc, "collision check waypoint") < n // 20


def test_validate_stops_at_a_simulation_step() -> None:
    if "validate" not in registry():
        pytest.skip("validation library not installed")
    t = np.linspace(0, 1, 101)[:, None]
    Q = 0.3 * np.sin(np.pi * t) * np.ones(7)
    # 200 s at 1 kHz: 200,000 simulated steps (several seconds with the clearance search)
    doc = _serve("validate", {"robot": "arm7", "Q": Q, "duration": 200.0},
                    deadline_ms=150)
    assert _stage(doc, "simulation step") < 200_000 // 5


def test_plan_passes_the_deadline_into_its_validation_stage() -> None:
    if "plan" not in registry() or "validate" not in registry():
        pytest.skip("plan needs every capability")
    t = np.linspace(0, 1, 20)
    demos = [(np.outer(np.sin(np.pi * t / 2), 0.3 * np.ones(7)) + 0.02 * k) for k in range(4)]
    # fit, conditioning and collision take ~10 ms (40x margin, for a loaded machine); the
    # validation (200,000 simulated steps, the most allowed, and the clearance search)
    # about 2 s: the deadline passes inside the simulation, before half of it
    params = {"robot": "arm7", "demos": demos, "n_basis": 5, "goal": [0.2] * 7,
              "n_steps": 20, "duration": 200.0, "validate_in_mujoco": True}
    doc = _serve("plan", params, deadline_ms=400)
    assert _stage(doc, "simulation step") < 200_000 // 2
    # without validation the same plan fits in its budget
    doc = _serve("plan", {**params, "validate_in_mujoco": False}, deadline_ms=60_000)
    assert "result" in doc and doc["result"]["validation"] is None
