"""Serve one encoded request: bytes in, bytes out, every failure an error reply.

This is the transport-free core that worker processes (and inline operations on the
server's dispatch thread) run: decode, check the schema version and the envelope,
validate the operation's params, check the deadline, call the operation, encode the
reply. Nothing raises out of :func:`serve_request`: every exception becomes an error
reply with a documented code (:mod:`promplan.service.errors`).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
from pydantic import BaseModel, ValidationError

from promplan.errors import (
    ConvergenceError,
    DeadlineReached,
    InvalidInputError,
    ModelError,
    NoSolutionFound,
    SceneError,
    SolverError,
)
from promplan.service.codec import (
    BINARY_ENCODING,
    JSON_ENCODING,
    EncodedValue,
    Format,
    NonFiniteValue,
    decode,
    encode,
    encode_message,
    encode_value,
)
from promplan.service.errors import (
    DeadlineExceeded,
    InternalError,
    InvalidRequest,
    ServiceError,
    UnsupportedVersion,
)
from promplan.service.operations import Context, Limits, Operation, get_operation
from promplan.service.reuse import JSON_DECODED
from promplan.service.schemas import (
    SCHEMA_VERSION,
    SUPPORTED_VERSIONS,
    RequestEnvelope,
    construct,
)

__all__ = [
    "Reply",
    "encode_error",
    "field_path",
    "peek_deadline",
    "peek_request_id",
    "reply_error",
    "serve_inline",
    "serve_request",
    "service_error_from",
]


class Reply(NamedTuple):
    """An encoded reply: ``ok`` (result) or not (error reply), payload and Zenoh encoding;
    ``error`` is ``"<code>: <message>"`` of an error reply (for the server's log)."""

    ok: bool
    payload: bytes
    encoding: str
    error: str | None = None


#: Location parts pydantic adds for the member of a union (``noise: float | Matrix``).
_UNION_TAGS = frozenset({"float", "int", "str", "bool", "none", "list", "dict", "tuple"})


def field_path(loc: Sequence[int | str], prefix: str = "params") -> str:
    """Dotted path of a pydantic error location: ``('obs', 0, 'value') -> params.obs[0].value``.

    The union member pydantic names in a location (``float``,
    ``function-before[refuse_non_number(), float]``) is left out: the path names the field."""
    out = prefix
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in _UNION_TAGS or not part.isidentifier():
            continue
        else:
            out += f".{part}" if out else part
    return out


def service_error_from(exc: BaseException, prefix: str = "params") -> ServiceError:
    """Map any exception to the :class:`ServiceError` reported on the wire."""
    if isinstance(exc, ServiceError):
        return exc
    if isinstance(exc, ValidationError):
        errors = exc.errors(include_url=False)
        first = errors[0]
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        return InvalidRequest(f"{first['msg']}{more}", field=field_path(first["loc"], prefix))
    if isinstance(exc, InvalidInputError):
        return InvalidRequest(str(exc), field=f"{prefix}.{exc.argument}")
    if isinstance(exc, SceneError):  # (a field already rooted at the scene keeps its root)
        root = "" if exc.field.startswith("scene.") else "scene."
        return InvalidRequest(str(exc), field=f"{prefix}.{root}{exc.field}")
    if isinstance(exc, ModelError):
        return InvalidRequest(str(exc), field=prefix)
    if isinstance(exc, DeadlineReached):
        return DeadlineExceeded(str(exc))
    if isinstance(exc, (NoSolutionFound, ConvergenceError)):
        from promplan.service.errors import Infeasible

        return Infeasible(str(exc))
    if isinstance(exc, SolverError):  # (the same values would fail the same way again)
        return InternalError(f"solver failure: {exc}", retryable=False)
    return InternalError(f"{type(exc).__name__}: {exc}", retryable=False)


def _envelope(request_id: str | None, operation: str, server_id: str) -> dict[str, Any]:
    return {"schema": SCHEMA_VERSION, "id": request_id, "operation": operation,
            "server": server_id}


def _encoding(fmt: Format) -> str:
    return BINARY_ENCODING if fmt == "binary" else JSON_ENCODING


def encode_error(error: ServiceError, operation: str, server_id: str,
                 fmt: Format = "json") -> Reply:
    """The error reply of ``error`` (its ``request_id`` echoed)."""
    message = _envelope(error.request_id, operation, server_id)
    message["error"] = error.to_dict()
    return Reply(False, encode(message, fmt), _encoding(fmt), str(error))


def peek_request_id(payload: bytes, fmt: Format) -> str | None:
    """Best-effort request id of an encoded request (None if it cannot be read)."""
    try:
        doc = decode(payload, fmt)
    except Exception:
        return None
    return _echoable_id(doc.get("id")) if isinstance(doc, dict) else None


def _budget_ms(deadline_ms: float | None, limits: Limits) -> float:
    """The time budget [ms] a request gets: its own ``deadline_ms`` or the server's
    default, at most the server's maximum."""
    wanted = limits.default_deadline_ms if deadline_ms is None else deadline_ms
    return min(wanted, limits.max_deadline_ms)


def peek_deadline(payload: bytes, fmt: Format, received_at: float,
                  limits: Limits) -> tuple[float | None, str | None]:
    """Best-effort absolute deadline (``time.time()`` [s]) and request id of an encoded
    request, as serving it computes them (its ``deadline_ms``, else the server's
    default, at most the maximum, counted from ``received_at``). The deadline is None
    when the request cannot be read or its ``deadline_ms`` is invalid: serving it
    answers ``invalid_request`` then, whenever that happens."""
    if len(payload) > limits.max_request_bytes:
        return None, None
    try:
        doc = decode(payload, fmt)
    except Exception:
        return None, None
    if not isinstance(doc, dict):
        return None, None
    rid = _echoable_id(doc.get("id"))
    deadline = doc.get("deadline_ms")
    if not _plain_deadline(deadline):
        return None, rid
    return received_at + _budget_ms(deadline, limits) / 1e3, rid


def _echoable_id(rid: Any) -> str | None:
    """A request id to echo: a string of at most :data:`MAX_ID_LENGTH` characters (the
    envelope refuses longer ones; an error reply never echoes 100 kB back)."""
    return rid if isinstance(rid, str) and len(rid) <= MAX_ID_LENGTH else None


def _decode_envelope(payload: bytes, fmt: Format, limits: Limits) -> tuple[RequestEnvelope,
                                                                        str | None]:
    if len(payload) > limits.max_request_bytes:
        raise InvalidRequest(f"request of {len(payload)} bytes exceeds the limit "
                             f"{limits.max_request_bytes}", field="payload")
    doc = decode(payload, fmt)
    if not isinstance(doc, dict):
        raise InvalidRequest(f"request must be an object, got {type(doc).__name__}",
                             field="payload")
    rid = _echoable_id(doc.get("id"))
    if fmt == "binary" or ((b"true" in payload or b"false" in payload)
                           and _ARRAY_BOOLEAN.search(payload)):
        where = _boolean_in_array(doc, ())
        if where is not None:
            raise InvalidRequest("expected a number, got a boolean inside an array",
                                 field=field_path(where, prefix=""), request_id=rid)
    version = doc.get("schema")
    if version is None:
        raise InvalidRequest(f"missing schema version (send \"schema\": {SCHEMA_VERSION})",
                             field="schema", request_id=rid)
    if isinstance(version, bool) or not isinstance(version, int) or (
            version not in SUPPORTED_VERSIONS):
        raise UnsupportedVersion(f"schema version {version!r} is not supported; supported: "
                                 f"{sorted(SUPPORTED_VERSIONS)}", field="schema",
                                 request_id=rid)
    fast = _fast_envelope(doc)
    if fast is not None:
        return fast, rid
    try:
        envelope = RequestEnvelope.model_validate(doc)
    except ValidationError as exc:
        err = service_error_from(exc, prefix="")
        err.request_id = rid
        raise err from exc
    return envelope, rid


#: A JSON boolean as an array element (``[true``, ``, false``): numpy would read an array
#: mixing it with numbers as 1.0 / 0.0. (A match inside a string only costs a walk.)
_ARRAY_BOOLEAN = re.compile(rb"[\[,]\s*(?:true|false)\b")


def _boolean_in_array(node: Any, path: tuple[int | str, ...]) -> tuple[int | str, ...] | None:
    """Location of the first boolean that is an element of a list (no request field is
    a list of booleans), or None."""
    if isinstance(node, dict):
        for key, value in node.items():
            if isinstance(value, (dict, list)):
                found = _boolean_in_array(value, (*path, str(key)))
                if found is not None:
                    return found
    elif isinstance(node, list):
        for i, value in enumerate(node):
            if isinstance(value, bool):
                return (*path, i)
            if isinstance(value, (dict, list)):
                found = _boolean_in_array(value, (*path, i))
                if found is not None:
                    return found
    return None


#: Longest request id accepted (and echoed).
MAX_ID_LENGTH = 200

_ENVELOPE_KEYS = frozenset({"schema", "id", "deadline_ms", "params"})


def _plain_deadline(deadline: Any) -> bool:
    """``deadline_ms`` is null or a finite positive number (the model's rule)."""
    return deadline is None or (type(deadline) in (float, int) and
                                0 < deadline < 1e300 and math.isfinite(deadline))


def _fast_envelope(doc: dict[str, Any]) -> RequestEnvelope | None:
    """The envelope of a plainly valid request without running pydantic (None: let
    :class:`RequestEnvelope` validate, and report, the rest). Accepts exactly what the
    model accepts on this path: known keys, ``id`` a short str or null, ``deadline_ms``
    a finite positive number or null, ``params`` an object."""
    if not _ENVELOPE_KEYS.issuperset(doc):
        return None
    rid = doc.get("id")
    if rid is not None and not (type(rid) is str and len(rid) <= MAX_ID_LENGTH):
        return None
    deadline = doc.get("deadline_ms")
    if not _plain_deadline(deadline):
        return None
    params = doc.get("params", {})
    if type(params) is not dict or not all(type(k) is str for k in params):
        return None
    return construct(
        RequestEnvelope, schema_=doc["schema"], id=rid,
        deadline_ms=None if deadline is None else float(deadline), params=params)


def run_operation(op: Operation, envelope: RequestEnvelope, context: Context) -> dict[str, Any]:
    """Validate ``envelope.params`` for ``op``, run it, return the reply as a plain dict."""
    context.check_deadline("start")
    request = op.request.model_validate(envelope.params)
    reply = op.func(request, context)
    return reply.model_dump(mode="python")


#: Encoded results of ``constant`` operations by (operation, server id, limits, format).
_CONSTANT: dict[tuple[str, str, Limits, Format], EncodedValue] = {}


def _constant_result(op: Operation, request: BaseModel, context: Context,
                     fmt: Format) -> EncodedValue:
    """The encoded result of a ``constant`` operation: computed once per server and
    format (it depends on nothing else)."""
    key = (op.name, context.server_id, context.limits, fmt)
    cached = _CONSTANT.get(key)
    if cached is None:
        cached = encode_value(op.func(request, context), fmt)
        if len(_CONSTANT) >= 64:
            _CONSTANT.clear()
        _CONSTANT[key] = cached
    return cached


class _Offload(Exception):
    """Raised on a dispatch thread: the request's cost needs a worker process."""


def _run_encoded(op: Operation, envelope: RequestEnvelope, context: Context,
                 fmt: Format, inline: bool = False) -> EncodedValue:
    """:func:`run_operation`, the result encoded in ``fmt`` (reused for constant ones).

    With ``inline`` (a dispatch thread), a request whose ``op.cost`` exceeds
    ``Limits.inline_cost`` raises :class:`_Offload` before any work.
    """
    context.check_deadline("start")
    request = op.request.model_validate(
        envelope.params, context=JSON_DECODED if fmt == "json" else None)
    if op.constant:
        return _constant_result(op, request, context, fmt)
    if inline and op.cost is not None and op.cost(request) > context.limits.inline_cost:
        raise _Offload
    try:
        # (float64 overflow and NaN are judged on the result: a non-finite one is an
        # invalid request, whether or not numpy warnings are errors in this process)
        with np.errstate(all="ignore"):
            reply = op.func(request, context)
    except ValidationError as exc:  # the operation's reply (never the request) failed
        raise reply_error(op.name, exc) from exc
    try:
        return encode_value(reply, fmt)
    except NonFiniteValue as exc:
        raise _non_finite_result(op.name) from exc
    except (TypeError, ValueError) as exc:
        raise InternalError(f"result could not be encoded: {exc}", retryable=False) from exc


def reply_error(operation: str, exc: ValidationError) -> ServiceError:
    """The error of an operation whose reply model failed validation: a result that
    overflowed float64 is an invalid request (rescale), anything else a bug."""
    if _non_finite_error(exc):
        return _non_finite_result(operation)
    return InternalError(f"{operation} built an invalid reply: "
                         f"{service_error_from(exc, prefix='result')}", retryable=False)


def _non_finite_error(exc: ValidationError) -> bool:
    """Whether a reply model failed only on NaN/inf values."""
    return all(e["type"] == "finite_number" or "finite" in str(e.get("msg", ""))
               for e in exc.errors(include_url=False))


def _non_finite_result(operation: str) -> InvalidRequest:
    """The error of a result that overflowed or underflowed float64 from finite inputs."""
    return InvalidRequest(f"{operation}'s result is not finite (NaN or inf): the request's "
                          "values are beyond what float64 arithmetic can carry (too large "
                          "or too small); rescale them", field="params")


def _serve(operation: str, payload: bytes, fmt: Format, received_at: float | None,
           server_id: str, limits: Limits | None, inline: bool,
           on_deadline: Callable[[float], None] | None = None) -> Reply | None:
    limits = limits or Limits()
    received_at = time.time() if received_at is None else received_at
    rid: str | None = None
    try:
        envelope, rid = _decode_envelope(payload, fmt, limits)
        op = get_operation(operation)
        budget = _budget_ms(envelope.deadline_ms, limits)
        context = Context(deadline=received_at + budget / 1e3, server_id=server_id,
                          limits=limits)
        if on_deadline is not None:
            on_deadline(received_at + budget / 1e3)
        result = _run_encoded(op, envelope, context, fmt, inline)
        head = _envelope(rid, operation, server_id)
        return Reply(True, encode_message(head, "result", result, fmt), _encoding(fmt))
    except _Offload:
        return None
    except Exception as exc:
        error = service_error_from(exc)
        if error.request_id is None:
            error.request_id = rid
        return encode_error(error, operation, server_id, fmt)


def serve_request(
    operation: str,
    payload: bytes,
    fmt: Format,
    *,
    received_at: float | None = None,
    server_id: str = "",
    limits: Limits | None = None,
    on_deadline: Callable[[float], None] | None = None,
) -> Reply:
    """Serve one encoded request; never raises.

    Parameters
    ----------
    operation : str
        The operation name (the key chunk after ``promplan/v1/``).
    payload : bytes
        The encoded request envelope.
    fmt : {"json", "binary"}
        Encoding of ``payload``; the reply uses the same.
    received_at : float, optional
        ``time.time()`` [s] of the query's receipt (the deadline counts from it).
    server_id : str
        Echoed in the reply.
    limits : Limits, optional
        The server's limits (size, default deadline).
    on_deadline : callable, optional
        Called with the request's absolute deadline (``time.time()`` [s]) once its
        envelope is decoded, before any work (a worker reports it to its server's guard).
    """
    reply = _serve(operation, payload, fmt, received_at, server_id, limits, inline=False,
                   on_deadline=on_deadline)
    if reply is None:  # (never: only inline serving offloads)
        raise RuntimeError("serve_request offloaded")
    return reply


def serve_inline(
    operation: str,
    payload: bytes,
    fmt: Format,
    *,
    received_at: float | None = None,
    server_id: str = "",
    limits: Limits | None = None,
) -> Reply | None:
    """:func:`serve_request` on a dispatch thread: None (nothing done but decoding and
    validation) when the request's cost (``Operation.cost``) exceeds
    ``Limits.inline_cost``, so the caller hands it to a worker process."""
    return _serve(operation, payload, fmt, received_at, server_id, limits, inline=True)
