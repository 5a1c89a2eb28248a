"""Zenoh configurations: embedded defaults, files, overrides, errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from promplan.errors import InvalidInputError
from promplan.service.config import (
    DEFAULT_ENDPOINT,
    client_config,
    load_config,
    router_config,
    server_config,
)


def _get(conf: object, key: str) -> object:
    return json.loads(conf.get_json(key))  # type: ignore[attr-defined]


def test_embedded_defaults_meet_on_loopback_without_scouting() -> None:
    server, client = server_config(), client_config()
    assert _get(server, "mode") == "peer" and _get(client, "mode") == "peer"
    assert _get(server, "listen/endpoints") == [DEFAULT_ENDPOINT]
    assert _get(client, "connect/endpoints") == [DEFAULT_ENDPOINT]
    assert DEFAULT_ENDPOINT.startswith("tcp/127.0.0.1:")
    for conf in (server, client, router_config()):
        assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(router_config(), "mode") == "router"


def test_file_and_overrides(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/10.1.2.3:7447"] } }')
    conf = server_config(f)
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == ["tcp/10.1.2.3:7447"]
    conf = client_config(f, mode="peer", connect=["tcp/127.0.0.1:1"])
    assert _get(conf, "mode") == "peer" and _get(conf, "connect/endpoints") == [
        "tcp/127.0.0.1:1"]
    assert _get(router_config(f), "mode") == "router"


def test_bad_configs_name_the_problem(tmp_path: Path) -> None:
    with pytest.raises(InvalidInputError, match="config"):
        load_config(tmp_path / "missing.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(InvalidInputError, match=r"bad\.json5"):
        load_config(bad)
    with pytest.raises(InvalidInputError, match="mode"):
        server_config(mode="satellite")


def test_taken_listen_endpoint_is_a_clear_error() -> None:
    import socket

    from promplan.clients.client import Client, ClientError
    from promplan.service.server import serve

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(InvalidInputError, match="config"):
            serve(server_config(listen=[f"tcp/127.0.0.1:{port}"]), workers=1)
    with pytest.raises(ClientError, match="Zenoh session"):
        Client(client_config(mode="client", connect=["tcp/127.0.0.1:1"]))
