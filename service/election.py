"""Which server answers the public keys: the live server with the lowest id.

Zenoh routes a ``get`` to one *complete* queryable (query target ``BEST_MATCHING``) on a
single routing node, but not across several: measured with two linked routers (a
server on each) and with a client-mode client on one of two meshed peers, both servers
executed every public query (a default ``get`` still returned one reply, the
consolidated one; ``ConsolidationMode.NONE`` returned two). So only one server at a
time declares the public queryable: every server follows the liveliness tokens of the
others (``promplan/v1/servers/<id>``) and declares ``promplan/v1/*`` while its own id
is the lowest of the live ones, and undeclares it when a lower one appears. When the
elected server goes away its token goes with it (at once on a clean close, after the
session lease when it is killed) and the next lowest takes over. Between a new lower
server declaring and the old one undeclaring (the liveliness propagation, milliseconds)
both may answer.

The worker-private keys (``promplan/v1/@<id>/*``) are declared by every server: the
promplan client picks servers itself and balances over them.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

import zenoh

__all__ = ["Election"]

#: How long a starting server asks for the tokens already there [s] (an isolated
#: session answers at once; connected ones in milliseconds).
STARTUP_QUERY_TIMEOUT = 1.0


def _server_of(key_expr: Any) -> str:
    return str(key_expr).rsplit("/", 1)[-1]


class Election:
    """Declares the public queryable (``declare()``) while ``server_id`` is the lowest
    live server id under ``servers_key`` (``<servers_key>/<id>`` liveliness tokens).

    Parameters
    ----------
    session : zenoh.Session
    server_id : str
        This server's id (its own token must be declared already).
    servers_key : str
        Prefix of the servers' liveliness tokens.
    declare : callable
        Declares the public queryable and returns it (something with ``undeclare()``).
    log : callable
        Receives one-line events (takeovers, undeclare failures).
    """

    def __init__(self, session: zenoh.Session, server_id: str, servers_key: str,
                 declare: Callable[[], Any], log: Callable[[str], None]) -> None:
        self.server_id = server_id
        self._declare = declare
        self._log = log
        self._live = {server_id}
        self._lock = threading.Lock()  # the live set (taken by Zenoh's callback)
        self._apply_lock = threading.Lock()  # one (un)declaration at a time
        self._queryable: Any = None
        self._closed = False
        self._events: queue.SimpleQueue[bool] = queue.SimpleQueue()
        selector = f"{servers_key}/*"
        for reply in session.liveliness().get(selector, timeout=STARTUP_QUERY_TIMEOUT):
            if reply.ok is not None:
                self._live.add(_server_of(reply.ok.key_expr))
        self._apply()  # (before the server says it is ready)
        self._thread = threading.Thread(target=self._run, name="promplan-election",
                                        daemon=True)
        self._thread.start()
        self._subscriber = session.liveliness().declare_subscriber(
            selector, self._on_token, history=True)

    @property
    def leader(self) -> str:
        """The lowest live server id (this server's view)."""
        with self._lock:
            return min(self._live)

    @property
    def elected(self) -> bool:
        """This server declares the public queryable now."""
        return self._queryable is not None

    def _on_token(self, sample: zenoh.Sample) -> None:
        """Zenoh's callback: record the change; the election thread acts on it."""
        server = _server_of(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(server)
            elif server != self.server_id:
                self._live.discard(server)
        self._events.put(True)

    def _run(self) -> None:
        while self._events.get():
            self._apply()

    def _apply(self) -> None:
        """(Un)declare the public queryable to match the election. Zenoh is called
        outside the token lock (its callback thread takes that lock)."""
        with self._apply_lock:
            with self._lock:
                want = not self._closed and min(self._live) == self.server_id
                leader, n_live, closed = min(self._live), len(self._live), self._closed
            if want and self._queryable is None:
                self._queryable = self._declare()
                if n_live > 1:
                    self._log(f"serving the public keys ({n_live} servers live)")
            elif not want and self._queryable is not None:
                try:
                    self._queryable.undeclare()
                except Exception as exc:  # (the session may be closing)
                    self._log(f"public queryable undeclare: {exc}")
                self._queryable = None
                if not closed:
                    self._log(f"server {leader} serves the public keys now")

    def close(self) -> None:
        """Stop following the tokens and undeclare the public queryable."""
        with self._lock:
            self._closed = True
        try:
            self._subscriber.undeclare()
        except Exception as exc:
            self._log(f"servers subscriber undeclare: {exc}")
        self._events.put(False)
        self._thread.join()
        self._apply()
