"""The registry of service operations: the embedding API.

Each capability is one small module of this package defining ``OPERATIONS``, a tuple of
:class:`Operation`: a name, a request model, a reply model and a plain function
``func(request, context) -> reply`` that needs no Zenoh. A module whose library has not
landed (its import of ``promplan.solvers...`` / ``promplan.geometry...`` fails) is simply
not registered; :func:`unavailable` says why.

Embedding without Zenoh::

    from promplan.service.operations import call
    reply = call("info", {})

Adding an operation: write ``promplan/service/operations/<capability>.py`` with request
and reply models (subclasses of :class:`promplan.service.schemas.Model`), the function,
and ``OPERATIONS = (Operation("name", "summary", Request, Reply, func),)``; then add the
module name to :data:`MODULES`. The server, the clients, ``promplan call`` and ``info``
pick it up.
"""

from __future__ import annotations

import importlib
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from promplan.deadline import Deadline
from promplan.service.errors import DeadlineExceeded, InvalidRequest

__all__ = [
    "MODULES",
    "MODULE_OF",
    "Context",
    "Limits",
    "Operation",
    "call",
    "get_operation",
    "registry",
    "unavailable",
]

#: Capability modules, in the order ``info`` lists them.
MODULES: tuple[str, ...] = (
    "info",
    "gaussian",
    "promp",
    "contextual",
    "reduction",
    "policy_search",
    "collision",
    "validation",
    "constrained",
    "plan",
)


@dataclass(frozen=True)
class Limits:
    """Limits a server enforces (reported by ``info``)."""

    max_request_bytes: int = 16 * 1024 * 1024
    max_array_elements: int = 4_000_000
    max_queue: int = 64
    workers: int = 1
    default_deadline_ms: float = 60_000.0
    max_deadline_ms: float = 600_000.0
    inline_bytes: int = 65_536
    inline_cost: float = 2e7

    def __post_init__(self) -> None:
        for name, low in (("max_request_bytes", 1), ("max_array_elements", 1),
                          ("max_queue", 1), ("workers", 1), ("inline_bytes", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise InvalidRequest(f"limit {name} must be an int >= {low}, got {value!r}",
                                     field=name)
        for name in ("default_deadline_ms", "max_deadline_ms", "inline_cost"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0 and value == value):
                raise InvalidRequest(f"limit {name} must be a number >= 0, got {value!r}",
                                     field=name)
        if not self.default_deadline_ms > 0 or not self.max_deadline_ms > 0:
            raise InvalidRequest("limit deadlines must be > 0 ms, got default "
                                 f"{self.default_deadline_ms!r}, max "
                                 f"{self.max_deadline_ms!r}", field="default_deadline_ms")


@dataclass(frozen=True)
class Context:
    """What an operation knows about the request it serves.

    Attributes
    ----------
    deadline : float or None
        Absolute ``time.time()`` [s] after which the work is useless (None: none).
    server_id : str
        Id of the serving server ("" when embedded).
    limits : Limits
        The serving server's limits.
    """

    deadline: float | None = None
    server_id: str = ""
    limits: Limits = field(default_factory=Limits)

    def remaining(self) -> float | None:
        """Seconds left before the deadline (None without one)."""
        return None if self.deadline is None else self.deadline - time.time()

    @property
    def solver_deadline(self) -> Deadline | None:
        """The deadline as the library's solvers take it (``deadline=``; None: none)."""
        return None if self.deadline is None else Deadline(self.deadline)

    def check_deadline(self, stage: str = "") -> None:
        """Raise :class:`DeadlineExceeded` if the deadline has passed."""
        left = self.remaining()
        if left is not None and left <= 0:
            where = f" at {stage}" if stage else ""
            raise DeadlineExceeded(f"deadline passed{where} ({-left * 1e3:.1f} ms late)")


@dataclass(frozen=True)
class Operation:
    """One service operation.

    Attributes
    ----------
    name : str
        Key chunk: the operation is served on ``promplan/v1/<name>``.
    summary : str
        One line for ``info`` and ``promplan call --help``.
    request, reply : type of pydantic model
        Schemas of ``params`` and of ``result``.
    func : callable
        ``func(request, context) -> reply``: the library call.
    idempotent : bool
        Safe to retry on another server (all pure computations are).
    inline : bool
        Cheap and solver-free: always served on the server's dispatch threads.
    light : bool
        Bounded-cost numpy work (conditioning, the policy-search duals): served on the
        dispatch threads when the request is at most ``Limits.inline_bytes`` long,
        saving the hop to a worker process; larger requests go to the workers.
    constant : bool
        The reply depends only on the server (its id and limits), never on the request
        (``info``): the server encodes it once per format and reuses the bytes.
    cost : callable, optional
        ``cost(request) -> float``: the work of a validated request of a ``light``
        operation whose cost a small payload does not bound (``n_steps``, ``n_samples``),
        in multiply-adds. Above ``Limits.inline_cost`` the request goes to a worker
        process (deadline-guarded, replaceable) instead of a dispatch thread.
    """

    name: str
    summary: str
    request: type[BaseModel]
    reply: type[BaseModel]
    func: Callable[[Any, Context], BaseModel]
    idempotent: bool = True
    inline: bool = False
    light: bool = False
    constant: bool = False
    cost: Callable[[Any], float] | None = None


_REGISTRY: dict[str, Operation] = {}
_UNAVAILABLE: dict[str, str] = {}
_LOADED = False


#: The module of each operation, so one operation is found without importing every
#: capability (MuJoCo, Pinocchio): a client's first request, a light server path.
#: A test checks it against the registry.
MODULE_OF: Mapping[str, str] = {
    "info": "info", "condition_gaussian": "gaussian", "fit_promp": "promp",
    "condition_promp": "promp", "promp_trajectory": "promp",
    "fit_contextual_promp": "contextual", "condition_contextual_promp": "contextual",
    "fit_reduced_promp": "reduction", "fit_joint_space_promp": "reduction",
    "reps": "policy_search", "contextual_reps": "policy_search",
    "dual_reps": "policy_search", "pi2": "policy_search", "check_collision": "collision",
    "validate": "validation", "condition_constrained": "constrained", "plan": "plan",
}
_IMPORTED: set[str] = set()
_IMPORT_LOCK = threading.RLock()
_BY_MODULE: dict[str, tuple[str, ...]] = {}


def _import(module: str) -> None:
    """Register the operations of capability ``module`` (once; a missing library marks
    it unavailable). Thread-safe: dispatch threads may look operations up at once."""
    with _IMPORT_LOCK:
        if module in _IMPORTED:
            return
        qualified = f"{__name__}.{module}"
        try:
            mod = importlib.import_module(qualified)
        except ImportError as exc:  # the capability's library has not landed
            missing = getattr(exc, "name", None) or ""
            if missing == qualified or missing.startswith("promplan.") or not missing:
                _UNAVAILABLE[module] = f"{type(exc).__name__}: {exc}"
                _IMPORTED.add(module)
                return
            raise
        ops = tuple(getattr(mod, "OPERATIONS", ()))
        for op in ops:
            _REGISTRY[op.name] = op
        _BY_MODULE[module] = tuple(op.name for op in ops)
        _IMPORTED.add(module)


def _load() -> None:
    global _LOADED
    if _LOADED:
        return
    for module in MODULES:
        _import(module)
    _LOADED = True


def registry() -> Mapping[str, Operation]:
    """The registered operations by name, in :data:`MODULES` order (loads the capability
    modules once)."""
    _load()
    return {name: _REGISTRY[name] for m in MODULES for name in _BY_MODULE.get(m, ())}


def unavailable() -> Mapping[str, str]:
    """Capability modules not registered, with the import error that kept them out."""
    _load()
    return dict(_UNAVAILABLE)


def get_operation(name: str) -> Operation:
    """The operation ``name``; unknown names raise :class:`InvalidRequest` listing valid ones.

    Imports only the operation's own capability module (:data:`MODULE_OF`)."""
    op = _REGISTRY.get(name)
    if op is None and name in MODULE_OF:
        _import(MODULE_OF[name])
        op = _REGISTRY.get(name)
    if op is None:
        _load()
        op = _REGISTRY.get(name)
    if op is None:
        raise InvalidRequest(
            f"unknown operation {name!r}; valid: {', '.join(sorted(_REGISTRY))}",
            field="operation"
        )
    return op


def call(name: str, params: BaseModel | Mapping[str, Any],
         context: Context | None = None) -> BaseModel:
    """Run operation ``name`` in-process (no Zenoh): validate ``params``, call, return the reply.

    Invalid ``params`` raise :class:`~promplan.service.errors.InvalidRequest` naming the
    field as a server would (``params.returns[1]``); library errors are promplan errors.
    """
    op = get_operation(name)
    if isinstance(params, op.request):
        request = params
    else:
        try:
            request = op.request.model_validate(params)
        except ValidationError as exc:
            from promplan.service.dispatch import service_error_from

            raise service_error_from(exc) from exc
    try:
        with np.errstate(all="ignore"):  # (judged on the result, as the server does)
            return op.func(request, context or Context())
    except ValidationError as exc:  # the operation's reply (never the request) failed
        from promplan.service.dispatch import reply_error

        raise reply_error(name, exc) from exc
