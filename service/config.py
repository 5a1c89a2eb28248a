"""Zenoh configurations of the service, its clients and the router.

With no configuration file, a server and a client on one machine find each other: the
server is a peer listening on :data:`DEFAULT_ENDPOINT` (loopback, fixed port) and the
client a peer connecting to it, both with multicast scouting off (nothing leaves the
machine, nothing is discovered by accident).

With a configuration file, it is a Zenoh JSON5 configuration passed through unchanged
(the format ``zenohd`` reads): ``mode`` (``peer``/``client``/``router``),
``connect/endpoints``, ``listen/endpoints``, TLS/mTLS (``transport/link/tls``), access
control (``access_control``) and user/password authentication (``transport/auth/usrpwd``)
are Zenoh's own. Command-line overrides (mode, endpoints) are applied on top.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from promplan.errors import InvalidInputError

__all__ = [
    "DEFAULT_ENDPOINT",
    "DEFAULT_PORT",
    "DEFAULT_ROUTER_ENDPOINT",
    "client_config",
    "load_config",
    "router_config",
    "server_config",
]

#: Port of the embedded default server endpoint.
DEFAULT_PORT = 17447
#: Where the default server listens and the default client connects.
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
#: Where ``promplan router`` listens by default (Zenoh's conventional router port).
DEFAULT_ROUTER_ENDPOINT = "tcp/0.0.0.0:7447"

_MODES = ("peer", "client", "router")


def load_config(path: str | Path | None) -> zenoh.Config:
    """A Zenoh JSON5 configuration file, or Zenoh's defaults for ``None``."""
    if path is None:
        return zenoh.Config()
    p = Path(path)
    if not p.is_file():
        raise InvalidInputError("config", "an existing Zenoh JSON5 configuration file",
                                repr(str(path)))
    try:
        return zenoh.Config.from_file(str(p))
    except Exception as exc:  # zenoh raises ZError with the parser's message
        raise InvalidInputError("config", "a valid Zenoh JSON5 configuration",
                                f"{p}: {exc}") from exc


def _insert(conf: zenoh.Config, key: str, value: Any) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except Exception as exc:
        raise InvalidInputError(key, "a valid Zenoh configuration value", repr(value)) from exc


def _apply(conf: zenoh.Config, *, mode: str | None, listen: Sequence[str] | None,
           connect: Sequence[str] | None) -> zenoh.Config:
    if mode is not None:
        if mode not in _MODES:
            raise InvalidInputError("mode", "one of " + ", ".join(_MODES), repr(mode))
        _insert(conf, "mode", mode)
    if listen is not None:
        _insert(conf, "listen/endpoints", list(listen))
    if connect is not None:
        _insert(conf, "connect/endpoints", list(connect))
    return conf


def _defaults(conf: zenoh.Config) -> zenoh.Config:
    _insert(conf, "scouting/multicast/enabled", False)
    return conf


def _local_peer(path: str | Path | None, *, mode: str | None, listen: Sequence[str] | None,
                connect: Sequence[str] | None, role: str) -> zenoh.Config:
    """The file plus overrides, or the embedded default: a peer, multicast scouting off,
    listening on (server) or connecting to (client) :data:`DEFAULT_ENDPOINT`."""
    if path is None:
        conf = _defaults(zenoh.Config())
        _insert(conf, "mode", "peer")
        if role == "server" and listen is None and connect is None:
            listen = [DEFAULT_ENDPOINT]
        if role == "client" and connect is None:
            connect = [DEFAULT_ENDPOINT]
    else:
        conf = load_config(path)
    return _apply(conf, mode=mode, listen=listen, connect=connect)


def server_config(path: str | Path | None = None, *, mode: str | None = None,
                  listen: Sequence[str] | None = None,
                  connect: Sequence[str] | None = None) -> zenoh.Config:
    """Configuration of a server: the file (or the embedded default) plus overrides.

    The embedded default is a peer listening on :data:`DEFAULT_ENDPOINT`, multicast
    scouting off.
    """
    return _local_peer(path, mode=mode, listen=listen, connect=connect, role="server")


def client_config(path: str | Path | None = None, *, mode: str | None = None,
                  connect: Sequence[str] | None = None,
                  listen: Sequence[str] | None = None) -> zenoh.Config:
    """Configuration of a client: the file (or the embedded default) plus overrides.

    The embedded default is a peer connecting to :data:`DEFAULT_ENDPOINT`, multicast
    scouting off.
    """
    return _local_peer(path, mode=mode, listen=listen, connect=connect, role="client")


def router_config(path: str | Path | None = None, *, listen: Sequence[str] | None = None,
                  connect: Sequence[str] | None = None) -> zenoh.Config:
    """Configuration of ``promplan router``: the file (or defaults), mode forced to router.

    Without a file it listens on :data:`DEFAULT_ROUTER_ENDPOINT`, multicast scouting off.
    """
    if path is None:
        conf = _defaults(zenoh.Config())
        if listen is None:
            listen = [DEFAULT_ROUTER_ENDPOINT]
    else:
        conf = load_config(path)
    return _apply(conf, mode="router", listen=listen, connect=connect)
