"""Errors found inside nested wire models name the request's field path (the library
argument under the field it came in), over the wire-level serving path."""

from __future__ import annotations

import copy
from typing import Any

import promplan_op_examples
import pytest

from promplan.service.codec import decode, encode
from promplan.service.dispatch import serve_request


def _error(op: str, params: dict[str, Any]) -> dict[str, Any]:
    reply = serve_request(op, encode({"schema": 1, "id": "f", "params": params}, "json"),
                          "json")
    doc = decode(reply.payload, "json")
    assert not reply.ok and doc["id"] == "f", doc
    return dict(doc["error"])


@pytest.fixture(scope="module")
def examples() -> dict[str, dict[str, Any]]:
    return promplan_op_examples.examples()


def test_a_bad_prior_names_params_promp(examples: dict[str, dict[str, Any]]) -> None:
    params = copy.deepcopy(examples["condition_promp"])
    params["promp"]["cov"][0][1] += 1.0  # not symmetric
    error = _error("condition_promp", params)
    assert error["code"] == "invalid_request" and error["field"] == "params.promp.cov"
    params = copy.deepcopy(examples["condition_promp"])
    params["promp"]["noise_cov"] = [[1.0]]  # (d, d) expected
    assert _error("condition_promp", params)["field"] == "params.promp.noise_cov"


def test_a_bad_contextual_model_names_params_model(
        examples: dict[str, dict[str, Any]]) -> None:
    params = copy.deepcopy(examples["condition_contextual_promp"])
    params["model"]["context_cov"] = [[1.0, 0.0], [0.0, 1.0]]  # c = 1 in context_mean
    error = _error("condition_contextual_promp", params)
    assert error["field"] == "params.model.context_cov", error
    params = copy.deepcopy(examples["condition_contextual_promp"])
    params["model"]["promp"]["cov"][0][1] += 1.0
    assert _error("condition_contextual_promp", params)["field"] == (
        "params.model.promp.cov")


def test_a_plan_goal_of_the_wrong_size_names_params_goal(
        examples: dict[str, dict[str, Any]]) -> None:
    params = {**examples["plan"]}
    n_dofs = len(params.get("goal") or params.get("start") or [0.0] * 7)
    for name in ("goal", "start"):
        error = _error("plan", {**params, name: [0.1] * (n_dofs - 1)})
        assert error["code"] == "invalid_request" and error["field"] == f"params.{name}"


@pytest.mark.parametrize(("cov", "expected"), [
    ([[1.0, 3.0], [3.0, 1.0]], "positive semi-definite"),
    ([[1.0, 0.5], [0.0, 1.0]], "symmetric"),
    ([[-4.0, 0.0], [0.0, 1.0]], "negative variance"),
])
def test_a_covariance_that_is_not_one_is_refused(cov: list[list[float]],
                                                 expected: str) -> None:
    params = {"mean": [0.0, 0.0], "cov": cov, "H": [[1.0, 0.0]], "y": [0.5]}
    error = _error("condition_gaussian", params)
    assert error["code"] == "invalid_request" and error["field"] == "params.cov"
    assert expected in error["message"]
    error = _error("condition_gaussian", {**params, "cov": [[1.0, 0.0], [0.0, 1.0]],
                                          "noise_cov": [[-1.0]]})
    assert error["field"] == "params.noise_cov"


def test_an_indefinite_prior_is_refused(examples: dict[str, dict[str, Any]]) -> None:
    import numpy as np

    params = copy.deepcopy(examples["condition_promp"])
    cov = np.asarray(params["promp"]["cov"])
    vals, vecs = np.linalg.eigh(cov)
    vals[0] = -0.5 * vals[-1]  # symmetric, non-negative diagonal, indefinite
    bad = vecs @ np.diag(vals) @ vecs.T
    bad = 0.5 * (bad + bad.T)
    if np.diag(bad).min() < 0:
        bad += np.diag(np.full(len(bad), -np.diag(bad).min()))  # still indefinite
    params["promp"]["cov"] = bad.tolist()
    assert np.linalg.eigvalsh(bad)[0] < 0
    error = _error("condition_promp", params)
    assert error["field"] == "params.promp.cov" and "semi-definite" in error["message"]


def test_singular_posteriors_from_the_service_are_accepted_back(
        examples: dict[str, dict[str, Any]]) -> None:
    """Exact conditioning leaves covariances singular up to round-off (eigenvalues of
    -1e-18, diagonals of -1e-16): fed back into the service they are valid priors."""
    import numpy as np

    from promplan.service.operations import call

    post = call("plan", examples["plan"]).conditioning.promp  # type: ignore[attr-defined]
    assert np.trace(post.cov) < 1e-3  # (the goal and limits removed most of the variance)
    again = call("condition_promp", {"promp": post, "observations": [
        {"phase": 0.5, "value": list(post.mean[:0]) or [0.1] * 7}]})
    assert np.all(np.isfinite(again.promp.cov))  # type: ignore[attr-defined]
    obs = [{"phase": float(p), "value": [0.1, 0.2]} for p in np.linspace(0, 1, 6)]
    six = call("condition_promp", {"promp": examples["condition_promp"]["promp"],
                                   "observations": obs}).promp  # type: ignore[attr-defined]
    for op, extra in (("condition_promp", {"observations": [
            {"phase": 0.5, "value": [0.1, 0.2]}]}), ("promp_trajectory", {"n_steps": 10})):
        reply = serve_request(op, encode({"schema": 1, "params": {"promp": six, **extra}},
                                         "binary"), "binary")
        assert reply.ok, decode(reply.payload, "binary")


def test_more_nested_field_paths(examples: dict[str, dict[str, Any]]) -> None:
    plan = examples["plan"]
    assert _error("plan", {**plan, "task_goal": [0.3, 0.1]})["field"] == "params.task_goal"
    params = copy.deepcopy(examples["condition_promp"])
    params["promp"]["basis"]["n_basis"] = 7
    assert _error("condition_promp", params)["field"].startswith("params.promp.basis.")
    cc = examples["condition_constrained"]
    error = _error("condition_constrained", {**cc, "via_points": [
        {"phase": 1.0, "value": [0.3]}]})
    assert error["field"] == "params.via_points[0].value", error


def test_the_service_never_reads_mesh_files_named_by_a_client(tmp_path: Any) -> None:
    """A scene obstacle naming a file (existing or not) is refused before any read, with
    the same error whether or not the file exists (no probing of the server's disk)."""
    import numpy as np
    import trimesh

    mesh = tmp_path / "part.stl"
    trimesh.creation.box(extents=[0.1, 0.1, 0.1]).export(mesh)
    messages = []
    for path in (str(mesh), str(tmp_path / "missing.stl"), "part.stl"):
        scene = {"obstacles": [{"name": "m", "shape": "mesh", "file": path,
                                "pose": {"position": [0.4, 0.0, 0.4],
                                         "quaternion": [1, 0, 0, 0]}}]}
        for op, params in (("check_collision", {"robot": "arm7", "Q": np.zeros((2, 7)),
                                                "scene": scene}),
                           ("validate", {"robot": "arm7", "Q": np.zeros((10, 7)),
                                         "duration": 0.2, "scene": scene})):
            error = _error(op, params)
            assert error["code"] == "invalid_request"
            assert error["field"] == "params.scene.obstacles[0].file", error
            messages.append(error["message"].replace(path, "<path>"))
    assert len(set(messages)) == 1, messages


def test_a_validation_scene_error_names_the_field_once() -> None:
    import numpy as np

    flat = {"name": "sheet", "shape": "mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
            "faces": [[0, 1, 2]], "pose": {"position": [0.5, 0.0, 0.3]}}
    error = _error("validate", {"robot": "arm7", "Q": np.zeros((10, 7)), "duration": 0.2,
                                "scene": {"obstacles": [flat]}})
    assert error["field"].startswith("params.scene.obstacles[0]"), error
    assert "scene.scene" not in error["field"]
