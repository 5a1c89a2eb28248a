"""The Python client of the promplan service.

:class:`Client` discovers servers through their liveliness tokens, sends each request
to the server with the fewest of this client's requests outstanding (on its
worker-private key), retries idempotent requests on another server after a retryable
failure (no responder, ``overloaded``, ``internal``), and returns typed results (the
operation's reply model). Failures raise :class:`NoResponder`, :class:`Timeout` or the
:class:`~promplan.service.errors.ServiceError` subclass of the service's error code.

Example::

    with Client() as client:          # embedded default: the local server
        print(client.info().operations)
"""

from __future__ import annotations

import argparse
import itertools
import os
import random
import threading
import time
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import zenoh
from pydantic import BaseModel

from promplan.errors import PromplanError
from promplan.service.codec import (
    BINARY_ENCODING,
    JSON_ENCODING,
    Format,
    decode,
    encode_request,
)
from promplan.service.cpu_latency import CpuLatency, cpu_latency_from
from promplan.service.errors import ServiceError, error_from_code
from promplan.service.lifecycle import close_before_exit
from promplan.service.operations import get_operation, registry
from promplan.service.schemas import SCHEMA_VERSION, Model
from promplan.service.server import KEY_PREFIX, SERVERS_KEY, private_prefix
from promplan.validation import check_int, check_range

__all__ = [
    "Client",
    "ClientError",
    "NoResponder",
    "Timeout",
    "add_client_arguments",
    "client_from_args",
]

R = TypeVar("R", bound=BaseModel)

#: Zenoh encodings of the request formats, parsed once.
_ENCODINGS: dict[str, zenoh.Encoding] = {
    "json": zenoh.Encoding(JSON_ENCODING), "binary": zenoh.Encoding(BINARY_ENCODING)}

if TYPE_CHECKING:
    from promplan.service.operations.collision import CollisionReply
    from promplan.service.operations.constrained import ConstrainedReply
    from promplan.service.operations.contextual import ContextualFitReply
    from promplan.service.operations.plan import PlanReply
    from promplan.service.operations.policy_search import (
        ContextualRepsReply,
        DualRepsReply,
        Pi2Reply,
        RepsReply,
    )
    from promplan.service.operations.promp import (
        ConditionPrompReply,
        FitPrompReply,
        TrajectoryReply,
    )
    from promplan.service.operations.reduction import ReducedFitReply
    from promplan.service.operations.validation import ValidateReply


#: Default busy-poll time [s] of a lone request's reply (see :class:`Client`).
DEFAULT_POLL = 0.001


class ClientError(PromplanError):
    """A transport-level failure of a request (no service error code)."""

    retryable = True


class NoResponder(ClientError):
    """No reply at all: no server, an access-control denial, a refused TLS handshake or
    login (user/password), or a server that vanished."""


class Timeout(ClientError):
    """The request's time budget ran out before a reply arrived."""

    retryable = False


def _replies(handler: Any, poll: float) -> Iterator[zenoh.Reply]:
    """The replies of a ``get``: busy-polled for up to ``poll`` [s] (each empty poll
    yields the CPU and the GIL), then received blocking until the query is finalised."""
    if poll > 0:
        end = time.perf_counter() + poll
        while True:
            try:
                reply = handler.try_recv()
            except zenoh.ZError:  # empty and closed: the query is finalised
                return
            if reply is not None:
                yield reply
            elif time.perf_counter() < end:
                os.sched_yield()
            else:
                break
    yield from handler


#: Longest time budget of a request [s] (a finite deadline_ms; about 31 years).
MAX_TIMEOUT = 1e9


def _duration(name: str, value: Any) -> float:
    """A request time budget [s]: finite, > 0 and at most :data:`MAX_TIMEOUT`."""
    return check_range(name, value, 0.0, MAX_TIMEOUT, low_open=True)


class Client:
    """Client of the promplan service.

    Parameters
    ----------
    config : zenoh.Config | str | Path | None
        Zenoh configuration (a JSON5 file path) or None for the embedded default (a
        peer connecting to the local default server endpoint).
    session : zenoh.Session, optional
        Use this session instead of opening one (it is not closed by :meth:`close`).
    connect : list of str, optional
        Endpoints to connect to (overrides the configuration's).
    mode : {"peer", "client"}, optional
        Zenoh mode (overrides the configuration's; "client" to go through a router).
    timeout : float
        Default time budget per request [s] (sent to the server as ``deadline_ms``).
    encoding : {"json", "binary"}
        Wire encoding of requests (replies come in the same one).
    retries : int
        Extra attempts of an idempotent request after a retryable failure.
    discovery_timeout : float
        How long the first request waits for a server's liveliness token [s].
    poll : float
        How long [s] a request that is this client's only one in flight busy-polls for
        its reply (yielding the CPU to any other runnable thread) before it blocks; 0
        always blocks. A blocked thread's wake-up costs 0.1-0.25 ms a round trip on a
        VM whose idle vCPUs halt; polling costs at most this much CPU time a request.
    cpu_latency : {"off", "auto", "burst", "hold"} or CpuLatency
        A PM QoS CPU-latency request of this client's process, held while its requests
        flow (:mod:`promplan.service.cpu_latency`; system-wide): for a client on another
        machine than its servers (a server holds one for its own machine). Default
        ``"off"``.

    Every operation has a method (``client.condition_promp(promp=..., observations=...)``)
    taking the request model positionally or its fields as keywords, plus ``timeout=``
    [s]; it returns the operation's reply model. :meth:`call` reaches any operation by
    name.
    """

    def __init__(self, config: zenoh.Config | str | Path | None = None, *,
                 session: zenoh.Session | None = None, connect: list[str] | None = None,
                 mode: str | None = None, timeout: float = 30.0, encoding: Format = "json",
                 retries: int = 3, discovery_timeout: float = 2.0,
                 poll: float = DEFAULT_POLL, cpu_latency: str | CpuLatency = "off") -> None:
        from promplan.service.config import client_config

        if encoding not in ("json", "binary"):
            raise ClientError(f"encoding must be 'json' or 'binary', got {encoding!r}")
        timeout = _duration("timeout", timeout)
        discovery_timeout = check_range("discovery_timeout", discovery_timeout, 0.0, 1e9)
        retries = check_int("retries", retries, 0)
        if not poll >= 0:
            raise ClientError(f"poll must be a duration >= 0 [s], got {poll!r}")
        if session is None:
            conf = config if isinstance(config, zenoh.Config) else client_config(
                config, connect=connect, mode=mode)
            self.cpu_latency = cpu_latency_from(cpu_latency)
            try:
                session = zenoh.open(conf)
            except zenoh.ZError as exc:
                self.cpu_latency.close()
                raise ClientError(f"cannot open the Zenoh session: {exc}") from exc
            self._owns_session = True
        else:
            self.cpu_latency = cpu_latency_from(cpu_latency)
            self._owns_session = False
        self.session = session
        self.timeout = timeout
        self.format: Format = encoding
        self.retries = retries
        self.discovery_timeout = discovery_timeout
        self.poll = float(poll)
        self._in_flight = 0
        self._lock = threading.Condition()
        self._servers: set[str] = set()
        self._outstanding: dict[str, int] = {}
        self._counter = itertools.count()
        self._prefix = uuid.uuid4().hex[:8]
        self._closed = False
        try:
            self._subscriber = session.liveliness().declare_subscriber(
                f"{SERVERS_KEY}/*", self._on_token, history=True)
        except BaseException:
            self.cpu_latency.close()
            raise
        close_before_exit(self)  # its callback thread would block the interpreter's exit

    # -- discovery --------------------------------------------------------------------

    def _on_token(self, sample: zenoh.Sample) -> None:
        server = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._servers.add(server)
                self._outstanding.setdefault(server, 0)
            else:
                self._servers.discard(server)
            self._lock.notify_all()

    def servers(self, wait: float = 0.0) -> list[str]:
        """Ids of the servers currently alive (waits up to ``wait`` s for a first one)."""
        with self._lock:
            if not self._servers and wait > 0:
                self._lock.wait_for(lambda: bool(self._servers), timeout=wait)
            return sorted(self._servers)

    def outstanding(self) -> dict[str, int]:
        """This client's requests in flight per server."""
        with self._lock:
            return dict(self._outstanding)

    def _choose(self, exclude: set[str]) -> str | None:
        with self._lock:
            if not self._servers:
                self._lock.wait_for(lambda: bool(self._servers),
                                    timeout=self.discovery_timeout)
            candidates = [s for s in self._servers if s not in exclude] or sorted(
                self._servers)
            if not candidates:
                return None
            least = min(self._outstanding.get(s, 0) for s in candidates)
            server = random.choice([s for s in candidates
                                    if self._outstanding.get(s, 0) == least])
            self._outstanding[server] = self._outstanding.get(server, 0) + 1
            return server

    def _release(self, server: str | None) -> None:
        if server is None:
            return
        with self._lock:
            if server in self._outstanding:
                self._outstanding[server] = max(self._outstanding[server] - 1, 0)

    # -- requests ---------------------------------------------------------------------

    def _key(self, operation: str, server: str | None) -> str:
        return (f"{KEY_PREFIX}/{operation}" if server is None
                else f"{private_prefix(server)}/{operation}")

    def _once(self, operation: str, payload: bytes, server: str | None,
              timeout: float) -> dict[str, Any]:
        self.cpu_latency.touch()
        with self._lock:
            self._in_flight += 1
            lone = self._in_flight == 1
        try:
            replies = self.session.get(
                self._key(operation, server), payload=payload,
                encoding=_ENCODINGS[self.format],
                attachment=f"{timeout * 1e3:.3f}".encode(),  # the server's hang guard
                timeout=timeout)
            return self._read_replies(operation, server, timeout, _replies(
                replies, self.poll if lone else 0.0))
        finally:
            with self._lock:
                self._in_flight -= 1

    def _read_replies(self, operation: str, server: str | None, timeout: float,
                      replies: Iterator[zenoh.Reply]) -> dict[str, Any]:
        for reply in replies:
            if reply.ok is not None:
                doc = decode(reply.ok.payload.to_bytes(), self.format)
                if isinstance(doc, dict) and "result" in doc:
                    return doc
                raise ClientError(f"malformed reply from {server}: {str(doc)[:200]}")
            if reply.err is None:
                continue
            raw = reply.err.payload.to_bytes()
            try:
                doc = decode(raw, self.format)
            except ServiceError:
                doc = None
            if not isinstance(doc, dict) or not isinstance(doc.get("error"), dict):
                text = raw.decode(errors="replace")
                if text.strip().lower() == "timeout":
                    raise Timeout(f"{operation}: no reply within {timeout:.3g} s "
                                  f"(server {server or 'any'})")
                raise ClientError(f"{operation}: error reply without a promplan error "
                                  f"body: {text[:200]}")
            err = doc["error"]
            raise error_from_code(str(err.get("code")), str(err.get("message")),
                                  field=err.get("field"), request_id=doc.get("id"),
                                  server=doc.get("server"), retryable=err.get("retryable"))
        where = f"server {server}" if server else "any server"
        raise NoResponder(f"{operation}: no reply from {where} (no server running, an "
                          "access-control denial, a refused TLS handshake or login, or the "
                          "server went away)")

    def request_raw(self, operation: str, params: BaseModel | Mapping[str, Any], *,
                    timeout: float | None = None, request_id: str | None = None,
                    server: str | None = None) -> dict[str, Any]:
        """Send one request; return the reply envelope (``result`` still a plain dict).

        ``server`` pins a server id (no retries elsewhere). Raises :class:`NoResponder`,
        :class:`Timeout` or a :class:`ServiceError` subclass.
        """
        if self._closed:
            raise ClientError("the client is closed")
        budget = self.timeout if timeout is None else _duration("timeout", timeout)
        body: Any  # a schema model is encoded as it is (the codec reads its fields)
        if isinstance(params, Model):
            body = params
        elif isinstance(params, BaseModel):
            body = params.model_dump(mode="python")
        else:
            body = dict(params)
        rid = request_id or f"{self._prefix}-{next(self._counter)}"
        try:
            idempotent = get_operation(operation).idempotent
        except ServiceError:
            idempotent = False  # unknown here: let the server answer
        end = time.monotonic() + budget
        tried: set[str] = set()
        attempts = 1 + (self.retries if idempotent and server is None else 0)
        last: Exception | None = None
        for attempt in range(attempts):
            left = end - time.monotonic()
            if left <= 0:
                break
            chosen = server if server is not None else self._choose(tried)
            try:
                payload = encode_request({"schema": SCHEMA_VERSION, "id": rid,
                                          "deadline_ms": left * 1e3, "params": body},
                                         self.format, request_id=rid)
                return self._once(operation, payload, chosen, left)
            except (ServiceError, ClientError) as exc:
                if not getattr(exc, "retryable", False) or attempt == attempts - 1:
                    raise
                if isinstance(exc, NoResponder) and chosen is None:
                    raise  # discovery already waited and found no server: do not retry
                last = exc
                if chosen is not None:
                    tried.add(chosen)
                time.sleep(min(0.05 * 2 ** attempt, max(end - time.monotonic(), 0), 0.5))
            finally:
                if server is None:
                    self._release(chosen)
        if last is not None:
            raise last
        raise Timeout(f"{operation}: time budget of {budget:.3g} s spent")

    def send_envelope(self, operation: str, envelope: Mapping[str, Any], *,
                      timeout: float | None = None,
                      server: str | None = None) -> dict[str, Any]:
        """Send a whole request envelope once, exactly as it is, and return the reply
        envelope (``result`` a plain dict).

        Its schema version, id and deadline are the server's to judge (an unsupported
        schema comes back as ``unsupported_version``); nothing is retried. The server is
        ``server`` or the one with the fewest of this client's requests outstanding.
        Raises :class:`NoResponder`, :class:`Timeout` or a :class:`ServiceError`
        subclass, as :meth:`request_raw`.
        """
        if self._closed:
            raise ClientError("the client is closed")
        budget = self.timeout if timeout is None else _duration("timeout", timeout)
        chosen = server if server is not None else self._choose(set())
        try:
            rid = envelope.get("id")
            payload = encode_request(dict(envelope), self.format,
                                     request_id=rid if isinstance(rid, str) else None)
            return self._once(operation, payload, chosen, budget)
        finally:
            if server is None:
                self._release(chosen)

    def request(self, operation: str, params: BaseModel | Mapping[str, Any] | None = None,
                *, timeout: float | None = None, request_id: str | None = None,
                server: str | None = None) -> BaseModel:
        """Send one request and return the operation's typed reply model."""
        op = get_operation(operation)
        doc = self.request_raw(operation, params if params is not None else {},
                               timeout=timeout, request_id=request_id, server=server)
        return op.reply.model_validate(doc["result"])

    def _op(self, operation: str, request: BaseModel | None, fields: dict[str, Any]) -> Any:
        timeout = fields.pop("timeout", None)
        return self._typed(operation, get_operation(operation).reply, request, fields, timeout)

    def _typed(self, operation: str, cls: type[R], request: BaseModel | None,
               fields: Mapping[str, Any], timeout: float | None) -> R:
        params: BaseModel | Mapping[str, Any] = request if request is not None else fields
        reply = self.request(operation, params, timeout=timeout)
        if not isinstance(reply, cls):
            raise ClientError(f"{operation} returned {type(reply).__name__}, expected "
                              f"{cls.__name__}")
        return reply

    # -- one method per operation ----------------------------------------------------

    def operations(self) -> list[str]:
        """Operations this client knows (the server's list: :meth:`info`)."""
        return sorted(registry())

    def info(self, *, timeout: float | None = None, server: str | None = None) -> Any:
        """``info``: version, operations, robots and limits of a server (InfoReply)."""
        from promplan.service.operations.info import InfoReply

        doc = self.request_raw("info", {}, timeout=timeout, server=server)
        return InfoReply.model_validate(doc["result"])

    def condition_gaussian(self, request: BaseModel | None = None, *,
                           timeout: float | None = None, **fields: Any) -> Any:
        """``condition_gaussian`` (ConditionGaussianRequest -> ConditionGaussianReply)."""
        from promplan.service.operations.gaussian import ConditionGaussianReply

        return self._typed("condition_gaussian", ConditionGaussianReply, request, fields,
                           timeout)

    def fit_promp(self, request: BaseModel | None = None, /,
                  **fields: Any) -> FitPrompReply:
        """``fit_promp``: fit a ProMP to demonstrations."""
        return self._op("fit_promp", request, fields)

    def condition_promp(self, request: BaseModel | None = None, /,
                        **fields: Any) -> ConditionPrompReply:
        """``condition_promp``: condition a ProMP on via-points."""
        return self._op("condition_promp", request, fields)

    def promp_trajectory(self, request: BaseModel | None = None, /,
                         **fields: Any) -> TrajectoryReply:
        """``promp_trajectory``: mean, std and samples of a ProMP."""
        return self._op("promp_trajectory", request, fields)

    def fit_contextual_promp(self, request: BaseModel | None = None, /,
                             **fields: Any) -> ContextualFitReply:
        """``fit_contextual_promp``: fit p(w, s) to demonstrations paired with contexts."""
        return self._op("fit_contextual_promp", request, fields)

    def condition_contextual_promp(self, request: BaseModel | None = None, /,
                                   **fields: Any) -> ConditionPrompReply:
        """``condition_contextual_promp``: the ProMP of a new context (+ via-points)."""
        return self._op("condition_contextual_promp", request, fields)

    def fit_reduced_promp(self, request: BaseModel | None = None, /,
                          **fields: Any) -> ReducedFitReply:
        """``fit_reduced_promp``: fit a latent (parameter-space) ProMP."""
        return self._op("fit_reduced_promp", request, fields)

    def fit_joint_space_promp(self, request: BaseModel | None = None, /,
                              **fields: Any) -> ReducedFitReply:
        """``fit_joint_space_promp``: fit a joint-space (synergy) ProMP."""
        return self._op("fit_joint_space_promp", request, fields)

    def reps(self, request: BaseModel | None = None, /,
             **fields: Any) -> RepsReply:
        """``reps``: episodic REPS weights, eta, KL."""
        return self._op("reps", request, fields)

    def contextual_reps(self, request: BaseModel | None = None, /,
                        **fields: Any) -> ContextualRepsReply:
        """``contextual_reps``: contextual REPS."""
        return self._op("contextual_reps", request, fields)

    def dual_reps(self, request: BaseModel | None = None, /,
                  **fields: Any) -> DualRepsReply:
        """``dual_reps``: Dual REPS."""
        return self._op("dual_reps", request, fields)

    def pi2(self, request: BaseModel | None = None, /,
            **fields: Any) -> Pi2Reply:
        """``pi2``: PI2 weights."""
        return self._op("pi2", request, fields)

    def check_collision(self, request: BaseModel | None = None, /,
                        **fields: Any) -> CollisionReply:
        """``check_collision``: collision check of a trajectory."""
        return self._op("check_collision", request, fields)

    def validate(self, request: BaseModel | None = None, /,
                 **fields: Any) -> ValidateReply:
        """``validate``: MuJoCo validation of a trajectory."""
        return self._op("validate", request, fields)

    def condition_constrained(self, request: BaseModel | None = None, /,
                              **fields: Any) -> ConstrainedReply:
        """``condition_constrained``: constrained conditioning."""
        return self._op("condition_constrained", request, fields)

    def plan(self, request: BaseModel | None = None, /,
             **fields: Any) -> PlanReply:
        """``plan``: the whole pipeline."""
        return self._op("plan", request, fields)

    def call(self, operation: str, request: BaseModel | None = None, *,
             timeout: float | None = None, **fields: Any) -> Any:
        """Any registered operation by name, typed result (see :meth:`operations`)."""
        op = get_operation(operation)
        return self._typed(operation, op.reply, request, fields, timeout)

    def close(self) -> None:
        """Undeclare the discovery subscriber and close the session if this client owns it."""
        if self._closed:
            return
        self._closed = True
        self._subscriber.undeclare()
        self.cpu_latency.close()
        if self._owns_session:
            self.session.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def add_client_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--config``, ``--connect``, ``--timeout`` and ``--binary`` to a subcommand."""
    parser.add_argument("--config", help="Zenoh JSON5 configuration file of the client "
                        "(default: connect to the local default server)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable)")
    parser.add_argument("--timeout", type=float, default=30.0,
                        help="time budget per request in seconds (default 30)")
    parser.add_argument("--binary", action="store_true",
                        help="binary encoding (raw array buffers) instead of JSON")


def client_from_args(args: argparse.Namespace) -> Client:
    """A :class:`Client` from the options of :func:`add_client_arguments`."""
    return Client(args.config, connect=args.connect, timeout=args.timeout,
                  encoding="binary" if args.binary else "json")
