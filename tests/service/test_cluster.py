"""Two servers behind `promplan router`: one answer for raw clients, load spread, worker
death during a batch, access control and clean shutdown."""

from __future__ import annotations

import json
import os
import signal
import threading
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import promplan_zenoh_helpers as zh
import pytest
import zenoh

from promplan.clients.batch import run_batch
from promplan.clients.client import Client, NoResponder


@pytest.fixture(scope="module")
def cluster() -> Iterator[tuple[str, list[zh.Proc]]]:
    port = zh.free_port()
    router = zh.start_router(port)
    servers = [zh.start_server(connect=[zh.endpoint(port)], workers=1,
                               extra=["--mode", "client"]) for _ in range(2)]
    yield zh.endpoint(port), servers
    for s in servers:
        assert s.stop() == 0
    assert router.stop() == 0


def test_raw_client_through_router_gets_exactly_one_reply(
        cluster: tuple[str, list[zh.Proc]]) -> None:
    router, servers = cluster
    session = zh.raw_session([router], mode="client")
    try:
        assert zh.wait_for(lambda: len(list(session.liveliness().get(
            "promplan/v1/servers/*", timeout=2))) == 2)
        for consolidation in (None, zenoh.ConsolidationMode.NONE):
            for _ in range(10):
                replies = list(session.get("promplan/v1/info", consolidation=consolidation,
                                           timeout=5))
                assert len(replies) == 1
                doc = json.loads(replies[0].ok.payload.to_bytes())
                assert doc["server"] in {s.server_id for s in servers}
    finally:
        session.close()


def test_two_peer_servers_one_raw_reply_each_query() -> None:
    ports = [zh.free_port(), zh.free_port()]
    servers = [zh.start_server(listen=[zh.endpoint(p)], workers=1,
                               extra=["--inline-bytes", "0"]) for p in ports]
    session = zh.raw_session([zh.endpoint(p) for p in ports])
    try:
        assert zh.wait_for(lambda: len(list(session.liveliness().get(
            "promplan/v1/servers/*", timeout=2))) == 2)
        # (the servers see each other's tokens within milliseconds of starting)
        assert zh.wait_for(lambda: _replies_per_query(session, 1) == {1})
        body = json.dumps({"schema": 1, "params": {"mean": [0.0], "cov": [[1.0]],
                                                   "H": [[1.0]], "y": [1.0]}}).encode()
        for _ in range(10):
            replies = list(session.get("promplan/v1/condition_gaussian", payload=body,
                                       consolidation=zenoh.ConsolidationMode.NONE,
                                       timeout=5))
            assert len(replies) == 1 and replies[0].ok is not None
        # only the elected server declares the public keys: even asking for every
        # queryable reaches one (it reached both before the election)
        every = list(session.get("promplan/v1/info", target=zenoh.QueryTarget.ALL,
                                 consolidation=zenoh.ConsolidationMode.NONE, timeout=5))
        assert len(every) == 1
        assert json.loads(every[0].ok.payload.to_bytes())["server"] == min(
            s.server_id for s in servers)
        # so do keys of another version (an error reply) and wildcards under promplan/
        for key in ("promplan/v2/info", "promplan/v1/info/x", "promplan/**"):
            [stray] = list(session.get(key, target=zenoh.QueryTarget.ALL,
                                       consolidation=zenoh.ConsolidationMode.NONE,
                                       timeout=5))
            assert stray.err is not None
            assert json.loads(stray.err.payload.to_bytes())["server"] == min(
                s.server_id for s in servers)
    finally:
        session.close()
        for s in servers:
            assert s.stop() == 0


def test_client_discovers_both_and_spreads_load(cluster: tuple[str, list[zh.Proc]]) -> None:
    router, servers = cluster
    with Client(connect=[router], mode="client", timeout=20) as c:
        assert zh.wait_for(lambda: len(c.servers()) == 2)
        assert set(c.servers()) == {s.server_id for s in servers}
        used: Counter[str] = Counter()
        lock = threading.Lock()

        def work() -> None:
            for i in range(20):
                doc = c.request_raw("condition_gaussian", {
                    "mean": [0.0], "cov": [[1.0]], "H": [[1.0]], "y": [float(i)]})
                with lock:
                    used[doc["server"]] += 1

        threads = [threading.Thread(target=work) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert sum(used.values()) == 80 and len(used) == 2


def test_worker_killed_during_batch_every_result_exactly_once(
        cluster: tuple[str, list[zh.Proc]], tmp_path: Path) -> None:
    router, servers = cluster
    requests = tmp_path / "requests.jsonl"
    results = tmp_path / "results.jsonl"
    n = 150
    with open(requests, "w") as f:
        for i in range(n):
            f.write(json.dumps({"id": f"r{i}", "operation": "fit_promp", "params": {
                "demos": [[[0.01 * k * (1 + j), float(i)] for k in range(40)]
                          for j in range(3)], "n_basis": 8}}) + "\n")
    victims = zh.children(servers[0].popen.pid)
    assert victims, "no worker process found"
    killed = threading.Event()

    def kill_when_started() -> None:
        zh.wait_for(lambda: results.exists() and results.stat().st_size > 0, 30)
        for pid in victims:
            os.kill(pid, signal.SIGKILL)
        killed.set()

    killer = threading.Thread(target=kill_when_started)
    killer.start()
    with Client(connect=[router], mode="client", timeout=30) as c:
        assert zh.wait_for(lambda: len(c.servers()) == 2)
        summary = run_batch(requests, results, c, concurrency=6, progress=False)
    killer.join()
    assert killed.is_set()
    ids = [json.loads(line)["id"] for line in results.read_text().splitlines()]
    assert sorted(ids) == sorted(f"r{i}" for i in range(n)) and len(ids) == len(set(ids)), (
        summary.lines())
    assert summary.ok == n and summary.pending == 0 and summary.failed == 0
    assert all(json.loads(line)["ok"] for line in results.read_text().splitlines())
    assert zh.wait_for(lambda: len(zh.children(servers[0].popen.pid)) == 1)
    assert not any(zh.pid_alive(p) for p in victims)
    # the server replaced its worker and still serves
    with Client(connect=[router], mode="client", timeout=20) as c:
        assert c.info(server=servers[0].server_id).server == servers[0].server_id


SERVER_ID = "5e7e"
# `**` never matches a chunk starting with `@`: an ACL covering the service must name the
# worker-private keys of each server too, so servers get fixed ids (Zenoh config `id`).
ACL = """{
  mode: "router",
  access_control: {
    enabled: true,
    default_permission: "allow",
    rules: [{ id: "no-queries", messages: ["query"], flows: ["ingress"],
              permission: "deny", key_exprs: ["promplan/**", "promplan/v1/@5e7e/**"] }],
    subjects: [{ id: "everyone" }],
    policies: [{ rules: ["no-queries"], subjects: ["everyone"] }],
  },
}"""


def test_access_control_denial_gets_nothing_and_a_clear_error(tmp_path: Path) -> None:
    config = tmp_path / "acl.json5"
    config.write_text(ACL)
    router_port, server_port = zh.free_port(), zh.free_port()
    router = zh.start_router(router_port, config)
    server_config = tmp_path / "server.json5"
    server_config.write_text(json.dumps({
        "id": SERVER_ID, "mode": "peer", "scouting": {"multicast": {"enabled": False}},
        "listen": {"endpoints": [zh.endpoint(server_port)]},
        "connect": {"endpoints": [zh.endpoint(router_port)]}}))
    server = zh.start_server(workers=1, extra=["--config", str(server_config)])
    assert server.server_id == SERVER_ID
    try:
        with Client(connect=[zh.endpoint(router_port)], mode="client", timeout=3,
                    retries=1) as denied:
            assert zh.wait_for(lambda: len(denied.servers()) == 1)  # liveliness allowed
            with pytest.raises(NoResponder, match="access-control"):
                denied.info()
        with Client(connect=[zh.endpoint(server_port)], timeout=10) as direct:
            assert direct.info().server == server.server_id  # not through the router
    finally:
        assert server.stop() == 0
        assert router.stop() == 0


def test_shutdown_leaves_no_process_behind() -> None:
    port = zh.free_port()
    server = zh.start_server(listen=[zh.endpoint(port)], workers=2)
    workers = zh.children(server.popen.pid)
    assert len(workers) == 2 and all(zh.pid_alive(p) for p in workers)
    assert server.stop() == 0
    assert zh.wait_for(lambda: not any(zh.pid_alive(p) for p in workers), 10)
    assert any("stopped" in line for line in server.lines)


def test_sigterm_to_the_process_group_stops_server_and_workers_cleanly() -> None:
    """A service manager or a terminal signals the whole group: the server drains and
    stops its workers (they ignore the signal), none is replaced on the way out."""
    port = zh.free_port()
    server = zh.start_server(listen=[zh.endpoint(port)], workers=2, new_session=True)
    workers = zh.children(server.popen.pid)
    assert len(workers) == 2
    os.killpg(server.popen.pid, signal.SIGTERM)
    assert server.popen.wait(20) == 0
    assert zh.wait_for(lambda: not any(zh.pid_alive(p) for p in workers), 10)
    server.stop()
    assert any("stopped" in line for line in server.lines)
    assert not [line for line in server.lines if "replaced" in line], server.lines


def test_workers_exit_when_their_server_is_killed() -> None:
    port = zh.free_port()
    server = zh.start_server(listen=[zh.endpoint(port)], workers=2)
    workers = zh.children(server.popen.pid)
    assert len(workers) == 2
    server.popen.kill()  # no shutdown at all: the workers see their pipe close
    server.popen.wait(10)
    assert zh.wait_for(lambda: not any(zh.pid_alive(p) for p in workers), 10)
    server.stop()


def _replies_per_query(session: zenoh.Session, n: int = 5,
                       key: str = "promplan/v1/info") -> set[int]:
    """Reply counts of ``n`` raw queries on ``key`` asking every queryable,
    unconsolidated (one reply per server that executed the query)."""
    return {len(list(session.get(key, target=zenoh.QueryTarget.ALL,
                                 consolidation=zenoh.ConsolidationMode.NONE, timeout=5)))
            for _ in range(n)}


def test_two_linked_routers_one_execution_per_raw_query() -> None:
    """A server behind each of two linked routers, a raw client on the second: every
    public query ran on both servers (two replies unconsolidated, QA); now on the
    elected one only."""
    ports = [zh.free_port(), zh.free_port()]
    routers = [zh.start_router(ports[0]),
               zh.Proc(["router", "--listen", zh.endpoint(ports[1]),
                        "--connect", zh.endpoint(ports[0])])]
    servers = [zh.start_server(connect=[zh.endpoint(p)], workers=1,
                               extra=["--mode", "client"]) for p in ports]
    session = zh.raw_session([zh.endpoint(ports[1])], mode="client")
    try:
        assert zh.wait_for(lambda: len(list(session.liveliness().get(
            "promplan/v1/servers/*", timeout=2))) == 2)
        assert zh.wait_for(lambda: _replies_per_query(session, 1) == {1})
        assert _replies_per_query(session) == {1}
        # a key of another version: one error reply, from the elected server
        assert _replies_per_query(session, key="promplan/v2/info") == {1}
    finally:
        session.close()
        for proc in [*servers, *routers]:
            assert proc.stop() == 0


def test_meshed_peers_and_a_client_mode_raw_client_one_execution() -> None:
    """The second server connects to the first (two meshed peers); a raw client in
    client mode on the first: both executed every query (QA); now one does. When the
    elected server goes, the other takes the public keys over."""
    ports = [zh.free_port(), zh.free_port()]
    first = zh.start_server(listen=[zh.endpoint(ports[0])], workers=1)
    second = zh.start_server(listen=[zh.endpoint(ports[1])],
                             connect=[zh.endpoint(ports[0])], workers=1)
    session = zh.raw_session([zh.endpoint(ports[0])], mode="client")
    survivor_session = None
    try:
        assert zh.wait_for(lambda: len(list(session.liveliness().get(
            "promplan/v1/servers/*", timeout=2))) == 2)
        assert zh.wait_for(lambda: _replies_per_query(session, 1) == {1})
        assert _replies_per_query(session) == {1}
        by_id = {first.server_id: (first, ports[0]), second.server_id: (second, ports[1])}
        elected = min(by_id)
        (survivor, port), = (v for k, v in by_id.items() if k != elected)
        by_id[elected][0].stop()
        survivor_session = zh.raw_session([zh.endpoint(port)], mode="client")
        assert zh.wait_for(lambda: [
            json.loads(r.ok.payload.to_bytes())["server"]
            for r in survivor_session.get("promplan/v1/info", timeout=2)
            if r.ok is not None] == [survivor.server_id], 15)
    finally:
        session.close()
        if survivor_session is not None:
            survivor_session.close()
        for proc in (first, second):
            proc.stop()
