"""Wire encodings of the service's messages: JSON and a binary array-carrying format.

JSON (Zenoh encoding ``application/json``) carries arrays as nested lists: readable and
what any Zenoh client can send, but a 1000x7 float64 trajectory costs milliseconds.

The binary encoding (Zenoh encoding :data:`BINARY_ENCODING`) carries every numpy array
as a raw little-endian buffer, with dtype and shape in a small JSON header::

    b"PPB1" | header length (uint32 LE) | header (UTF-8 JSON) | zero padding to 8 |
    buffer 0 | padding to 8 | buffer 1 | ...

The header is ``{"doc": <message with each array replaced by {"__nd__": i}>,
"arrays": [{"dtype": "<f8", "shape": [1000, 7], "offset": 0}, ...]}`` with offsets
relative to the first buffer. Decoding is zero-copy (read-only views of the payload).
Accepted dtypes: :data:`BINARY_DTYPES`.
"""

from __future__ import annotations

import collections.abc
import dataclasses
import functools
import math
import struct
import types
from collections.abc import Sequence
from typing import Annotated, Any, Literal, NamedTuple, Union, get_args, get_origin

import numpy as np
import orjson
from pydantic import BaseModel, PlainSerializer, WrapSerializer
from pydantic_core import PydanticSerializationError

from promplan.service.errors import InvalidRequest
from promplan.service.schemas import Model, array_serializer

__all__ = [
    "BINARY_DTYPES",
    "BINARY_ENCODING",
    "JSON_ENCODING",
    "EncodedValue",
    "Format",
    "NonFiniteValue",
    "Unencodable",
    "decode",
    "decode_binary",
    "decode_json",
    "encode",
    "encode_binary",
    "encode_json",
    "encode_message",
    "encode_request",
    "encode_value",
    "find_unencodable",
    "format_from_encoding",
]

#: Zenoh encoding string of JSON messages.
JSON_ENCODING = "application/json"
#: Zenoh encoding string of binary messages.
BINARY_ENCODING = "application/x-promplan-binary"
#: dtypes a binary message may carry (little-endian or byte-sized).
BINARY_DTYPES: frozenset[str] = frozenset({"<f8", "<f4", "<i8", "<i4", "|u1", "|b1"})

Format = Literal["json", "binary"]

_MAGIC = b"PPB1"
_MARK = "__nd__"
_MARK_BYTES = _MARK.encode()
_MAX_DEPTH = 64
_MAX_NDIM = 32


def format_from_encoding(encoding: str | None) -> Format:
    """The message format of a Zenoh encoding string (JSON unless it names the binary one)."""
    if encoding is not None and encoding.split(";", 1)[0] == BINARY_ENCODING:
        return "binary"
    return "json"


def _non_finite_element(value: np.ndarray) -> float | None:
    """The first NaN or inf of a float, complex or object array (its real part), else
    None."""
    kind = value.dtype.kind
    if kind in "fc":
        if np.isfinite(value).all():
            return None
        return float(value[~np.isfinite(value)].flat[0].real)
    if kind == "O":
        for x in value.ravel().tolist():
            if isinstance(x, (float, complex, np.number)) and not np.isfinite(x):
                return float(np.real(x))
    return None


def _check_finite(value: np.ndarray) -> None:
    if value.dtype.kind in "fcO" and _non_finite_element(value) is not None:
        raise NonFiniteValue("cannot encode an array holding NaN or inf (values must be "
                             "finite)")


def _to_jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        _check_finite(value)
        return value.tolist()
    if isinstance(value, Model):  # its fields as they are (arrays stay arrays)
        return value.__dict__
    if isinstance(value, BaseModel):  # other models nested in a plain dict
        return value.model_dump(mode="python")
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        item = value.item()
        if isinstance(item, np.generic):  # (a longdouble's item() is itself)
            item = float(item)
        if isinstance(item, float) and not math.isfinite(item):
            raise NonFiniteValue(f"cannot encode {item!r} (values must be finite)")
        return item
    raise TypeError(f"cannot encode {type(value).__name__} as JSON")


class NonFiniteValue(ValueError):
    """A value to encode is NaN or inf (JSON has neither; the schemas refuse both)."""


class Unencodable(NamedTuple):
    """Where a message holds a value it cannot carry (:func:`find_unencodable`)."""

    path: tuple[int | str, ...]
    #: The non-finite float (the first one of an array), or None for a foreign object.
    value: float | None
    what: str


def find_unencodable(message: Any, *, into_models: bool = True, arrays: bool = True,
                     foreign: bool = True) -> Unencodable | None:
    """The first value of ``message`` (dicts, lists, tuples, models) no encoding can
    carry, in document order, else None: a non-finite float, and with ``foreign`` an
    object of another type than dicts, lists, tuples, strings, numbers, booleans, null,
    numpy arrays and models.

    Schema :class:`Model` instances are skipped unless ``into_models`` (the JSON encoder
    checks each one where it serialises it, :func:`_to_json_fragment`); numpy arrays and
    scalars only with ``arrays`` (elsewhere they are checked where they are encoded)."""
    stack: list[tuple[tuple[int | str, ...], Any]] = [((), message)]
    while stack:
        path, value = stack.pop()
        if value is None or isinstance(value, (str, bool, int, np.bool_, np.integer)):
            continue
        if isinstance(value, (float, np.floating)):
            # (a float subclass orjson writes itself, e.g. a float Enum: always checked)
            if (arrays or not isinstance(value, np.generic)) and not math.isfinite(value):
                return Unencodable(path, float(value), repr(float(value)))
        elif isinstance(value, np.ndarray):
            bad_value = _non_finite_element(value) if arrays else None
            if bad_value is not None:
                return Unencodable(path, bad_value, "an array holding NaN or inf")
        elif isinstance(value, dict):
            stack.extend(((*path, str(k)), v) for k, v in reversed(value.items()))
        elif isinstance(value, (list, tuple)):
            stack.extend(((*path, i), v) for i, v in reversed(list(enumerate(value))))
        elif isinstance(value, Model):
            if into_models:  # (elsewhere checked where it is serialised)
                stack.extend(((*path, k), v) for k, v in reversed(value.__dict__.items()))
        elif isinstance(value, BaseModel):  # what it serialises: computed fields, extras
            stack.extend(((*path, k), v) for k, v in
                         reversed(value.model_dump(mode="python").items()))
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            stack.extend(((*path, f.name), getattr(value, f.name))
                         for f in reversed(dataclasses.fields(value)))
        elif foreign:
            return Unencodable(path, None, f"a {type(value).__name__}")
    return None


def _dumps(message: Any, default: Any, into_models: bool, native_arrays: bool = False
           ) -> bytes:
    """orjson's compact UTF-8 JSON; ``default`` handles arrays, models and numpy scalars
    (a ``bytes`` it returns is a JSON fragment spliced in as it is).

    orjson writes a non-finite float as ``null``: when the output holds more ``null``
    tokens than the hook's outputs account for (the fragments' own, whose floats their
    serialiser checked; none from numeric arrays, scalars and array references), or the
    hook returned a container orjson walks (a model's fields), the message is searched
    (:func:`find_unencodable`), which raises :class:`NonFiniteValue` (JSON has no NaN
    or inf). A request's own ``null`` fields no longer cost that search.

    With ``native_arrays``, orjson writes C-contiguous numpy arrays itself (the hook
    sees the others); their NaN/inf become unaccounted ``null`` tokens, so the search
    then also looks into arrays and models.
    """
    known = 0  # "null" tokens the hook put in, none of them a non-finite float
    opaque = False  # the hook returned a container whose nulls are unknown

    def hook(obj: Any) -> Any:
        nonlocal known, opaque
        out = default(obj)
        if type(out) is bytes:
            known += out.count(b"null")
            return orjson.Fragment(out)
        if isinstance(obj, Model) and out is obj.__dict__:
            nulls = _count_plain_nulls(out.values())
            if nulls is None:  # (an array orjson writes unlike pydantic: from tolist())
                out = _listed_arrays(out)
                nulls = _count_plain_nulls(out.values())
            if nulls is None:
                opaque = True
            else:
                known += nulls
        elif not (isinstance(obj, np.generic) or (isinstance(obj, np.ndarray) and (
                obj.dtype.kind in "fciub" or type(out) is dict))):
            opaque = True
        return out

    try:
        out = orjson.dumps(message, default=hook,
                           option=orjson.OPT_SERIALIZE_NUMPY if native_arrays else None)
    except orjson.JSONEncodeError as exc:  # a TypeError; keep the hook's own error
        cause = exc.__cause__
        if isinstance(cause, (TypeError, ValueError)):
            raise cause from None
        raise TypeError(str(exc)) from exc
    if b"null" in out and (opaque or out.count(b"null") > known):
        bad = find_unencodable(message, into_models=into_models or native_arrays,
                               arrays=native_arrays, foreign=False)
        if bad is not None:
            raise NonFiniteValue(f"cannot encode {bad.value!r} (values must be finite)")
    return out


#: Field types orjson writes exactly as pydantic does (with numpy arrays native).
_PLAIN_TYPES: frozenset[Any] = frozenset({float, int, str, bool, type(None), np.ndarray,
                                          Any})
_CONTAINERS: frozenset[Any] = frozenset({list, tuple, dict, Union, types.UnionType,
                                         collections.abc.Sequence,
                                         collections.abc.Mapping})


def _plain_annotation(tp: Any, metadata: Sequence[Any] = ()) -> bool:
    """Whether orjson writes a value of type ``tp`` (with pydantic ``metadata``) as
    pydantic would: the plain types, schema models (each judged by its own class where
    it is written), literals of plain values, containers of those; a serializer only if
    it is the array type's own."""
    for item in metadata:
        if isinstance(item, (PlainSerializer, WrapSerializer)) and item.func is not (
                array_serializer):
            return False
    if tp in _PLAIN_TYPES or (isinstance(tp, type) and issubclass(tp, Model)):
        return True
    origin = get_origin(tp)
    args = get_args(tp)
    if origin is Annotated:
        return _plain_annotation(args[0], args[1:])
    if origin is Literal:
        return all(type(a) in (str, int, bool, type(None)) for a in args)
    if origin in _CONTAINERS:
        return all(a is Ellipsis or _plain_annotation(a) for a in args)
    return False


@functools.cache
def plain_json_model(cls: type[BaseModel]) -> bool:
    """Whether orjson writing a ``cls`` instance's ``__dict__`` (numpy arrays natively)
    gives pydantic's JSON of it: no aliases, exclusions, computed fields or serializers
    of its own, only :func:`_plain_annotation` field types (orjson's float and string
    output is pydantic's)."""
    decorators = cls.__pydantic_decorators__
    if (decorators.field_serializers or decorators.model_serializers
            or cls.__pydantic_computed_fields__ or cls.model_config.get("extra") == "allow"):
        return False
    return all(field.alias in (None, name) and field.serialization_alias in (None, name)
               and not field.exclude and _plain_annotation(field.annotation, field.metadata)
               for name, field in cls.__pydantic_fields__.items())


def _count_plain_nulls(values: Any, depth: int = 0) -> int | None:
    """The ``null`` tokens orjson writes for ``values`` (a model's fields, or the items of
    one of its lists) itself: one per None; a non-finite float raises
    :class:`NonFiniteValue`; arrays and models are the hook's (none of theirs counted).
    None (unknown: search the message) for anything else: a dict, a list in a list, a
    string holding ``null``."""
    nulls = 0
    for v in values:
        t = type(v)
        if v is None:
            nulls += 1
        elif t is float:
            if not math.isfinite(v):
                raise NonFiniteValue(f"cannot encode {v!r} (values must be finite)")
        elif t in _NO_NULLS:
            continue
        elif t is np.ndarray:
            if not _orjson_writes_alike(v):
                return None
        elif t is str:
            if "null" in v:
                return None
        elif t is list or t is tuple:
            inner = _count_plain_nulls(v, 1) if depth == 0 else None
            if inner is None:
                return None
            nulls += inner
        elif not isinstance(v, (bool, int, np.ndarray, np.generic, BaseModel)):
            return None
    return nulls


#: Exact types that write no ``null`` of their own (:func:`_count_plain_nulls`).
_NO_NULLS: frozenset[type] = frozenset({bool, int})


def _orjson_writes_alike(arr: np.ndarray) -> bool:
    """Whether orjson's own numpy output of ``arr`` is pydantic's of ``arr.tolist()``: a
    native float64, integer or boolean array (orjson writes float32 in float32's
    shortest form, and refuses other byte orders)."""
    dtype = arr.dtype
    return dtype.isnative and (dtype.kind in "biu" or dtype == _NATIVE_F8)


#: The float dtype orjson and pydantic write alike.
_NATIVE_F8 = np.dtype("=f8")


def _listed_arrays(fields: dict[str, Any]) -> dict[str, Any]:
    """A model's fields with every array orjson writes unlike pydantic (and such arrays
    in a list) as ``tolist()``, checked finite first."""
    def listed(v: Any) -> Any:
        if type(v) is np.ndarray and not _orjson_writes_alike(v):
            return _to_jsonable(v)
        if type(v) is list:
            return [listed(a) for a in v]
        return v

    return {k: listed(v) for k, v in fields.items()}


def _check_model_finite(model: BaseModel) -> None:
    bad = find_unencodable(model, foreign=False)
    if bad is not None:
        raise NonFiniteValue(f"cannot encode {bad.value!r} in a {type(model).__name__} "
                             "(values must be finite)")


def _model_json(model: Model) -> bytes | None:
    """pydantic's JSON of a schema model, None if it cannot serialise it (e.g. numpy values
    in an ``Any`` field). Non-finite floats (typed, in arrays or in ``Any`` fields) come
    out as ``NaN``/``Infinity``: only when such a token appears is the model searched,
    and a non-finite value raises ``ValueError``."""
    try:
        text: bytes = type(model).__pydantic_serializer__.to_json(model)
    except PydanticSerializationError:
        return None
    if b"NaN" in text or b"Infinity" in text:  # (or only text inside a string field)
        _check_model_finite(model)
    return text


def _to_json_fragment(value: Any) -> Any:
    """``default`` of JSON messages: a plain schema :class:`Model`
    (:func:`plain_json_model`) as its fields, for orjson to write (``_dumps`` accounts for
    its floats and lists the arrays orjson writes unlike pydantic); anything else as
    :func:`_pydantic_fragment`."""
    if isinstance(value, Model) and plain_json_model(type(value)):
        return value.__dict__
    return _pydantic_fragment(value)


def _pydantic_fragment(value: Any) -> Any:
    """``default`` of JSON messages as before plain models went to orjson: a schema
    :class:`Model` by pydantic's JSON serializer in one call (:func:`_model_json`; its
    JSON bytes, spliced in by :func:`_dumps`); anything else as :func:`_to_jsonable`."""
    if isinstance(value, Model):
        text = _model_json(value)
        if text is not None:
            return text
        _check_model_finite(value)  # its floats are not searched later
    return _to_jsonable(value)


def encode_json(message: Any) -> bytes:
    """Encode a message (dicts, lists, numbers, strings, numpy arrays, schema models)
    as compact JSON; non-finite numbers raise ``ValueError``.

    numpy arrays and scalars are written by orjson (``OPT_SERIALIZE_NUMPY``): a float32
    value in float32's shortest form (``0.1``, where ``tolist()`` gives
    ``0.10000000149011612``: the same float32). Plain schema models' fields too, with
    the arrays orjson writes unlike pydantic (float32, other byte orders) from
    ``tolist()``: a model is pydantic's JSON byte for byte. A message orjson cannot
    write (an integer beyond 64 bits, a set in an ``Any`` field, a non-native byte
    order outside a model) is written as before, arrays from ``tolist()``, schema
    models by pydantic."""
    if isinstance(message, Model) and not plain_json_model(type(message)):
        text = _model_json(message)
        if text is not None:
            return text
    try:
        return _dumps(message, _to_json_fragment, into_models=False, native_arrays=True)
    except NonFiniteValue:
        raise
    except (TypeError, ValueError):
        # what orjson cannot write itself (a non-native byte order, an integer beyond
        # 64 bits, a set in an Any field): written as before plain models went to
        # orjson, arrays from tolist(), schema models by pydantic
        return _dumps(message, _pydantic_fragment, into_models=False)


def decode_json(payload: bytes) -> Any:
    """Decode JSON bytes (UTF-8, strict: no NaN/Infinity, no BOM); malformed input raises
    :class:`InvalidRequest` (field ``payload``)."""
    try:
        return orjson.loads(payload)
    except orjson.JSONDecodeError as exc:
        raise InvalidRequest(f"malformed JSON: {exc}", field="payload") from exc


def _pad(n: int) -> int:
    return -n % 8


class EncodedValue(NamedTuple):
    """A value encoded once, to be spliced into messages (:func:`encode_message`).

    ``doc`` is its JSON (in the binary format with each array replaced by
    ``{"__nd__": i}``), ``specs`` and ``buffers`` the binary format's array specs (offsets
    relative to the value's first buffer) and padded raw buffers (empty in JSON).
    """

    doc: bytes
    specs: list[dict[str, Any]]
    buffers: list[bytes]


def _array_buffer(value: np.ndarray) -> tuple[str, bytes]:
    arr = value
    if arr.dtype.byteorder == ">" or (arr.dtype.byteorder == "=" and
                                      np.little_endian is False):
        arr = arr.astype(arr.dtype.newbyteorder("<"))
    dtype = arr.dtype.str
    if dtype not in BINARY_DTYPES:
        arr = arr.astype(np.float64)
        dtype = "<f8"
    return dtype, np.ascontiguousarray(arr).tobytes()


def _encode_stripped(value: Any, finite: bool) -> EncodedValue:
    """JSON of ``value`` with its arrays cut out as raw buffers (the binary ``doc``);
    with ``finite``, a float array holding NaN or inf raises ``ValueError``.

    The JSON encoder calls the hook for every array (and schema model, numpy scalar) in
    document order, which is the order of the buffers.
    """
    buffers: list[bytes] = []
    specs: list[dict[str, Any]] = []
    offset = 0

    def hook(obj: Any) -> Any:
        nonlocal offset
        if isinstance(obj, np.ndarray):
            if finite:
                _check_finite(obj)
            dtype, raw = _array_buffer(obj)
            specs.append({"dtype": dtype, "shape": list(obj.shape), "offset": offset})
            buffers.append(raw + b"\0" * _pad(len(raw)))
            offset += len(raw) + _pad(len(raw))
            return {_MARK: len(specs) - 1}
        return _to_jsonable(obj)

    return EncodedValue(_dumps(value, hook, into_models=True), specs, buffers)


def encode_value(value: Any, fmt: Format) -> EncodedValue:
    """Encode ``value`` (a result) once for splicing into messages of format ``fmt``; a
    non-finite value raises ``ValueError`` in both formats."""
    if fmt == "binary":
        return _encode_stripped(value, finite=True)
    return EncodedValue(encode_json(value), [], [])


def _pack_binary(doc: bytes, specs: list[dict[str, Any]], buffers: list[bytes]) -> bytes:
    header = b'{"doc":' + doc + b',"arrays":' + encode_json(specs) + b"}"
    head = _MAGIC + struct.pack("<I", len(header)) + header
    return b"".join([head, b"\0" * _pad(len(head)), *buffers])


def encode_message(head: dict[str, Any], key: str, value: EncodedValue, fmt: Format) -> bytes:
    """Encode ``{**head, key: value}`` with ``value`` pre-encoded (:func:`encode_value`).

    ``head`` (non-empty) must hold no arrays. The bytes are those :func:`encode` gives
    for the whole message.
    """
    doc = encode_json(head)[:-1] + b"," + encode_json(key) + b":" + value.doc + b"}"
    if fmt == "binary":
        return _pack_binary(doc, value.specs, value.buffers)
    return doc


def encode_binary(message: Any) -> bytes:
    """Encode a message with every numpy array as a raw little-endian buffer (arrays may
    hold NaN or inf: the receiver validates them; Python floats must be finite)."""
    stripped = _encode_stripped(message, finite=False)
    return _pack_binary(stripped.doc, stripped.specs, stripped.buffers)


def decode_binary(payload: bytes) -> Any:
    """Decode a binary message; arrays come back as read-only views of ``payload``."""
    if len(payload) < 8 or payload[:4] != _MAGIC:
        raise InvalidRequest("not a promplan binary message (bad magic)", field="payload")
    (n_header,) = struct.unpack_from("<I", payload, 4)
    if 8 + n_header > len(payload):
        raise InvalidRequest("binary header runs past the payload", field="payload")
    raw_header = payload[8:8 + n_header]
    header = decode_json(raw_header)
    if not isinstance(header, dict) or not isinstance(header.get("arrays"), list):
        raise InvalidRequest("binary header must hold 'doc' and 'arrays'", field="payload")
    if not header["arrays"] and _MARK_BYTES not in raw_header:
        return header.get("doc")  # no arrays and no references: plain JSON
    start = 8 + n_header + _pad(8 + n_header)
    view = memoryview(payload)
    arrays: list[np.ndarray] = []
    for i, spec in enumerate(header["arrays"]):
        arrays.append(_array_from_spec(view, start, spec, i))

    def restore(value: Any, depth: int) -> Any:
        # In place (the decoded header is ours), descending into containers only; a
        # non-empty container at the depth limit is refused (its children would exceed it).
        if type(value) is dict:
            if len(value) == 1 and _MARK in value:
                idx = value[_MARK]
                if not isinstance(idx, int) or not 0 <= idx < len(arrays):
                    raise InvalidRequest(f"array reference {idx!r} out of range",
                                         field="payload")
                return arrays[idx]
            if value and depth >= _MAX_DEPTH:
                raise InvalidRequest("message nested too deeply", field="payload")
            for k, v in value.items():
                if type(v) is dict or type(v) is list:
                    value[k] = restore(v, depth + 1)
        elif type(value) is list:
            if value and depth >= _MAX_DEPTH:
                raise InvalidRequest("message nested too deeply", field="payload")
            for i, v in enumerate(value):
                if type(v) is dict or type(v) is list:
                    value[i] = restore(v, depth + 1)
        return value

    return restore(header.get("doc"), 0)


def _array_from_spec(view: memoryview, start: int, spec: Any, i: int) -> np.ndarray:
    field = f"payload.arrays[{i}]"
    if not isinstance(spec, dict):
        raise InvalidRequest("array spec must be an object", field=field)
    dtype, shape, offset = spec.get("dtype"), spec.get("shape"), spec.get("offset")
    if not isinstance(dtype, str) or dtype not in BINARY_DTYPES:
        raise InvalidRequest(f"dtype must be one of {sorted(BINARY_DTYPES)}, got {dtype!r}",
                             field=field)
    if (not isinstance(shape, list) or len(shape) > _MAX_NDIM
            or not all(type(s) is int and 0 <= s < 2**48 for s in shape)
            or type(offset) is not int or offset < 0):
        raise InvalidRequest(f"shape must be a list of at most {_MAX_NDIM} sizes in "
                             "[0, 2^48) and offset an int >= 0", field=field)
    dt = np.dtype(dtype)
    nbytes = math.prod(shape) * dt.itemsize
    begin = start + offset
    if begin + nbytes > len(view):
        raise InvalidRequest(f"array of {nbytes} bytes runs past the payload", field=field)
    try:
        arr = np.frombuffer(view[begin:begin + nbytes], dtype=dt).reshape(shape)
    except ValueError as exc:  # e.g. an empty array whose other sizes overflow numpy
        raise InvalidRequest(f"array of shape {shape} cannot be built: {exc}",
                             field=field) from exc
    return arr


def encode(message: Any, fmt: Format) -> bytes:
    """Encode ``message`` in ``fmt`` ("json" or "binary")."""
    return encode_binary(message) if fmt == "binary" else encode_json(message)


def encode_request(message: Any, fmt: Format, request_id: str | None = None) -> bytes:
    """:func:`encode` for a message built from a caller's values: a value no encoding
    can carry (NaN, inf, a set, an object) is an :class:`InvalidRequest` naming its path
    (``params.returns[1]``), as the server would name it, instead of the encoder's
    ``ValueError``/``TypeError``; ``request_id`` is the error's request id."""
    try:
        return encode(message, fmt)
    except (TypeError, ValueError) as exc:
        found = find_unencodable(message)
        if found is None:
            raise InvalidRequest(f"the request cannot be encoded: {exc}", field="payload",
                                 request_id=request_id) from exc
        field = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in found.path)
        raise InvalidRequest(f"expected finite numbers, arrays, strings, booleans, "
                             f"null, lists and objects, got {found.what}",
                             field=field.lstrip(".") or "payload",
                             request_id=request_id) from exc


def decode(payload: bytes, fmt: Format) -> Any:
    """Decode ``payload`` in ``fmt``; malformed input raises :class:`InvalidRequest`."""
    return decode_binary(payload) if fmt == "binary" else decode_json(payload)
