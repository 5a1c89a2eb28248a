"""Typed request and reply schemas of the service (pydantic v2), schema version 1.

Every message is an envelope carrying the schema version:

request (the query payload)::

    {"schema": 1, "id": "r-17", "deadline_ms": 2000, "params": {...operation fields...}}

result (a Zenoh reply)::

    {"schema": 1, "id": "r-17", "operation": "info", "server": "<id>", "result": {...}}

error (a Zenoh error reply, ``reply_err``)::

    {"schema": 1, "id": "r-17", "operation": "info", "server": "<id>",
     "error": {"code": "invalid_request", "message": "...", "field": "params.value"}}

``id`` is optional (the client's request id, echoed), ``deadline_ms`` is the time budget
in milliseconds counted from the server's receipt of the query (relative, so clocks of
different machines need not agree). Arrays are nested JSON lists, or raw buffers in the
binary encoding (:mod:`promplan.service.codec`).

Operation models derive from :class:`Model` (frozen, unknown fields refused, NaN/inf
refused) and use the array types :data:`Vector`, :data:`Matrix`, :data:`Array3` and
:func:`array_type`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, TypeVar

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainSerializer,
    PlainValidator,
    SerializationInfo,
    WithJsonSchema,
)

from promplan.validation import FloatArray

__all__ = [
    "MAX_ARRAY_ELEMENTS",
    "SCHEMA_VERSION",
    "SUPPORTED_VERSIONS",
    "Array3",
    "ErrorBody",
    "Flag",
    "Integer",
    "Matrix",
    "Model",
    "Real",
    "RecordVersion",
    "RequestEnvelope",
    "Vector",
    "array_serializer",
    "array_type",
    "construct",
    "refuse_non_number",
    "require_bool",
]

#: Schema version written into every message.
SCHEMA_VERSION = 1
#: Versions this server accepts.
SUPPORTED_VERSIONS: frozenset[int] = frozenset({1})
#: Largest array (number of elements) accepted in one field.
MAX_ARRAY_ELEMENTS = 4_000_000


class Model(BaseModel):
    """Base of every schema: immutable, no unknown fields, no NaN/inf, arrays allowed.

    Its JSON serialisation writes a non-finite float as ``NaN``/``Infinity`` (not JSON),
    which the codec looks for and refuses (:mod:`promplan.service.codec`), so a model
    built without validation (``model_construct`` of library results) cannot send one.
    """

    model_config = ConfigDict(
        frozen=True, extra="forbid", allow_inf_nan=False, arbitrary_types_allowed=True,
        ser_json_inf_nan="constants",
    )


def refuse_non_number(value: Any) -> Any:
    """A pydantic before-validator where a number is expected: refuse a boolean (also a
    0-d boolean array of the binary encoding) and a string (pydantic would read
    ``true`` as 1 and ``"0.5"`` as 0.5)."""
    if isinstance(value, (bool, np.bool_)) or (isinstance(value, np.ndarray)
                                               and value.dtype.kind == "b"):
        raise ValueError(f"expected a number, got the boolean {str(value).lower()}")
    if isinstance(value, (str, bytes)):
        raise ValueError(f"expected a number, got the string {value!r}")
    return value


def require_bool(value: Any) -> Any:
    """A pydantic before-validator where a boolean is expected: refuse numbers and
    strings (pydantic would read ``1`` and ``"yes"`` as true)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ValueError(f"expected true or false, got {value!r}")


#: A float field that refuses JSON booleans (pydantic would read ``true`` as 1.0).
Real = Annotated[float, BeforeValidator(refuse_non_number)]
#: An int field that refuses JSON booleans (pydantic would read ``true`` as 1).
Integer = Annotated[int, BeforeValidator(refuse_non_number)]
#: A bool field that takes only ``true``/``false``.
Flag = Annotated[bool, BeforeValidator(require_bool)]
#: The version 1 of a library record (``true`` refused: it equals 1 in Python).
RecordVersion = Annotated[Literal[1], BeforeValidator(refuse_non_number)]

_ModelT = TypeVar("_ModelT", bound=BaseModel)
_set_attribute = object.__setattr__


def construct(cls: type[_ModelT], **values: Any) -> _ModelT:
    """A ``cls`` from trusted, already valid field values, without validation.

    What ``cls.model_construct(**values)`` builds for a model without aliases used,
    extras or private attributes (the service's reply models), in a quarter of its time
    (it looks up no aliases): every field must be given by its name (a missing one is a
    ``TypeError``, never a silent default). For library results only; the codec still
    refuses a non-finite value when the model is sent.
    """
    names = cls.__pydantic_fields__.keys()
    if values.keys() != names:
        missing = sorted(set(names) - values.keys())
        unknown = sorted(values.keys() - set(names))
        raise TypeError(f"construct({cls.__name__}): missing {missing}, unknown {unknown}")
    model = cls.__new__(cls)
    _set_attribute(model, "__dict__", values)
    _set_attribute(model, "__pydantic_fields_set__", set(values))
    _set_attribute(model, "__pydantic_extra__", None)
    _set_attribute(model, "__pydantic_private__", None)
    return model


def _numeric_array(value: Any) -> FloatArray:
    """``value`` (nested lists or an array) as float64, refusing what only converts:
    booleans, numeric strings and nulls (numpy would read ``true`` as 1.0, ``"0.5"`` as
    0.5 and ``null`` as NaN)."""
    try:
        raw = value if isinstance(value, np.ndarray) else np.asarray(value)
        kind = raw.dtype.kind
        if kind == "O":  # Python ints beyond int64, or a null / bool / str among numbers
            items = raw.ravel().tolist()
            odd = [x for x in items if type(x) not in (int, float)]
            if not odd:
                raw, kind = np.asarray(items, dtype=np.float64).reshape(raw.shape), "f"
            else:
                kind = ("b" if isinstance(odd[0], bool) else
                        "U" if isinstance(odd[0], (str, bytes)) else "O")
        if kind not in "fiu":
            got = {"b": "booleans", "U": "strings", "S": "strings", "O": "nulls or "
                   "objects"}.get(kind, f"{raw.dtype} values")
            raise ValueError(f"expected a numeric array, got {got}")
        return np.asarray(raw, dtype=np.float64)
    except (TypeError, OverflowError) as exc:
        raise ValueError("expected a numeric array (nested lists of numbers)") from exc
    except ValueError as exc:
        if str(exc).startswith("expected a numeric array"):
            raise
        raise ValueError("expected a numeric array (nested lists of numbers of one "
                         "shape)") from exc


def _validator(ndim: int | None) -> Any:
    def to_array(value: Any) -> FloatArray:
        if isinstance(value, (str, bytes, dict)) or value is None:
            raise ValueError(f"expected a numeric array, got {type(value).__name__}")
        if type(value) is np.ndarray and value.dtype == np.float64:
            arr = value  # what asarray would return, without its call overhead
        else:
            arr = _numeric_array(value)
        if ndim is not None and arr.ndim != ndim:
            raise ValueError(f"expected a {ndim}-d array, got shape {arr.shape}")
        if arr.size > MAX_ARRAY_ELEMENTS:
            raise ValueError(f"array of {arr.size} elements exceeds the limit "
                             f"{MAX_ARRAY_ELEMENTS}")
        if not np.isfinite(arr).all():
            raise ValueError("expected finite values, got NaN or inf")
        if arr is value and arr.flags.writeable:
            arr = arr.copy()  # never alias (and freeze) the caller's array
        arr.setflags(write=False)
        return arr

    return to_array


def array_serializer(arr: FloatArray, info: SerializationInfo) -> Any:
    """The array type's serializer: nested lists in JSON, the array itself in Python."""
    return arr.tolist() if info.mode_is_json() else arr


def _json_schema(ndim: int | None) -> dict[str, Any]:
    schema: dict[str, Any] = {"type": "number"}
    for _ in range(ndim if ndim is not None else 1):
        schema = {"type": "array", "items": schema}
    if ndim is None:
        schema = {"description": "numeric array (nested lists of any depth)"}
    return schema


def array_type(ndim: int | None = None) -> Any:
    """A float64 array field type of ``ndim`` dimensions (None: any), finite, read-only.

    In Python it is a numpy array; in JSON nested lists; in the binary encoding a raw
    little-endian buffer.
    """
    return Annotated[
        np.ndarray,
        PlainValidator(_validator(ndim)),
        PlainSerializer(array_serializer, when_used="always"),
        WithJsonSchema(_json_schema(ndim)),
    ]


#: (n,) float64 array.
Vector = array_type(1)
#: (n, m) float64 array.
Matrix = array_type(2)
#: (n, m, k) float64 array.
Array3 = array_type(3)


class RequestEnvelope(Model):
    """The envelope of a request; ``params`` is validated by the operation's model."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    schema_: int = Field(alias="schema", description="schema version (1)")
    id: str | None = Field(default=None, max_length=200, description="client request id")
    deadline_ms: Real | None = Field(
        default=None, gt=0, description="time budget [ms] from the server's receipt"
    )
    params: dict[str, Any] = Field(default_factory=dict, description="operation fields")


class ErrorBody(Model):
    """The ``error`` object of an error reply."""

    code: str
    message: str
    field: str | None = None
    retryable: bool | None = None
