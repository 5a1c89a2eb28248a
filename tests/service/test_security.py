"""Transport security from a Zenoh config file: mTLS and user/password, over real
sessions (a server subprocess, clients with and without credentials)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import promplan_zenoh_helpers as zh
import pytest
from promplan_tls_helpers import make_pki

from promplan.clients.client import Client, NoResponder

_LOCAL = {"mode": "peer", "scouting": {"multicast": {"enabled": False}}}


def _write(path: Path, conf: dict[str, Any]) -> Path:
    path.write_text(json.dumps({**_LOCAL, **conf}))
    return path


def _refused(config: Path) -> None:
    with Client(config, timeout=3, retries=0, discovery_timeout=1.5) as client, \
            pytest.raises(NoResponder):
        client.info()


def test_mtls_server_serves_a_certified_client_only(tmp_path: Path) -> None:
    ca, pairs = make_pki(tmp_path, ("server", "client"))
    (tmp_path / "other").mkdir()
    _, other = make_pki(tmp_path / "other", ("client",))  # a CA the server does not know
    endpoint = f"tls/localhost:{zh.free_port()}"
    server = zh.start_server(workers=1, extra=["--config", str(_write(
        tmp_path / "server.json5", {"listen": {"endpoints": [endpoint]}, "transport": {
            "link": {"tls": {"root_ca_certificate": str(ca), "enable_mtls": True,
                             "listen_private_key": str(pairs["server"].key),
                             "listen_certificate": str(pairs["server"].cert)}}}}))])

    def client_config(name: str, tls: dict[str, Any]) -> Path:
        return _write(tmp_path / f"{name}.json5", {"connect": {"endpoints": [endpoint]},
                                                   "transport": {"link": {"tls": tls}}})

    try:
        certified = client_config("certified", {
            "root_ca_certificate": str(ca), "enable_mtls": True,
            "connect_private_key": str(pairs["client"].key),
            "connect_certificate": str(pairs["client"].cert)})
        with Client(certified, timeout=10) as client:
            assert client.info().server == server.server_id
            reply = client.condition_gaussian(mean=[0.0, 0.0], cov=[[1.0, 0.0], [0.0, 1.0]],
                                              H=[[1.0, 0.0]], y=[0.5])
            assert reply.mean[0] == pytest.approx(0.5)
        _refused(client_config("anonymous", {"root_ca_certificate": str(ca)}))
        _refused(client_config("foreign", {  # a certificate the server's CA did not sign
            "root_ca_certificate": str(ca), "enable_mtls": True,
            "connect_private_key": str(other["client"].key),
            "connect_certificate": str(other["client"].cert)}))
    finally:
        assert server.stop() == 0


def test_user_password_server_serves_known_users_only(tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("planner:s3cret\nteacher:n0te\n")
    endpoint = zh.endpoint(zh.free_port())
    server = zh.start_server(workers=1, extra=["--config", str(_write(
        tmp_path / "server.json5", {"listen": {"endpoints": [endpoint]}, "transport": {
            "auth": {"usrpwd": {"user": "server", "password": "srv",
                                "dictionary_file": str(users)}}}}))])

    def client_config(name: str, login: tuple[str, str] | None) -> Path:
        conf: dict[str, Any] = {"connect": {"endpoints": [endpoint]}}
        if login is not None:
            conf["transport"] = {"auth": {"usrpwd": {"user": login[0],
                                                     "password": login[1]}}}
        return _write(tmp_path / f"{name}.json5", conf)

    try:
        with Client(client_config("planner", ("planner", "s3cret")), timeout=10) as client:
            assert client.info().server == server.server_id
        _refused(client_config("wrong", ("planner", "guess")))
        _refused(client_config("nobody", None))
    finally:
        assert server.stop() == 0
