"""Schemas: ``construct`` builds what pydantic's ``model_construct`` builds, strictly."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from promplan.service.operations.promp import ProMPModel, model_from_promp
from promplan.service.schemas import RequestEnvelope, construct
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.promp import ProMP


def _promp() -> ProMP:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 6))
    return ProMP(GaussianBasis(3), 2, rng.normal(size=6), a @ a.T + np.eye(6),
                 0.01 * np.eye(2))


def test_construct_equals_model_construct_and_validated_model() -> None:
    wire = model_from_promp(_promp())  # built with construct
    again = ProMPModel.model_construct(**dict(wire))
    validated = ProMPModel.model_validate(wire.model_dump(mode="json"))
    assert wire.model_fields_set == again.model_fields_set == set(ProMPModel.model_fields)
    assert wire.model_dump_json() == again.model_dump_json() == validated.model_dump_json()
    assert wire == again
    with pytest.raises(Exception, match="frozen"):
        wire.n_dofs = 3  # type: ignore[misc]


def test_construct_refuses_missing_and_unknown_fields_naming_them() -> None:
    with pytest.raises(TypeError, match=r"missing \['deadline_ms', 'params'\]"):
        construct(RequestEnvelope, schema_=1, id=None)
    with pytest.raises(TypeError, match=r"unknown \['bogus'\]"):
        construct(RequestEnvelope, schema_=1, id=None, deadline_ms=None, params={},
                  bogus=1)
    env = construct(RequestEnvelope, schema_=1, id="r", deadline_ms=None, params={"a": 1})
    assert env.model_dump(by_alias=True) == {"schema": 1, "id": "r", "deadline_ms": None,
                                             "params": {"a": 1}}


@pytest.mark.parametrize(("operation", "path", "value"), [
    ("validate", ("duration",), True),  # pydantic would read it as 1.0 s
    ("fit_promp", ("n_basis",), True),
    ("condition_promp", ("observations", 0, "derivative"), True),
    ("condition_promp", ("observations", 0, "noise"), False),
    ("condition_promp", ("promp", "version"), True),
    ("reps", ("epsilon",), True),
])
def test_a_json_boolean_where_a_number_is_expected_is_refused_on_its_field(
        operation: str, path: tuple[Any, ...], value: bool) -> None:
    import promplan_op_examples

    from promplan.service.codec import decode_json, encode_json
    from promplan.service.dispatch import serve_request

    params = json.loads(encode_json(promplan_op_examples.examples()[operation]))
    node = params
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    payload = encode_json({"schema": 1, "params": params})
    error = decode_json(serve_request(operation, payload, "json").payload)["error"]
    field = "params" + "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path)
    assert (error["code"], error["field"]) == ("invalid_request", field), error
    assert "boolean" in error["message"]


def test_a_boolean_deadline_is_refused() -> None:
    from promplan.service.codec import decode_json, encode_json
    from promplan.service.dispatch import serve_request

    payload = encode_json({"schema": 1, "deadline_ms": True, "params": {}})
    error = decode_json(serve_request("info", payload, "json").payload)["error"]
    assert (error["code"], error["field"]) == ("invalid_request", "deadline_ms")


def _error(operation: str, params: dict[str, Any], fmt: str = "json") -> dict[str, Any]:
    from promplan.service.codec import decode, encode_binary, encode_json
    from promplan.service.dispatch import serve_request

    envelope = {"schema": 1, "params": params}
    payload = encode_json(envelope) if fmt == "json" else encode_binary(envelope)
    doc = decode(serve_request(operation, payload, fmt).payload, fmt)  # type: ignore[arg-type]
    assert "error" in doc, doc
    return dict(doc["error"])


def _example(operation: str) -> dict[str, Any]:
    import promplan_op_examples

    from promplan.service.codec import encode_json

    return dict(json.loads(encode_json(promplan_op_examples.examples()[operation])))


@pytest.mark.parametrize(("operation", "path", "value", "said"), [
    ("reps", ("returns", 1), True, "boolean"),  # among numbers: numpy made it 1.0
    ("reps", ("returns",), [True, False, True], "boolean"),
    ("reps", ("returns", 0), "0.5", "strings"),  # numpy read it as 0.5
    ("reps", ("returns", 0), None, "null"),  # numpy read it as NaN
    ("reps", ("epsilon",), "0.5", "string"),
    ("condition_promp", ("observations", 0, "dofs"), [True], "boolean"),
    ("promp_trajectory", ("include_noise",), 1, "true or false"),
    ("promp_trajectory", ("include_noise",), "yes", "true or false"),
])
def test_booleans_strings_and_nulls_where_numbers_belong_are_refused(
        operation: str, path: tuple[Any, ...], value: Any, said: str) -> None:
    params = _example(operation)
    node: Any = params
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    error = _error(operation, params)
    field = "params" + "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path)
    assert error["code"] == "invalid_request"
    # the field (an array field for a bad element), or the bad element itself
    base = field.rsplit("[", 1)[0] if isinstance(path[-1], int) else field
    assert error["field"] == base or error["field"].startswith(base + "["), error
    assert said in error["message"], error


def test_binary_boolean_arrays_are_refused() -> None:
    params = _example("reps")
    params["returns"] = np.array([True, False, True])
    error = _error("reps", params, "binary")
    assert (error["code"], error["field"]) == ("invalid_request", "params.returns")
    params = _example("fit_promp")
    params["n_basis"] = np.array(True)  # a 0-d boolean array: was read as 1 basis function
    error = _error("fit_promp", params, "binary")
    assert (error["code"], error["field"]) == ("invalid_request", "params.n_basis")


@pytest.mark.parametrize(("noise", "name"), [(-0.1, "noise"), ([[1.0, 3.0], [3.0, 1.0]], "noise")])
def test_a_library_observation_error_names_its_place_in_the_request(noise: Any,
                                                                   name: str) -> None:
    params = _example("condition_promp")
    first = params["observations"][0]
    params["observations"] = [first, {**first, "noise": noise}]
    error = _error("condition_promp", params)
    assert (error["code"], error["field"]) == ("invalid_request",
                                               f"params.observations[1].{name}"), error
