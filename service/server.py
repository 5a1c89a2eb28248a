"""The Zenoh server: queryables, liveliness token, admission control, worker dispatch.

A server declares, on its session:

- ``promplan/v1/*`` with ``complete=True``: the public keys, one per operation
  (``promplan/v1/info``, ...), declared only while this server is the elected one
  (:mod:`promplan.service.election`: the lowest live server id), so a raw ``get`` from
  any Zenoh client is executed by one server and gets exactly one answer, whatever the
  topology (Zenoh's BEST_MATCHING picks one complete queryable per routing node only:
  with two routers both servers executed every query).
- ``promplan/v1/@<server-id>/*``: the worker-private keys of this server (a chunk
  starting with ``@`` is never matched by wildcards), for clients that pick servers.
- the liveliness token ``promplan/v1/servers/<server-id>``: discovery.

Queries arrive on a callback that admits them (it runs on Zenoh's thread, so it does
little work): while fewer than ``Limits.max_queue`` queries wait for a dispatch thread,
a query is queued for them; otherwise it gets an immediate ``overloaded``
error (Zenoh's own handler channels would block the session's network thread when full
instead). Dispatch threads answer inline operations (``info``) and small requests of
light operations (conditioning, policy-search duals: at most ``Limits.inline_bytes``)
right there, saving a process hop; the others are admitted into the bounded queue of the
worker process pool (:mod:`promplan.service.workers`; full: an immediate ``overloaded``
error). When nothing else is waiting, ``info`` and light requests of at most
:data:`TINY_BYTES` are answered on the callback thread itself (saving a thread wake-up,
~0.1-0.2 ms a round trip here; such requests cost well under a millisecond). Every query
is finalised.

Use :func:`serve` to open a session and serve, :func:`attach` to serve on a session
another part of the process owns.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import queue
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from promplan.errors import InvalidInputError
from promplan.service.codec import (
    BINARY_ENCODING,
    JSON_ENCODING,
    Format,
    encode_binary,
    format_from_encoding,
)
from promplan.service.config import server_config
from promplan.service.cpu_latency import CPU_LATENCY_MODES, CpuLatency, cpu_latency_from
from promplan.service.dispatch import (
    Reply,
    encode_error,
    peek_request_id,
    serve_inline,
    service_error_from,
)
from promplan.service.election import Election
from promplan.service.errors import (
    InvalidRequest,
    Overloaded,
    ServiceError,
    UnsupportedVersion,
)
from promplan.service.lifecycle import close_before_exit
from promplan.service.operations import Limits, registry
from promplan.service.workers import Job, WorkerPool, default_workers
from promplan.validation import check_choice

__all__ = [
    "KEY_PREFIX",
    "SERVERS_KEY",
    "Server",
    "attach",
    "private_prefix",
    "serve",
]

#: First chunk of every promplan key (the elected server answers strays under it).
ROOT_KEY = "promplan"
#: The key version this server serves.
KEY_VERSION = "v1"
#: Prefix of every public key.
KEY_PREFIX = f"{ROOT_KEY}/{KEY_VERSION}"
#: The public keys, as a key expression.
_PUBLIC = zenoh.KeyExpr(f"{KEY_PREFIX}/*")
#: Liveliness key expression of the servers (one token ``promplan/v1/servers/<id>`` each).
SERVERS_KEY = f"{KEY_PREFIX}/servers"
#: Dispatch threads (they serve inline operations and hand the rest to the workers).
INTAKE_THREADS = 4
#: Light requests up to this size are served on Zenoh's callback thread when idle.
TINY_BYTES = 4096
#: An empty query payload stands for this request (no params, current schema).
EMPTY_REQUEST = b'{"schema":1}'
#: The same in the binary encoding (the reply uses the query's encoding).
EMPTY_BINARY_REQUEST = encode_binary({"schema": 1})


#: Reply encodings, parsed once (a str passed to ``query.reply`` is parsed on every call).
_ENCODINGS: dict[str, zenoh.Encoding] = {e: zenoh.Encoding(e)
                                         for e in (JSON_ENCODING, BINARY_ENCODING)}


def _zenoh_encoding(encoding: str) -> zenoh.Encoding:
    cached = _ENCODINGS.get(encoding)
    return cached if cached is not None else zenoh.Encoding(encoding)


def _read_query(query: Any) -> tuple[str, str, Format, bytes]:
    """Key, operation (its last chunk), format and payload of a query (an empty payload
    stands for :data:`EMPTY_REQUEST`)."""
    key = str(query.key_expr)
    encoding = query.encoding
    fmt = format_from_encoding(str(encoding) if encoding is not None else None)
    payload_z = query.payload
    payload = payload_z.to_bytes() if payload_z is not None else b""
    if not payload:
        payload = EMPTY_REQUEST if fmt == "json" else EMPTY_BINARY_REQUEST
    return key, key.rsplit("/", 1)[-1], fmt, payload


def _respond(query: Any, reply: Reply) -> None:
    """Send ``reply`` for ``query`` (a result or an error reply) and finalise the query."""
    try:
        zenc = _zenoh_encoding(reply.encoding)
        if reply.ok:
            query.reply(query.key_expr, reply.payload, encoding=zenc)
        else:
            query.reply_err(reply.payload, encoding=zenc)
    finally:
        query.drop()


class _Queryables:
    """Queryables declared and undeclared together."""

    def __init__(self, queryables: list[Any]) -> None:
        self.queryables = queryables

    def undeclare(self) -> None:
        errors = []
        for queryable in self.queryables:
            try:
                queryable.undeclare()
            except Exception as exc:
                errors.append(exc)
        if errors:
            raise errors[0]


def stray_key_error(key: str, operations: list[str]) -> ServiceError:
    """The error of a query on a key under ``promplan/`` that is no public key: another
    key version (``unsupported_version``) or not one operation (``invalid_request``)."""
    chunks = key.split("/")
    valid = f"keys are {KEY_PREFIX}/<operation>, operations: " + ", ".join(operations)
    version = chunks[1] if len(chunks) > 1 else KEY_VERSION
    if version != KEY_VERSION and "*" not in version and "$" not in version:
        return UnsupportedVersion(f"key version {version!r} of {key!r} is not "
                                  f"served; supported: {KEY_VERSION}; {valid}",
                                  field="key")
    return InvalidRequest(f"the key must name one operation, got {key!r}; {valid}",
                          field="operation")


def private_prefix(server_id: str) -> str:
    """Key prefix of a server's worker-private keys: ``promplan/v1/@<server-id>``."""
    return f"{KEY_PREFIX}/@{server_id}"


def _stderr(message: str) -> None:
    print(f"promplan server: {message}", file=sys.stderr, flush=True)


class Server:
    """A promplan server on a Zenoh session.

    Parameters
    ----------
    session : zenoh.Session
        The session to declare on.
    workers : int, optional
        Worker processes (default: the core count).
    limits : Limits, optional
        Queue bound, request size limit, default deadline (``workers`` is overwritten).
    owns_session : bool
        Close the session on :meth:`close`.
    log : callable, optional
        Receives one-line events; default stderr.
    cpu_latency : {"off", "auto", "burst", "hold"} or CpuLatency
        When to hold a PM QoS CPU-latency request that keeps idle CPUs polling
        (:mod:`promplan.service.cpu_latency`; system-wide), or the request itself; it
        is released on :meth:`close`.
    """

    def __init__(self, session: zenoh.Session, *, workers: int | None = None,
                 limits: Limits | None = None, owns_session: bool = False,
                 log: Callable[[str], None] | None = None,
                 cpu_latency: str | CpuLatency = "off") -> None:
        n_workers = default_workers() if workers is None else int(workers)
        if n_workers < 1:
            raise InvalidRequest(f"workers must be >= 1, got {n_workers}", field="workers")
        self.limits = dataclasses.replace(limits or Limits(), workers=n_workers)
        self.session = session
        self.server_id = str(session.zid())
        self.owns_session = owns_session
        self.log = log or _stderr
        if not isinstance(cpu_latency, CpuLatency):  # (validated first, held below)
            check_choice("cpu_latency", cpu_latency, CPU_LATENCY_MODES)
        self.operations = registry()
        self.pool = WorkerPool(n_workers, self.server_id, self.limits, log=self.log)
        self.served = 0
        self.refused = 0
        self._closed = False
        self._declared: list[Any] = []
        self._backlog: queue.SimpleQueue[tuple[Any, float] | None] = queue.SimpleQueue()
        self._pending = 0  # queries in the backlog or being dispatched
        self._pending_lock = threading.Lock()
        self._threads = [threading.Thread(target=self._intake, name=f"promplan-intake-{i}",
                                          daemon=True) for i in range(INTAKE_THREADS)]
        for thread in self._threads:
            thread.start()
        # (held from here: the queryables' callbacks touch it; released if they fail)
        self.cpu_latency = cpu_latency_from(cpu_latency, self.log)
        try:
            self._declared.append(session.declare_queryable(
                f"{private_prefix(self.server_id)}/*", self._on_query, complete=True))
            self.token = session.liveliness().declare_token(
                f"{SERVERS_KEY}/{self.server_id}")
            self.election = Election(session, self.server_id, SERVERS_KEY,
                                     self._declare_public, self.log)
        except BaseException:
            self.cpu_latency.close()
            raise
        close_before_exit(self)  # the callback thread would block the interpreter's exit

    def _declare_public(self) -> _Queryables:
        """The elected server's queryables: the public keys, and every other key under
        ``promplan/`` (another version, several chunks), answered with an error."""
        return _Queryables([
            self.session.declare_queryable(f"{KEY_PREFIX}/*", self._on_query, complete=True),
            self.session.declare_queryable(f"{ROOT_KEY}/**", self._on_stray_query)])

    def _on_stray_query(self, query: Any) -> None:
        """Zenoh's callback for a key under ``promplan/`` that names no operation of this
        version: an error reply (a key the public queryable also matches is its alone)."""
        try:
            if _PUBLIC.intersects(query.key_expr):
                query.drop()  # (``promplan/**``, ``promplan/*/info``: the public ones answer)
                return
            self._refuse(query, stray_key_error(str(query.key_expr), sorted(self.operations)))
        except Exception as exc:  # never raise into Zenoh
            self.log(f"answering a query on {query.key_expr} failed: {exc}")
            query.drop()

    @property
    def worker_pids(self) -> list[int]:
        """Process ids of the current worker processes."""
        return self.pool.pids

    def _on_query(self, query: Any) -> None:
        """Zenoh's callback: queue the query, or refuse it at once if the backlog is full."""
        received_at = time.time()
        self.cpu_latency.touch()
        with self._pending_lock:  # waiting (not yet on a dispatch thread) <= max_queue
            full = self._pending >= max(self.limits.max_queue, 1) + INTAKE_THREADS
            if not full:
                self._pending += 1
        if not full:
            if self._pending == 1 and self._tiny(query):  # (a stale read only costs a hop)
                self._dispatch(query, received_at)  # nothing else waits: answer right here
                return
            self._backlog.put((query, received_at))
            return
        self.refused += 1
        try:
            self._refuse(query, Overloaded(
                f"intake backlog full ({self.limits.max_queue} queries); retry later or on "
                "another server"))
        except Exception as exc:  # never raise into Zenoh
            self.log(f"refusing a query on {query.key_expr} failed: {exc}")
            query.drop()

    def _tiny(self, query: Any) -> bool:
        """``info``, or a light request of at most :data:`TINY_BYTES` (bounded, sub-ms)."""
        op = self.operations.get(str(query.key_expr).rsplit("/", 1)[-1])
        if op is None or not (op.inline or op.light):
            return False
        payload = query.payload
        return op.inline or (payload is not None and len(payload) <= TINY_BYTES)

    def _intake(self) -> None:
        while True:
            item = self._backlog.get()
            if item is None:  # close(): no more queries
                return
            self._dispatch(*item)

    def _dispatch(self, query: Any, received_at: float) -> None:
        """Admit one counted query; never raises (a failure is logged, the query dropped)."""
        try:
            self._admit(query, received_at)
        except Exception as exc:  # never let one query kill a dispatch or Zenoh thread
            self.log(f"query on {query.key_expr} failed: {exc}")
            query.drop()
        finally:
            with self._pending_lock:
                self._pending -= 1

    def _refuse(self, query: Any, error: Exception) -> None:
        """Answer ``query`` with the error reply of ``error`` (its request id echoed)."""
        _, operation, fmt, payload = _read_query(query)
        err = service_error_from(error)
        err.request_id = peek_request_id(payload, fmt) if len(payload) < 65536 else None
        _respond(query, encode_error(err, operation, self.server_id, fmt))

    def _admit(self, query: Any, received_at: float) -> None:
        key, operation, fmt, payload = _read_query(query)

        def respond(reply: Reply) -> None:
            if reply.error is not None and reply.error.startswith("internal"):
                self.log(f"{operation} request failed: {reply.error}")  # a bug, or a crash
            _respond(query, reply)

        error: Exception | None = None
        op = self.operations.get(operation)
        if any(c in operation for c in "*$") or "*" in key:
            error = InvalidRequest(f"the key must name one operation, got {key!r}; valid: "
                                   + ", ".join(sorted(self.operations)), field="operation")
        elif len(payload) > self.limits.max_request_bytes:
            error = InvalidRequest(f"request of {len(payload)} bytes exceeds the limit "
                                   f"{self.limits.max_request_bytes}", field="payload")
        else:
            if op is None or op.inline or (op.light and
                                           len(payload) <= self.limits.inline_bytes):
                # inline and small light operations (unless their cost says otherwise),
                # and unknown ones (the valid list)
                reply = serve_inline(operation, payload, fmt, received_at=received_at,
                                     server_id=self.server_id, limits=self.limits)
                if reply is not None:
                    self.served += 1
                    respond(reply)
                    return
            if self.pool.submit(Job(operation, payload, fmt, received_at, respond,
                                    guard=self._guard(query, received_at))):
                self.served += 1
                return
            self.refused += 1
            error = Overloaded(f"admission queue full ({self.limits.max_queue} requests); "
                               "retry later or on another server")
        err = service_error_from(error)
        err.request_id = peek_request_id(payload, fmt) if len(payload) < 65536 else None
        respond(encode_error(err, operation, self.server_id, fmt))

    def _guard(self, query: Any, received_at: float) -> float:
        """When to stop a worker serving ``query``: its deadline if the client sent it in
        the attachment (``deadline_ms`` as text, a finite number), else the largest
        deadline allowed."""
        budget = self.limits.max_deadline_ms
        attachment = query.attachment
        if attachment is not None:
            with contextlib.suppress(ValueError, UnicodeDecodeError):
                sent = float(attachment.to_bytes().decode())
                if math.isfinite(sent):  # (NaN would disable the guard: min(nan, x) = nan)
                    budget = min(max(sent, 0.0), budget)
        return received_at + budget / 1e3

    def close(self) -> None:
        """Stop serving: undeclare, drain admitted work, stop workers, join threads."""
        if self._closed:
            return
        self._closed = True
        self.election.close()
        try:
            self.token.undeclare()
        except Exception as exc:
            self.log(f"token undeclare: {exc}")
        for queryable in self._declared:
            try:
                queryable.undeclare()
            except Exception as exc:
                self.log(f"queryable undeclare: {exc}")
        for _ in self._threads:  # after the queued queries: no callback runs any more
            self._backlog.put(None)
        for thread in self._threads:
            thread.join()
        while True:  # a callback that raced the undeclare: refuse, never leave it hanging
            try:
                item = self._backlog.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                with contextlib.suppress(Exception):
                    self._refuse(item[0], Overloaded("the server is shutting down"))
        try:
            self.pool.close()
        finally:
            self.cpu_latency.close()
        if self.owns_session:
            self.session.close()

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def attach(session: zenoh.Session, *, workers: int | None = None,
           limits: Limits | None = None,
           log: Callable[[str], None] | None = None,
           cpu_latency: str | CpuLatency = "off") -> Server:
    """Serve promplan on a session another part of the process owns.

    The caller keeps the session: :meth:`Server.close` undeclares and stops the workers
    but leaves the session open. ``cpu_latency`` is off unless asked for (the process
    is not promplan's to tune; see :class:`Server`).
    """
    return Server(session, workers=workers, limits=limits, owns_session=False, log=log,
                  cpu_latency=cpu_latency)


def serve(config: zenoh.Config | str | Path | None = None, *, workers: int | None = None,
          limits: Limits | None = None,
          log: Callable[[str], None] | None = None,
          cpu_latency: str | CpuLatency = "auto") -> Server:
    """Open a session (``config``: a zenoh.Config, a JSON5 file, or None for the
    embedded default) and serve on it; :meth:`Server.close` closes the session too.

    ``cpu_latency`` defaults to ``"auto"``: idle CPUs poll while requests flow when the
    process may ask for it (:mod:`promplan.service.cpu_latency`)."""
    conf = config if isinstance(config, zenoh.Config) else server_config(config)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:  # e.g. the listen endpoint is taken
        raise InvalidInputError("config", "a Zenoh configuration this process can open",
                                str(exc)) from exc
    try:
        return Server(session, workers=workers, limits=limits, owns_session=True, log=log,
                      cpu_latency=cpu_latency)
    except Exception:
        session.close()
        raise

