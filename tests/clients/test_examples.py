"""The examples (promplan.clients.examples) run as tests: two hermetic peers on loopback
(multicast scouting off), the example's ``main(config, ...)`` against a real server."""

from __future__ import annotations

import json
import subprocess
import sys

import promplan_zenoh_helpers as zh
import pytest
import zenoh

from promplan.clients.examples import condition, embedded, raw_get


def _peer(connect: list[str] | None = None, listen: list[str] | None = None) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps(connect or []))
    conf.insert_json5("listen/endpoints", json.dumps(listen or []))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def test_raw_get_gets_exactly_one_info_and_a_coded_error(endpoint: str) -> None:
    (ok, doc), = raw_get.main(_peer([endpoint]), "info")
    assert ok and doc["result"]["server"] and "condition_gaussian" in {
        o["name"] for o in doc["result"]["operations"]}
    (ok, doc), = raw_get.main(_peer([endpoint]), "condition_gaussian", {
        "schema": 1, "id": "x", "params": {"mean": [0.0], "cov": [[4.0]], "H": [[1.0]],
                                           "y": [2.0]}})
    assert ok and doc["id"] == "x" and doc["result"]["mean"] == pytest.approx([2.0])
    (ok, doc), = raw_get.main(_peer([endpoint]), "condition_gaussian", {"schema": 7})
    assert not ok and doc["error"]["code"] == "unsupported_version"


def test_condition_reaches_the_goal(endpoint: str) -> None:
    assert condition.main(_peer([endpoint]), goal=0.4) == pytest.approx(0.4, abs=1e-6)


def test_embedded_serves_on_its_own_session_and_keeps_it() -> None:
    ops = embedded.main(_peer(listen=[zh.endpoint(zh.free_port())]))
    assert "info" in ops and "plan" in ops


def test_the_examples_run_from_the_shell(endpoint: str) -> None:
    done = subprocess.run([sys.executable, "-m", "promplan.clients.examples.raw_get",
                           "--connect", endpoint, "info"], capture_output=True, text=True,
                          env=zh.env(), timeout=60)
    assert done.returncode == 0 and "result from promplan/v1/info" in done.stdout, done.stderr


@pytest.mark.parametrize(("args", "code"), [
    (["raw_get", "info", "--connect", "tcp/127.0.0.1:1", "--timeout", "1"], 1),
    (["raw_get", "--connect", "bogus"], 2),
    (["raw_get", "--config", "/nonexistent.json5"], 2),
])
def test_an_example_that_fails_says_so_in_one_line(args: list[str], code: int) -> None:
    done = subprocess.run([sys.executable, "-m", f"promplan.clients.examples.{args[0]}",
                           *args[1:]], capture_output=True, text=True, env=zh.env(),
                          timeout=60)
    assert done.returncode == code, (done.returncode, done.stderr)
    assert "Traceback" not in done.stderr and ".rs:" not in done.stderr
