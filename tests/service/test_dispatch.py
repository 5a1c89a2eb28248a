"""serve_request in-process: every bad input is an error reply with a documented code."""

from __future__ import annotations

import json
import time

import numpy as np
import promplan_op_examples
import pytest

from promplan.service.codec import decode, encode
from promplan.service.dispatch import serve_request
from promplan.service.errors import ERROR_CODES
from promplan.service.operations import Limits, call, registry, unavailable

GAUSS = {"mean": [0.0, 0.0], "cov": [[1.0, 0.0], [0.0, 1.0]], "H": [[1.0, 0.0]], "y": [1.0]}


def _serve(op: str, message: object, fmt: str = "json", **kw: object) -> dict:
    payload = message if isinstance(message, bytes) else encode(message, fmt)  # type: ignore[arg-type]
    reply = serve_request(op, payload, fmt, server_id="s", **kw)  # type: ignore[arg-type]
    doc = decode(reply.payload, fmt)  # type: ignore[arg-type]
    assert doc["schema"] == 1 and doc["operation"] == op and doc["server"] == "s"
    assert ("result" in doc) == reply.ok and ("error" in doc) != reply.ok
    if not reply.ok:
        assert doc["error"]["code"] in ERROR_CODES
    return doc


def test_every_registered_operation_has_an_example_and_runs() -> None:
    examples = promplan_op_examples.examples()
    assert set(registry()) <= set(examples), "add an example request for new operations"
    for op in registry():
        for fmt in ("json", "binary"):
            doc = _serve(op, {"schema": 1, "id": f"{op}-{fmt}", "params": examples[op]}, fmt)
            assert "result" in doc, doc
            assert doc["id"] == f"{op}-{fmt}"


def test_info_lists_operations_and_unavailable_capabilities() -> None:
    reply = call("info", {})
    assert sorted(o.name for o in reply.operations) == sorted(registry())
    assert set(reply.unavailable) == set(unavailable())
    assert reply.schema_versions == [1]


def test_condition_gaussian_matches_closed_form() -> None:
    doc = _serve("condition_gaussian", {"schema": 1, "params": {
        "mean": [1.0, 2.0], "cov": [[2.0, 0.5], [0.5, 1.0]], "H": [[1.0, 0.0]], "y": [3.0],
        "noise_cov": [[0.5]]}})
    k = np.array([2.0, 0.5]) / 2.5
    np.testing.assert_allclose(doc["result"]["mean"], [1.0, 2.0] + k * 2.0)
    np.testing.assert_allclose(doc["result"]["cov"],
                               np.array([[2.0, 0.5], [0.5, 1.0]]) - np.outer(k, [2.0, 0.5]))


@pytest.mark.parametrize(("message", "code", "field"), [
    (b"{not json", "invalid_request", "payload"),
    (b"[1, 2]", "invalid_request", "payload"),
    ({"params": GAUSS}, "invalid_request", "schema"),
    ({"schema": 2, "params": GAUSS}, "unsupported_version", "schema"),
    ({"schema": "1", "params": GAUSS}, "unsupported_version", "schema"),
    ({"schema": 1, "params": {**GAUSS, "y": "one"}}, "invalid_request", "params.y"),
    ({"schema": 1, "params": {**GAUSS, "y": [float("nan")]}}, "invalid_request", "payload"),
    ({"schema": 1, "params": {**GAUSS, "extra": 1}}, "invalid_request", "params.extra"),
    ({"schema": 1, "params": {**GAUSS, "H": [[1.0, 0.0, 0.0]]}}, "invalid_request", "params.H"),
    ({"schema": 1, "params": {k: v for k, v in GAUSS.items() if k != "y"}},
     "invalid_request", "params.y"),
    ({"schema": 1, "deadline_ms": -5, "params": GAUSS}, "invalid_request", "deadline_ms"),
    ({"schema": 1, "bogus": True, "params": GAUSS}, "invalid_request", "bogus"),
])
def test_bad_requests_get_coded_errors_with_field(message: object, code: str,
                                                  field: str) -> None:
    if isinstance(message, dict) and any(isinstance(v, float) and v != v for v in
                                         message.get("params", {}).get("y", [])):
        message = json.dumps(message).encode()  # NaN literal in the JSON text
    doc = _serve("condition_gaussian", message)
    assert doc["error"]["code"] == code, doc
    assert doc["error"]["field"] == field, doc


def test_nan_in_binary_array_is_refused_with_field_path() -> None:
    params = {**GAUSS, "y": np.array([np.nan])}
    doc = _serve("condition_gaussian", {"schema": 1, "params": params}, "binary")
    assert doc["error"]["code"] == "invalid_request"
    assert doc["error"]["field"] == "params.y"


def test_unknown_operation_lists_valid_ones() -> None:
    doc = _serve("no_such_op", {"schema": 1, "id": "q"})
    assert doc["error"]["code"] == "invalid_request" and doc["error"]["field"] == "operation"
    assert "condition_gaussian" in doc["error"]["message"] and doc["id"] == "q"


def test_request_over_size_limit_is_refused() -> None:
    big = {"schema": 1, "params": {**GAUSS, "y": np.zeros(10_000)}}
    doc = _serve("condition_gaussian", big, "binary", limits=Limits(max_request_bytes=4096))
    assert doc["error"]["code"] == "invalid_request" and doc["error"]["field"] == "payload"


def test_huge_array_over_element_limit_is_refused() -> None:
    huge = {"schema": 1, "params": {**GAUSS, "y": np.zeros(4_000_001)}}
    doc = _serve("condition_gaussian", huge, "binary",
                 limits=Limits(max_request_bytes=1 << 30))
    assert doc["error"]["code"] == "invalid_request" and doc["error"]["field"] == "params.y"
    assert "limit" in doc["error"]["message"]


def test_deadline_already_passed_is_deadline_exceeded() -> None:
    doc = _serve("condition_gaussian", {"schema": 1, "deadline_ms": 10, "params": GAUSS},
                 received_at=time.time() - 1.0)
    assert doc["error"]["code"] == "deadline_exceeded"


def test_infeasible_maps_from_no_solution_found() -> None:
    from promplan.errors import NoSolutionFound
    from promplan.service.dispatch import service_error_from

    assert service_error_from(NoSolutionFound(None, "x")).code == "infeasible"


def test_scene_errors_carry_the_field_path_and_files_are_not_read() -> None:
    if "check_collision" not in registry():
        pytest.skip("collision library not installed")
    bad = {"Q": [[0.0] * 7], "scene": {"obstacles": [{"name": "m", "shape": "mesh",
                                                       "source": "/etc/passwd"}]}}
    doc = _serve("check_collision", {"schema": 1, "params": bad})
    assert doc["error"]["code"] == "invalid_request"
    assert doc["error"]["field"] == "params.scene.obstacles[0].source"
    wrong = {"Q": [[0.0] * 3], "robot": "arm7"}
    doc = _serve("check_collision", {"schema": 1, "params": wrong})
    assert doc["error"]["field"] == "params.Q"
    doc = _serve("check_collision", {"schema": 1, "params": {**wrong, "robot": "nope"}})
    assert doc["error"]["field"] == "params.robot" and "arm7" in doc["error"]["message"]


def test_reps_reply_realises_the_kl_bound() -> None:
    reply = call("reps", {"returns": np.linspace(-3, 3, 50), "epsilon": 0.3})
    assert reply.sample_kl == pytest.approx(0.3, abs=1e-6)
    assert reply.weights.sum() == pytest.approx(1.0)
    flat = call("reps", {"returns": np.ones(4), "epsilon": 0.3})
    assert flat.eta is None  # infinite temperature travels as null


def test_infeasible_constraints_are_the_infeasible_code() -> None:
    if "condition_constrained" not in registry():
        pytest.skip("constrained library not installed")
    promp = promplan_op_examples.examples()["condition_constrained"]["promp"]
    params = {"promp": promp, "via_points": [{"phase": 1.0, "value": [3.0, 0.0]}],
              "limits": {"position_min": [-2.0, -2.0], "position_max": [2.0, 2.0]},
              "steps": 20}
    doc = _serve("condition_constrained", {"schema": 1, "params": params})
    assert doc["error"]["code"] == "infeasible"
    message = doc["error"]["message"]
    assert "via_point" in message and "limit" in message
    assert "phase 1" in message  # each conflicting row with where it acts


def test_plan_reaches_the_goal_within_limits() -> None:
    if "plan" not in registry():
        pytest.skip("plan needs every library")
    reply = call("plan", promplan_op_examples.examples()["plan"])
    assert reply.conditioning.status == "solved"
    np.testing.assert_allclose(reply.Q[-1], [0.2] * 7, atol=1e-6)
    assert reply.Q.shape == (20, 7) and set(reply.timings_ms) == {"fit", "condition",
                                                                   "collision"}


def test_shipped_example_configs_are_valid_zenoh_configs() -> None:
    from pathlib import Path

    import promplan.service
    from promplan.service.config import load_config

    folder = Path(promplan.service.__file__).parent / "configs"
    files = sorted(folder.glob("*.json5"))
    assert {f.name for f in files} == {"router.json5", "server.json5", "client.json5"}
    for f in files:
        conf = load_config(f)
        assert json.loads(conf.get_json("mode")) in ("router", "client")


def test_a_promp_to_dict_record_is_a_wire_promp_and_replies_load_back() -> None:
    from promplan.solvers.promp import ProMP, fit_promp

    t = np.linspace(0, 1, 40)
    demos = [np.stack([np.sin(3 * t + 0.1 * k), t * k / 5], 1) for k in range(6)]
    prior = fit_promp(demos, 6).promp
    params = {"promp": prior.to_dict(), "observations": [{"phase": 1.0, "value": [0.2, 0.4]}]}
    doc = _serve("condition_promp", {"schema": 1, "params": params})
    posterior = ProMP.from_dict(doc["result"]["promp"])  # the reply is a to_dict record
    assert np.allclose(posterior.mean_trajectory(np.array([1.0])), [[0.2, 0.4]], atol=1e-8)
    expected = prior.condition([_observation(1.0, [0.2, 0.4])]).promp
    assert np.allclose(posterior.mean, expected.mean) and np.allclose(posterior.cov,
                                                                       expected.cov)
    bad = {**params, "promp": {**prior.to_dict(), "type": "promplan.dmp"}}
    err = _serve("condition_promp", {"schema": 1, "params": bad})["error"]
    assert err["code"] == "invalid_request" and err["field"] == "params.promp.type"


def _observation(phase: float, value: list[float]) -> object:
    from promplan.solvers.promp import Observation

    return Observation(phase, np.asarray(value))


def test_built_priors_are_shared_by_content_and_bounded() -> None:
    from promplan.service.operations import promp as ops
    from promplan.solvers.promp import fit_promp

    t = np.linspace(0, 1, 30)
    prior = fit_promp([np.stack([np.sin(t + 0.1 * k), t], 1) for k in range(5)], 5).promp
    wire = ops.model_from_promp(prior).model_dump(mode="json")
    a = ops.promp_from_model(ops.ProMPModel.model_validate(wire))
    b = ops.promp_from_model(ops.ProMPModel.model_validate(wire))  # a new, equal request
    assert a is b  # built once
    moved = {**wire, "mean": [v + 1e-9 for v in wire["mean"]]}
    c = ops.promp_from_model(ops.ProMPModel.model_validate(moved))
    assert c is not a and not np.array_equal(c.mean, a.mean)
    assert np.allclose(a.mean, prior.mean, rtol=0, atol=0) and np.array_equal(a.cov, prior.cov)
    for k in range(ops.BUILT_CACHE_SIZE + 5):  # bounded: the oldest are dropped
        ops.promp_from_model(ops.ProMPModel.model_validate(
            {**wire, "duration": 1.0 + k}))
    assert len(ops._BUILT) == ops.BUILT_CACHE_SIZE
    assert ops.promp_from_model(ops.ProMPModel.model_validate(wire)) is not a  # rebuilt


def test_contextual_fit_and_condition_match_the_library() -> None:
    from promplan.solvers.contextual_promp import ContextualProMP, fit_contextual_promp
    from promplan.solvers.promp import Observation

    t = np.linspace(0, 1, 40)
    goals = np.linspace(-0.5, 0.5, 8)
    demos = [np.stack([g * t + 0.02 * np.sin(3 * t + k), t], 1) for k, g in enumerate(goals)]
    fitted = _serve("fit_contextual_promp", {"schema": 1, "params": {
        "demos": demos, "contexts": goals, "n_basis": 6}})["result"]
    ref = fit_contextual_promp(demos, goals, 6).model
    model = ContextualProMP.from_dict(fitted["model"])  # the reply is a to_dict record
    np.testing.assert_allclose(model.promp.mean, ref.promp.mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(model.cross_cov, ref.cross_cov, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(fitted["gain"], ref.gain(), rtol=1e-10, atol=1e-12)
    for fmt in ("json", "binary"):
        doc = _serve("condition_contextual_promp", {"schema": 1, "params": {
            "model": ref.to_dict(), "context": [0.3], "n_steps": 5,
            "observations": [{"phase": 0.5, "value": [0.2], "dofs": [1]}]}}, fmt)
        got = doc["result"]
        want = ref.condition_context([0.3]).condition(
            [Observation(0.5, np.array([0.2]), (1,))])
        np.testing.assert_allclose(np.asarray(got["promp"]["mean"]), want.promp.mean,
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.asarray(got["mean"])[-1, 0],
                                   want.promp.mean_trajectory(np.array([1.0]))[0, 0],
                                   rtol=1e-9, atol=1e-10)
        assert abs(float(np.asarray(got["mean"])[-1, 0]) - 0.3) < 0.05  # the context's goal
    err = _serve("condition_contextual_promp", {"schema": 1, "params": {
        "model": ref.to_dict(), "context": [0.3, 0.1]}})["error"]
    assert err["code"] == "invalid_request" and "context" in err["field"]


def test_the_client_has_one_method_per_operation() -> None:
    from promplan.clients.client import Client

    missing = [op for op in registry() if not callable(getattr(Client, op, None))]
    assert not missing, f"add a Client method for {missing}"


def test_module_of_names_every_operations_module_in_registry_order() -> None:
    """get_operation imports one capability by MODULE_OF: it must match the registry."""
    import importlib

    from promplan.service.operations import MODULE_OF

    ops = registry()
    assert list(ops) == list(MODULE_OF)
    for name, module in MODULE_OF.items():
        mod = importlib.import_module(f"promplan.service.operations.{module}")
        assert name in [op.name for op in mod.OPERATIONS], (name, module)


def test_json_replies_are_pydantic_json_byte_for_byte() -> None:
    """The codec writes plain schema models with orjson (numpy arrays natively): every
    operation's reply comes out exactly as pydantic's own JSON serializer writes it, and
    a request model as pydantic's JSON too."""
    from promplan.service.codec import encode_json, plain_json_model
    from promplan.service.operations import get_operation

    examples = promplan_op_examples.examples()
    for name in registry():
        op = get_operation(name)
        request = op.request.model_validate(examples[name])
        reply = call(name, request)
        assert plain_json_model(type(reply)), name
        assert encode_json(reply) == type(reply).__pydantic_serializer__.to_json(reply), name
        assert encode_json({"r": reply}) == b'{"r":' + reply.model_dump_json().encode() + b"}"
        assert encode_json(request) == request.model_dump_json().encode(), name


def test_models_with_their_own_serialisation_are_written_by_pydantic() -> None:
    from pydantic import Field, field_serializer

    from promplan.service.codec import encode_json, plain_json_model
    from promplan.service.schemas import Model, RequestEnvelope

    class Renamed(Model):
        value: float = Field(serialization_alias="v")

    class Custom(Model):
        value: float

        @field_serializer("value")
        def _twice(self, v: float) -> float:
            return 2 * v

    class Raw(Model):
        blob: bytes

    for model in (Renamed(value=1.0), Custom(value=1.0), Raw(blob=b"\x00a")):
        assert not plain_json_model(type(model))
        assert encode_json(model) == type(model).__pydantic_serializer__.to_json(model)
    assert not plain_json_model(RequestEnvelope)  # (an alias: schema_ is "schema")
