"""Codec: JSON and binary round trips, and malformed input -> invalid_request."""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from promplan.service.codec import (
    BINARY_ENCODING,
    Format,
    decode,
    decode_binary,
    decode_json,
    encode_binary,
    encode_json,
    encode_message,
    encode_value,
    format_from_encoding,
)
from promplan.service.errors import InvalidRequest
from promplan.service.schemas import Matrix, Model, Vector

_shapes = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5)
arrays = st.one_of(
    hnp.arrays(np.float64, _shapes, elements=st.floats(-1e6, 1e6)),
    hnp.arrays(np.float32, _shapes, elements=st.floats(-1e3, 1e3, width=32)),
    hnp.arrays(np.int64, _shapes, elements=st.integers(-10**12, 10**12)),
    hnp.arrays(np.int32, _shapes, elements=st.integers(-1000, 1000)),
    hnp.arrays(np.uint8, _shapes),
)


@settings(max_examples=40, deadline=None)
@given(a=arrays, b=arrays, label=st.text(max_size=10))
def test_binary_round_trip_keeps_dtype_shape_and_values(a: np.ndarray, b: np.ndarray,
                                                        label: str) -> None:
    message = {"x": a, "nested": [1, {"y": b, "s": label}], "n": None}
    out = decode_binary(encode_binary(message))
    for got, want in ((out["x"], a), (out["nested"][1]["y"], b)):
        assert got.dtype == want.dtype.newbyteorder("<") or got.dtype == want.dtype
        assert got.shape == want.shape
        np.testing.assert_array_equal(got, want)
    assert out["nested"][1]["s"] == label and out["nested"][0] == 1 and out["n"] is None


def test_binary_big_endian_input_is_stored_little_endian() -> None:
    a = np.arange(5, dtype=">f8")
    out = decode_binary(encode_binary({"a": a}))["a"]
    assert out.dtype.str == "<f8"
    np.testing.assert_array_equal(out, a)


def test_json_round_trip_of_arrays_is_nested_lists() -> None:
    a = np.arange(6.0).reshape(2, 3)
    assert decode_json(encode_json({"a": a})) == {"a": a.tolist()}


@pytest.mark.parametrize("payload", [
    b"", b"PPB", b"XXXX\x00\x00\x00\x00", b"PPB1" + struct.pack("<I", 1000) + b"{}",
    b"PPB1" + struct.pack("<I", 2) + b"[]",
])
def test_malformed_binary_is_invalid_request(payload: bytes) -> None:
    with pytest.raises(InvalidRequest) as info:
        decode_binary(payload)
    assert info.value.field is not None and info.value.field.startswith("payload")


def test_binary_array_running_past_payload_is_refused() -> None:
    good = encode_binary({"a": np.zeros(10)})
    with pytest.raises(InvalidRequest, match="runs past"):
        decode_binary(good[:-16])


def test_binary_refuses_object_dtype_spec() -> None:
    header = encode_json({"doc": {"__nd__": 0},
                          "arrays": [{"dtype": "|O", "shape": [1], "offset": 0}]})
    with pytest.raises(InvalidRequest, match="dtype"):
        decode_binary(b"PPB1" + struct.pack("<I", len(header)) + header + b"\0" * 16)


@pytest.mark.parametrize("payload", [b"{", b"\xff\xfe", b'{"a": NaN}', b"[Infinity]"])
def test_malformed_or_non_finite_json_is_invalid_request(payload: bytes) -> None:
    with pytest.raises(InvalidRequest):
        decode_json(payload)


def test_non_finite_result_cannot_be_encoded() -> None:
    with pytest.raises(ValueError):
        encode_json({"x": float("nan")})


def test_format_from_encoding() -> None:
    assert format_from_encoding(BINARY_ENCODING) == "binary"
    assert format_from_encoding("application/json") == "json"
    assert format_from_encoding(None) == "json"


def test_non_finite_float_inside_a_model_any_field_cannot_be_encoded() -> None:
    class Report(Model):
        report: dict[str, Any]

    assert decode_json(encode_json(Report(report={"x": 1.5}))) == {"report": {"x": 1.5}}
    with pytest.raises(ValueError):
        encode_json({"result": Report(report={"min_distance": float("inf")})})
    arrays = Report(report={"q": np.array([1.0, np.nan])})  # numpy inside Any
    with pytest.raises(ValueError):
        encode_json(arrays)
    assert decode_json(encode_json(Report(report={"q": np.array([1.0, 2.0])}))) == {
        "report": {"q": [1.0, 2.0]}}


class _Result(Model):
    label: str
    value: float
    rows: list[Vector]
    m: Matrix | None = None


@pytest.mark.parametrize("bad", [
    {"value": float("nan")},
    {"value": float("-inf")},
    {"rows": [np.array([1.0]), np.array([2.0, np.inf])]},
    {"m": np.array([[0.0, np.nan]])},
])
@pytest.mark.parametrize("fmt", ["json", "binary"])
def test_unvalidated_result_model_with_a_non_finite_value_is_refused(
        bad: dict[str, Any], fmt: Format) -> None:
    """Results built by ``model_construct`` (library outputs, not re-validated) cannot
    carry NaN or inf out, alone or nested in a message, in either format."""
    fields: dict[str, Any] = {"label": "ok", "value": 1.0, "rows": [np.array([1.0])], **bad}
    result = _Result.model_construct(**fields)
    with pytest.raises(ValueError, match="finite"):
        encode_value(result, fmt)
    with pytest.raises(ValueError, match="finite"):
        encode_value({"result": [result]}, fmt)


@pytest.mark.parametrize("fmt", ["json", "binary"])
def test_nan_text_in_a_string_field_is_not_a_non_finite_value(fmt: Format) -> None:
    result = _Result(label="NaN or -Infinity", value=2.0, rows=[np.array([1.0, 2.0])])
    encoded = encode_value(result, fmt)
    doc = decode(encode_message({"schema": 1}, "result", encoded, fmt), fmt)["result"]
    assert doc["label"] == "NaN or -Infinity" and doc["value"] == 2.0
    np.testing.assert_array_equal(doc["rows"][0], [1.0, 2.0])
    assert doc["m"] is None


class _Loose(Model):
    label: str
    xs: list[float]
    nested: list[list[float]]
    note: str | None = None


@pytest.mark.parametrize("message", [
    # a model's own nulls (None fields) beside a plain NaN elsewhere in the message
    {"model": _Result.model_construct(label="x", value=1.0, rows=[], m=None),
     "plain": [1.0, float("nan")]},
    # a NaN in a model's list of floats, in a list in a list, beside a string "null"
    {"model": _Loose.model_construct(label="null", xs=[1.0, float("inf")], nested=[])},
    {"model": _Loose.model_construct(label="x", xs=[], nested=[[0.0, float("nan")]])},
    {"model": _Loose.model_construct(label="null", xs=[], nested=[], note=None),
     "plain": {"deadline": None, "v": float("-inf")}},
])
@pytest.mark.parametrize("fmt", ["json", "binary"])
def test_a_non_finite_float_is_found_whatever_nulls_surround_it(
        message: dict[str, Any], fmt: Format) -> None:
    """orjson writes NaN as ``null``: the nulls a message's models and None values put in
    the output never hide one (``_dumps`` counts the nulls it can account for)."""
    with pytest.raises(ValueError, match="finite"):
        encode_value(message, fmt)


@pytest.mark.parametrize("fmt", ["json", "binary"])
def test_nulls_of_models_and_none_values_encode(fmt: Format) -> None:
    message = {"id": None, "model": _Loose.model_construct(
        label="null", xs=[1.0], nested=[[2.0]], note=None)}
    doc = decode(encode_message({"schema": 1}, "result", encode_value(message, fmt), fmt),
                 fmt)["result"]
    assert doc == {"id": None, "model": {"label": "null", "xs": [1.0], "nested": [[2.0]],
                                         "note": None}}


def test_request_arrays_may_carry_nan_in_binary_for_the_server_to_refuse() -> None:
    out = decode_binary(encode_binary({"y": np.array([np.nan, 1.0])}))
    assert np.isnan(out["y"][0]) and out["y"][1] == 1.0


@pytest.mark.parametrize("spec", [
    {"shape": [0, 2**63]}, {"shape": [0, 2**40, 2**40]}, {"shape": [1] * 40}, {"shape": [-1]},
    {"shape": [2.5]}, {"shape": [True]}, {"dtype": ["<f8"]}, {"dtype": {"a": 1}},
    {"offset": True}])
def test_binary_array_specs_numpy_cannot_build_are_invalid_request(
        spec: dict[str, Any]) -> None:
    header = encode_json({"doc": {"__nd__": 0},
                          "arrays": [{"dtype": "<f8", "shape": [1], "offset": 0, **spec}]})
    head = b"PPB1" + struct.pack("<I", len(header)) + header
    with pytest.raises(InvalidRequest) as info:
        decode_binary(head + b"\0" * (-len(head) % 8) + b"\0" * 8)
    assert info.value.field == "payload.arrays[0]"


class _Mixed(Model):
    label: str
    x: float
    v: Vector
    rows: list[Vector]
    note: str | None = None
    m: Matrix | None = None


_finite = st.floats(-1e6, 1e6)
_any_float = st.one_of(_finite, st.sampled_from([float("nan"), float("inf"), -float("inf")]))
_arrays = st.one_of(
    hnp.arrays(np.float64, st.integers(0, 4), elements=_finite),
    hnp.arrays(np.float64, st.integers(1, 4), elements=_any_float))
_leaves = st.one_of(st.none(), st.booleans(), st.integers(-5, 5), _any_float,
                    st.sampled_from(["null", "a null b", "NaN", "x"]), _arrays)
_models = st.builds(
    lambda label, x, v, rows, note, m: _Mixed.model_construct(
        label=label, x=x, v=v, rows=rows, note=note, m=m),
    st.sampled_from(["null", "ok", "Infinity"]), _any_float, _arrays,
    st.lists(_arrays, max_size=2), st.one_of(st.none(), st.just("null")),
    st.one_of(st.none(), hnp.arrays(np.float64, (2, 2), elements=_any_float)))
_messages = st.recursive(st.one_of(_leaves, _models),
                         lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                 st.dictionaries(st.text(max_size=3), inner,
                                                                 max_size=3)),
                         max_leaves=8)


def _has_non_finite(value: Any) -> bool:
    if isinstance(value, float):
        return not np.isfinite(value)
    if isinstance(value, np.ndarray):
        return bool(value.size) and not bool(np.isfinite(value).all())
    if isinstance(value, Model):
        return any(_has_non_finite(v) for v in value.__dict__.values())
    if isinstance(value, dict):
        return any(_has_non_finite(v) for v in value.values())
    if isinstance(value, list):
        return any(_has_non_finite(v) for v in value)
    return False


@pytest.mark.parametrize("fmt", ["json", "binary"])
@settings(max_examples=300, deadline=None)
@given(message=_messages)
def test_result_encoding_refuses_exactly_the_messages_holding_a_non_finite_float(
        fmt: Format, message: Any) -> None:
    """Whatever the nulls around it (None values, models' None fields, strings saying
    "null"), a NaN or inf anywhere in a result is refused, and nothing else is."""
    if _has_non_finite(message):
        with pytest.raises(ValueError, match="finite"):
            encode_value(message, fmt)
    else:  # (a valid message, decoded again)
        decode(encode_message({"schema": 1}, "result", encode_value(message, fmt), fmt), fmt)


_any_finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(label=st.text(max_size=8), x=_any_finite,
       v=hnp.arrays(np.float64, st.integers(0, 5), elements=_any_finite),
       rows=st.lists(hnp.arrays(np.float64, st.integers(1, 3), elements=_any_finite),
                     max_size=3),
       note=st.one_of(st.none(), st.text(max_size=5)),
       m=st.one_of(st.none(), hnp.arrays(np.float64, (2, 3), elements=_any_finite)))
def test_plain_models_are_written_as_pydantic_writes_them(
        label: str, x: float, v: np.ndarray, rows: list[np.ndarray], note: str | None,
        m: np.ndarray | None) -> None:
    """orjson with native arrays gives pydantic's JSON byte for byte: any finite float
    (subnormal, -0.0, 1e308), any string (escapes, non-ASCII), empty arrays."""
    from promplan.service.codec import plain_json_model

    model = _Mixed.model_construct(label=label, x=x, v=v, rows=rows, note=note, m=m)
    assert plain_json_model(_Mixed)
    assert encode_json(model) == _Mixed.__pydantic_serializer__.to_json(model)
    assert encode_json({"r": [model]}) == (
        b'{"r":[' + _Mixed.__pydantic_serializer__.to_json(model) + b"]}")


class _Wide(Model):
    a: Vector
    rows: list[Vector]
    seed: int = 0
    extra: Any = None


@pytest.mark.parametrize("arr", [np.array([0.1, 2.5], dtype=">f8"),
                                 np.array([0.1, 2.5], dtype=np.float32),
                                 np.array([0.1, 2.5], dtype=np.float16),
                                 np.arange(6.0)[::2]])
def test_arrays_orjson_writes_unlike_pydantic_keep_pydantics_output(arr: np.ndarray) -> None:
    """A model's big-endian, float32/16 or strided array is written from tolist(), as
    pydantic does (orjson refused the byte order and writes float32 shorter); a plain
    message's big-endian array is written too (orjson refused it)."""
    for model in (_Wide.model_construct(a=arr, rows=[arr], seed=3, extra=None),
                  _Wide.model_construct(a=arr, rows=[arr], seed=2**64, extra={"tags": {1}})):
        assert encode_json(model) == _Wide.__pydantic_serializer__.to_json(model)
    big = np.array([[0.0, 0.5], [1.0, 2.0]], dtype=">f8")
    assert encode_json({"x": big}) == b'{"x":[[0.0,0.5],[1.0,2.0]]}'


def test_non_finite_values_of_foreign_types_are_refused() -> None:
    """NaN/inf in an object array, a dataclass, a non-schema model's computed field,
    extra field or serializer, or a float Enum: refused in both formats, and a request
    holding one names its path (they slipped out as ``null`` before)."""
    import dataclasses
    import enum

    import pydantic

    from promplan.service.codec import encode_request

    @dataclasses.dataclass
    class Point:
        x: float

    class Computed(pydantic.BaseModel):
        @pydantic.computed_field  # type: ignore[prop-decorator]
        @property
        def y(self) -> float:
            return float("nan")

    class Extra(pydantic.BaseModel, extra="allow"):
        pass

    class Level(float, enum.Enum):
        BAD = float("nan")

    for bad in (np.array([1.0, np.nan], dtype=object), Point(float("inf")), Computed(),
                Extra(y=float("nan")), Level.BAD):
        for fmt in ("json", "binary"):
            with pytest.raises(ValueError, match="finite"):
                encode_value({"v": bad}, fmt)
    with pytest.raises(InvalidRequest) as info:
        encode_request({"params": {"d": Point(float("inf"))}}, "json")
    assert info.value.field == "params.d.x"
    assert decode_json(encode_json({"v": np.longdouble(1.5)})) == {"v": 1.5}
