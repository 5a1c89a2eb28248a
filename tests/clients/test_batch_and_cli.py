"""Batch runner (resume, torn lines, exactly once) and the call/batch/info commands."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import promplan_zenoh_helpers as zh
import pytest
import zenoh

from promplan.clients.batch import finished_ids, read_requests, run_batch
from promplan.clients.client import Client
from promplan.clients.commands.info import discover_servers
from promplan.errors import InvalidInputError
from promplan.service.config import server_config
from promplan.service.server import SERVERS_KEY, Server, attach, serve


def _write_requests(path: Path, n: int, bad: set[int] = frozenset()) -> None:  # type: ignore[assignment]
    with open(path, "w") as f:
        for i in range(n):
            params = {"mean": [0.0], "cov": [[1.0]], "H": [[1.0]], "y": [float(i)]}
            if i in bad:
                params["H"] = [[1.0, 1.0]]
            f.write(json.dumps({"id": f"q{i}", "operation": "condition_gaussian",
                                "params": params}) + "\n")


def test_batch_writes_each_result_once_and_resumes(endpoint: str, tmp_path: Path) -> None:
    requests, results = tmp_path / "in.jsonl", tmp_path / "out.jsonl"
    _write_requests(requests, 30, bad={7})
    # a previous run finished q0..q9 and crashed while writing q10
    with Client(connect=[endpoint]) as c:
        first = run_batch(requests, results, c, concurrency=4, progress=False)
        assert first.ok == 29 and first.failed == 1 and first.pending == 0
        lines = results.read_text().splitlines()
        kept = [ln for ln in lines if json.loads(ln)["id"] in {f"q{i}" for i in range(10)}]
        results.write_text("\n".join(kept) + "\n" + lines[-1][: len(lines[-1]) // 2])
        assert finished_ids(results) == {f"q{i}" for i in range(10)}  # torn line cut
        second = run_batch(requests, results, c, concurrency=4, progress=False)
    assert second.skipped == 10 and second.ok + second.failed == 20
    docs = [json.loads(ln) for ln in results.read_text().splitlines()]
    assert sorted(d["id"] for d in docs) == sorted(f"q{i}" for i in range(30))
    by_id = {d["id"]: d for d in docs}
    assert by_id["q7"]["ok"] is False and by_id["q7"]["error"]["code"] == "invalid_request"
    assert by_id["q3"]["result"]["mean"] == pytest.approx([3.0])
    assert first.complete and first.failures == 1
    with Client(connect=[endpoint]) as c:  # over the finished file: the same state
        third = run_batch(read_requests(requests), results, c, progress=False)
    assert (third.skipped, third.failed_before, third.ok, third.failed) == (30, 1, 0, 0)
    assert third.complete and third.failures == 1
    assert "30 already done (1 of them failed)" in third.lines()[0]


def test_read_requests_refuses_duplicates_and_garbage(tmp_path: Path) -> None:
    p = tmp_path / "r.jsonl"
    p.write_text('{"id": "a", "operation": "info"}\n{"id": "a", "operation": "info"}\n')
    with pytest.raises(InvalidInputError, match="duplicate"):
        read_requests(p)
    p.write_text('{"operation": "info"}\n\nnot json\n')
    with pytest.raises(InvalidInputError, match=r"r\.jsonl:3"):
        read_requests(p)
    p.write_text('{"operation": "info"}\n')
    assert read_requests(p)[0].id == "line-1"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "promplan", *args], capture_output=True,
                          text=True, env=zh.env(), timeout=120)


def test_call_info_and_batch_commands(endpoint: str, tmp_path: Path) -> None:
    request = tmp_path / "req.json"
    request.write_text(json.dumps({"mean": [0.0], "cov": [[1.0]], "H": [[1.0]], "y": [2.0]}))
    done = _cli("call", "condition_gaussian", str(request), "--connect", endpoint)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["result"]["mean"] == pytest.approx([2.0])
    bad = _cli("call", "no_such_op", "--connect", endpoint)
    assert bad.returncode == 1 and json.loads(bad.stdout)["error"]["code"] == "invalid_request"
    info = _cli("info", "--connect", endpoint)
    assert info.returncode == 0 and json.loads(info.stdout)[0]["version"]
    local = _cli("info", "--local")
    assert local.returncode == 0 and "condition_gaussian" in {
        o["name"] for o in json.loads(local.stdout)["operations"]}
    requests, results = tmp_path / "in.jsonl", tmp_path / "out.jsonl"
    _write_requests(requests, 12)
    batch = _cli("batch", str(requests), "-o", str(results), "--connect", endpoint,
                 "--no-progress", "--binary")
    assert batch.returncode == 0, batch.stderr
    assert "12 ok" in batch.stderr and len(results.read_text().splitlines()) == 12
    again = _cli("batch", str(requests), "-o", str(results), "--connect", endpoint,
                 "--no-progress")
    assert again.returncode == 0 and "12 already done" in again.stderr
    assert len(results.read_text().splitlines()) == 12


def test_batch_exit_code_is_the_state_of_the_results_file(endpoint: str,
                                                          tmp_path: Path) -> None:
    """1: unfinished (rerun to resume); 3: finished with final errors, on the run that
    finished and on every rerun; 0 (all results) is test_call_info_and_batch_commands."""
    requests, results = tmp_path / "in.jsonl", tmp_path / "out.jsonl"
    _write_requests(requests, 4, bad={2})
    nobody = zh.endpoint(zh.free_port())
    unfinished = _cli("batch", str(requests), "-o", str(results), "--connect", nobody,
                      "--no-progress", "--timeout", "3")
    assert unfinished.returncode == 1, unfinished.stderr
    assert "4 not finished (rerun to resume)" in unfinished.stderr
    assert results.read_text() == ""
    for rerun in range(2):
        done = _cli("batch", str(requests), "-o", str(results), "--connect", endpoint,
                    "--no-progress")
        assert done.returncode == 3, done.stderr
        summary = ("4 already done (1 of them failed), 0 ok, 0 failed" if rerun else
                   "0 already done, 3 ok, 1 failed, 0 not finished")
        assert summary in done.stderr
        codes = [json.loads(ln).get("error", {}).get("code")
                 for ln in results.read_text().splitlines()]
        assert sorted(codes, key=str) == sorted([None, None, None, "invalid_request"], key=str)


def test_call_sends_a_whole_envelope_as_it_is(endpoint: str, tmp_path: Path) -> None:
    params = {"mean": [0.0, 0.0], "cov": [[1.0, 0.2], [0.2, 1.0]], "H": [[1.0, 0.0]],
              "y": [1.0]}
    request = tmp_path / "envelope.json"

    def call(envelope: dict[str, object], *extra: str) -> subprocess.CompletedProcess[str]:
        request.write_text(json.dumps(envelope))
        return _cli("call", "condition_gaussian", str(request), "--connect", endpoint, *extra)

    done = call({"schema": 1, "id": "mine", "deadline_ms": 20_000, "params": params})
    assert done.returncode == 0, done.stderr
    reply = json.loads(done.stdout)
    assert reply["id"] == "mine" and reply["result"]["mean"] == pytest.approx([1.0, 0.2])
    for extra in ((), ("--binary",)):  # the server judges the schema: not rewritten to 1
        v2 = call({"schema": 2, "id": "v2", "params": params}, *extra)
        assert v2.returncode == 1 and "Traceback" not in v2.stderr
        error = json.loads(v2.stdout)
        assert error["id"] == "v2" and error["error"]["code"] == "unsupported_version"
        assert error["error"]["field"] == "schema"
    late = call({"schema": 1, "id": "neg", "deadline_ms": -5, "params": params})
    assert late.returncode == 1
    error = json.loads(late.stdout)
    assert error["id"] == "neg" and error["error"]["field"] == "deadline_ms"
    no_schema = call({"id": "e", "params": params})  # an envelope, so no schema added
    assert no_schema.returncode == 1
    assert json.loads(no_schema.stdout)["error"]["field"] == "schema"


def test_info_lists_every_server(endpoint: str) -> None:
    other = zh.endpoint(zh.free_port())
    second = serve(server_config(listen=[other]), workers=1, log=lambda _m: None)
    try:
        with Client(connect=[endpoint]) as c:
            first = c.info().server
        for _ in range(2):
            info = _cli("info", "--connect", endpoint, "--connect", other)
            assert info.returncode == 0, info.stderr
            assert sorted(d["server"] for d in json.loads(info.stdout)) == sorted(
                [first, second.server_id])
    finally:
        second.close()


def test_discovery_settles_on_servers_announced_after_the_first(endpoint: str) -> None:
    other = zh.endpoint(zh.free_port())
    conf = zenoh.Config()
    conf.insert_json5("listen/endpoints", json.dumps([other]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    late = zenoh.open(conf)  # a session that announces a server 0.15 s after the first
    tokens = []
    try:
        with Client(connect=[endpoint, other]) as c:
            assert len(c.servers(wait=5.0)) == 1  # the real server, before the late one
            announce = threading.Timer(0.15, lambda: tokens.append(
                late.liveliness().declare_token(f"{SERVERS_KEY}/late-server")))
            announce.start()
            found = discover_servers(c, wait=3.0, settle=0.5)
            announce.join()
            assert "late-server" in found and len(found) == 2, found
    finally:
        for token in tokens:
            token.undeclare()
        late.close()


def test_attach_serves_on_a_session_the_caller_owns() -> None:
    ep = zh.endpoint(zh.free_port())
    conf = zenoh.Config()
    conf.insert_json5("listen/endpoints", json.dumps([ep]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    try:
        server: Server = attach(session, workers=1, log=lambda _m: None)
        with Client(connect=[ep]) as c:
            assert c.info().server == str(session.zid())
        server.close()
        assert not session.is_closed()
        with Client(connect=[ep], timeout=2, retries=0, discovery_timeout=0.3) as c, \
                pytest.raises(Exception, match="no reply"):
            c.info()
    finally:
        session.close()


def test_a_results_line_that_is_not_utf8_is_not_a_record(tmp_path: Path) -> None:
    results = tmp_path / "results.jsonl"
    results.write_bytes(b'{"id": "a", "ok": true}\n\xff\xfe{"id": "b", "ok": true}\n'
                        b'{"id": "c", "ok": false}\n')
    assert finished_ids(results) == {"a", "c"}  # b's request runs again


def test_batch_stops_when_no_server_is_reachable(tmp_path: Path) -> None:
    """No server anywhere: the first requests find none and none is alive, so the run
    starts no more (each would wait the discovery time: QA, 514 requests in 132 s); all
    stay pending, and a rerun with a server resumes every one."""
    requests, results = tmp_path / "in.jsonl", tmp_path / "out.jsonl"
    _write_requests(requests, 40)
    port = zh.free_port()
    with Client(connect=[zh.endpoint(port)], discovery_timeout=0.2, retries=0) as c:
        summary = run_batch(requests, results, c, concurrency=4, progress=False)
    assert summary.pending == 40 and summary.ok == summary.failed == 0
    assert summary.stopped is not None and "no server" in summary.stopped
    assert 1 <= summary.errors["NoResponder"] <= 4  # only those started before the stop
    assert any(line.startswith("stopped:") for line in summary.lines())
    assert results.read_text() == ""
    server = serve(server_config(None, listen=[zh.endpoint(port)]), workers=1)
    try:
        with Client(connect=[zh.endpoint(port)]) as c:
            assert c.servers(wait=5)
            again = run_batch(requests, results, c, concurrency=4, progress=False)
        assert again.ok == 40 and again.pending == 0 and again.stopped is None
        assert finished_ids(results) == {f"q{i}" for i in range(40)}
    finally:
        server.close()
