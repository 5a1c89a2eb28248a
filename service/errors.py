"""The service's error codes and the exceptions that carry them.

Every reply of the service is either a result or an error with one of the codes in
:data:`ERROR_CODES`, a message, the request id and, for ``invalid_request``, the path of
the offending field (``"params.observations[0].value"``). The codes are part of the wire
protocol (schema version 1); clients branch on them, never on message text.

``invalid_request``
    The request could not be decoded or failed validation (malformed JSON or binary,
    wrong types, wrong shapes, NaN/inf, too large, unknown operation). ``field`` names it.
``unsupported_version``
    The message's ``schema`` version is not one this server speaks.
``infeasible``
    The request is well formed but has no solution (a solver found none).
``deadline_exceeded``
    The request's ``deadline_ms`` budget ran out before or while it was served.
``overloaded``
    The server's admission queue is full; retry later or on another server.
``internal``
    A crashed worker (the request may be retried: operations are idempotent), a bug, or
    a solver failing on the request's values; the last two carry ``"retryable": false``
    (the same request would fail again).
"""

from __future__ import annotations

from typing import Any, ClassVar

from promplan.errors import PromplanError

__all__ = [
    "ERROR_CODES",
    "RETRYABLE_CODES",
    "DeadlineExceeded",
    "Infeasible",
    "InternalError",
    "InvalidRequest",
    "Overloaded",
    "ServiceError",
    "UnsupportedVersion",
    "error_from_code",
]

#: The documented error codes (wire protocol, schema version 1).
ERROR_CODES: tuple[str, ...] = (
    "invalid_request",
    "unsupported_version",
    "infeasible",
    "deadline_exceeded",
    "overloaded",
    "internal",
)

#: Codes after which an idempotent request may be retried (on another server).
RETRYABLE_CODES: frozenset[str] = frozenset({"overloaded", "internal"})


class ServiceError(PromplanError):
    """An error reply of the service (raised by ops, carried on the wire, re-raised by clients).

    Parameters
    ----------
    message : str
        Human-readable explanation.
    field : str, optional
        Dotted path of the offending request field (``invalid_request``).
    request_id : str, optional
        The id of the request this error answers.
    server : str, optional
        Id of the server that produced the error.
    retryable : bool, optional
        Whether retrying the request may succeed; None: by its code
        (:data:`RETRYABLE_CODES`). An ``internal`` error from the request's own values
        (a solver failing on them, a bug they trigger) is ``False``: it would fail the
        same way again; a crashed worker's is retryable. Sent as the error object's
        ``retryable`` only when it differs from the code's default.
    """

    code: ClassVar[str] = "internal"

    def __init__(
        self,
        message: str,
        *,
        field: str | None = None,
        request_id: str | None = None,
        server: str | None = None,
        retryable: bool | None = None,
    ) -> None:
        self.message = message
        self.field = field
        self.request_id = request_id
        self.server = server
        self._retryable = retryable
        where = f" (field {field})" if field else ""
        super().__init__(f"{self.code}: {message}{where}")

    def to_dict(self) -> dict[str, Any]:
        """The ``error`` object of an error reply."""
        out: dict[str, Any] = {"code": self.code, "message": self.message}
        if self.field is not None:
            out["field"] = self.field
        if self.retryable != (self.code in RETRYABLE_CODES):
            out["retryable"] = self.retryable
        return out

    @property
    def retryable(self) -> bool:
        """Whether an idempotent request failing with this error may be retried."""
        return self.code in RETRYABLE_CODES if self._retryable is None else self._retryable


class InvalidRequest(ServiceError, ValueError):
    """The request is malformed or fails validation; ``field`` names the offending field.

    Also a ``ValueError``, as :class:`~promplan.errors.InvalidInputError` (and pydantic's
    ``ValidationError``, which the in-process ``operations.call`` raised before)."""

    code = "invalid_request"


class UnsupportedVersion(ServiceError):
    """The message's schema version is unknown to this server."""

    code = "unsupported_version"


class Infeasible(ServiceError):
    """The request is valid but has no solution."""

    code = "infeasible"


class DeadlineExceeded(ServiceError):
    """The request's deadline passed before or while it was served."""

    code = "deadline_exceeded"


class Overloaded(ServiceError):
    """The server's admission queue is full."""

    code = "overloaded"


class InternalError(ServiceError):
    """A server bug or a crashed worker."""

    code = "internal"


_BY_CODE: dict[str, type[ServiceError]] = {
    cls.code: cls
    for cls in (InvalidRequest, UnsupportedVersion, Infeasible, DeadlineExceeded, Overloaded,
                InternalError)
}


def error_from_code(
    code: str,
    message: str,
    *,
    field: str | None = None,
    request_id: str | None = None,
    server: str | None = None,
    retryable: bool | None = None,
) -> ServiceError:
    """Rebuild the :class:`ServiceError` subclass of a wire error (unknown codes -> internal;
    ``retryable`` the error object's, when it has a boolean one)."""
    cls = _BY_CODE.get(code, InternalError)
    if cls is InternalError and code != "internal":
        message = f"[{code}] {message}"
    return cls(message, field=field, request_id=request_id, server=server,
               retryable=retryable if isinstance(retryable, bool) else None)
