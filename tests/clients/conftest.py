"""Load the shared Zenoh test helpers: the same loader as tests/service/conftest.py."""

from __future__ import annotations

import runpy
from collections.abc import Iterator
from pathlib import Path

import pytest

runpy.run_path(str(Path(__file__).resolve().parent.parent / "service" / "conftest.py"))

import promplan_zenoh_helpers as zh  # noqa: E402  (loaded by the line above)

from promplan.service.config import server_config  # noqa: E402
from promplan.service.server import serve  # noqa: E402


@pytest.fixture(scope="module")
def endpoint() -> Iterator[str]:
    """A server (one worker) in this process on a free loopback port, per test module."""
    ep = zh.endpoint(zh.free_port())
    server = serve(server_config(listen=[ep]), workers=1, log=lambda _m: None)
    yield ep
    server.close()
