"""A server process and clients in other processes/sessions, over real Zenoh on loopback."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator

import numpy as np
import promplan_op_examples
import promplan_zenoh_helpers as zh
import pytest
import zenoh

from promplan.clients.client import Client, NoResponder, Timeout
from promplan.service.errors import InvalidRequest, UnsupportedVersion
from promplan.service.operations import registry


@pytest.fixture(scope="module")
def server() -> Iterator[tuple[zh.Proc, str]]:
    port = zh.free_port()
    # every request through the worker processes (the inline path: test_batch_and_cli)
    proc = zh.start_server(listen=[zh.endpoint(port)], workers=2,
                           extra=["--inline-bytes", "0"])
    yield proc, zh.endpoint(port)
    assert proc.stop() == 0


@pytest.fixture(scope="module")
def client(server: tuple[zh.Proc, str]) -> Iterator[Client]:
    with Client(connect=[server[1]], timeout=20) as c:
        assert c.servers(wait=10), "server not discovered"
        yield c


@pytest.fixture(scope="module")
def raw(server: tuple[zh.Proc, str]) -> Iterator[zenoh.Session]:
    session = zh.raw_session([server[1]])
    assert zh.wait_for(lambda: len(list(session.get("promplan/v1/info", timeout=2))) == 1)
    yield session
    session.close()


def _raw_get(session: zenoh.Session, key: str, payload: bytes | None = None,
             **kw: object) -> list[tuple[bool, dict]]:
    out = []
    for reply in session.get(key, payload=payload, timeout=10, **kw):  # type: ignore[arg-type]
        sample = reply.ok if reply.ok is not None else reply.err
        out.append((reply.ok is not None, json.loads(sample.payload.to_bytes())))
    return out


def test_raw_zenoh_get_without_payload_gets_exactly_one_info(raw: zenoh.Session) -> None:
    replies = _raw_get(raw, "promplan/v1/info")
    assert len(replies) == 1
    ok, doc = replies[0]
    assert ok and doc["schema"] == 1
    assert {o["name"] for o in doc["result"]["operations"]} == set(registry())


def test_an_empty_binary_query_gets_a_binary_reply(raw: zenoh.Session) -> None:
    from promplan.service.codec import BINARY_ENCODING, decode_binary

    replies = list(raw.get("promplan/v1/info", encoding=zenoh.Encoding(BINARY_ENCODING),
                           timeout=10))
    assert len(replies) == 1 and replies[0].ok is not None
    assert str(replies[0].ok.encoding).startswith(BINARY_ENCODING)
    doc = decode_binary(replies[0].ok.payload.to_bytes())
    assert doc["schema"] == 1 and doc["result"]["server"]


def test_a_request_id_over_200_characters_is_refused_and_not_echoed(
        raw: zenoh.Session) -> None:
    request = {"schema": 1, "id": "x" * 100_000, "params": {}}
    replies = _raw_get(raw, "promplan/v1/info", json.dumps(request).encode())
    assert len(replies) == 1
    ok, doc = replies[0]
    assert not ok and doc["error"]["field"] == "id" and doc["id"] is None


def test_raw_json_conditioning_request(raw: zenoh.Session) -> None:
    body = {"schema": 1, "id": "raw-1", "params": {
        "mean": [0.0], "cov": [[4.0]], "H": [[1.0]], "y": [2.0], "noise_cov": [[4.0]]}}
    [(ok, doc)] = _raw_get(raw, "promplan/v1/condition_gaussian", json.dumps(body).encode(),
                           encoding=zenoh.Encoding.APPLICATION_JSON)
    assert ok and doc["id"] == "raw-1"
    assert doc["result"]["mean"] == pytest.approx([1.0])
    assert doc["result"]["cov"] == [[pytest.approx(2.0)]]


@pytest.mark.parametrize("encoding", ["json", "binary"])
def test_every_operation_end_to_end(server: tuple[zh.Proc, str], encoding: str) -> None:
    examples = promplan_op_examples.examples()
    with Client(connect=[server[1]], encoding=encoding, timeout=30) as c:  # type: ignore[arg-type]
        for op in registry():
            method = getattr(c, op)  # one typed method per operation
            reply = method(**examples[op])
            assert type(reply) is registry()[op].reply


def test_typed_results_and_info(client: Client) -> None:
    info = client.info()
    assert info.server in client.servers()
    post = client.condition_gaussian(mean=[0.0, 0.0], cov=[[1.0, 0.0], [0.0, 1.0]],
                                     H=[[1.0, 0.0]], y=[3.0])
    assert isinstance(post.mean, np.ndarray)
    np.testing.assert_allclose(post.mean, [3.0, 0.0])


@pytest.mark.parametrize("encoding", ["json", "binary"])
def test_a_request_model_is_sent_as_it_is(server: tuple[zh.Proc, str], encoding: str) -> None:
    from promplan.service.operations.promp import ConditionPrompRequest, model_from_promp
    from promplan.solvers.promp import Observation, fit_promp

    t = np.linspace(0, 1, 40)
    prior = fit_promp([np.stack([np.sin(2 * t + 0.1 * k), t], 1) for k in range(6)],
                      6).promp
    request = ConditionPrompRequest(promp=model_from_promp(prior), observations=[
        {"phase": 0.5, "value": [0.4, 0.5]}], n_steps=11)
    with Client(connect=[server[1]], timeout=20, encoding=encoding) as c:
        assert c.servers(wait=10)
        reply = c.condition_promp(request)
    want = prior.condition([Observation(0.5, np.array([0.4, 0.5]))]).promp
    np.testing.assert_allclose(reply.promp.mean, want.mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(reply.promp.cov, want.cov, rtol=1e-12, atol=1e-12)
    assert reply.mean is not None and reply.mean.shape == (11, 2)
    np.testing.assert_allclose(reply.mean[5], [0.4, 0.5], atol=1e-8)


@pytest.mark.parametrize(("key", "payload", "code"), [
    ("promplan/v1/condition_gaussian", b"{malformed", "invalid_request"),
    ("promplan/v1/condition_gaussian", b'{"schema": 1, "params": {"mean": "x"}}',
     "invalid_request"),
    ("promplan/v1/condition_gaussian",
     b'{"schema": 1, "params": {"mean": [NaN], "cov": [[1]], "H": [[1]], "y": [1]}}',
     "invalid_request"),
    ("promplan/v1/no_such_operation", b'{"schema": 1}', "invalid_request"),
    ("promplan/v1/info", b'{"schema": 99}', "unsupported_version"),
    ("promplan/v1/condition_gaussian", b'{"schema": 1, "params": {}}', "invalid_request"),
    # keys that are no public key: another key version, several chunks, no operation
    ("promplan/v2/info", b'{"schema": 1}', "unsupported_version"),
    ("promplan/v0/condition_promp", None, "unsupported_version"),
    ("promplan/v1/info/extra", b'{"schema": 1}', "invalid_request"),
    ("promplan/v1", None, "invalid_request"),
    ("promplan", None, "invalid_request"),
])
def test_bad_input_is_an_error_reply_and_the_server_keeps_serving(
        raw: zenoh.Session, key: str, payload: bytes, code: str) -> None:
    [(ok, doc)] = _raw_get(raw, key, payload)
    assert not ok and doc["error"]["code"] == code
    [(ok, _)] = _raw_get(raw, "promplan/v1/info")
    assert ok


def test_a_stray_key_error_names_the_supported_version_and_operations(
        raw: zenoh.Session) -> None:
    [(ok, doc)] = _raw_get(raw, "promplan/v2/info")
    assert not ok
    assert doc["error"]["field"] == "key"
    assert "'v2'" in doc["error"]["message"] and "supported: v1" in doc["error"]["message"]
    assert all(op in doc["error"]["message"] for op in registry())


@pytest.mark.parametrize("key", ["promplan/**", "promplan/*/info", "promplan/v1/*"])
def test_a_wildcard_get_under_promplan_gets_exactly_one_reply(
        raw: zenoh.Session, key: str) -> None:
    # the public queryable answers it (the key must name one operation); the stray
    # keys' queryable, which matches it too, stays silent
    for target in (zenoh.QueryTarget.BEST_MATCHING, zenoh.QueryTarget.ALL):
        replies = _raw_get(raw, key, consolidation=zenoh.ConsolidationMode.NONE,
                           target=target)
        assert len(replies) == 1, (key, target, replies)
        assert not replies[0][0] and replies[0][1]["error"]["code"] == "invalid_request"


def test_client_raises_the_service_codes(client: Client) -> None:
    with pytest.raises(InvalidRequest) as info:
        client.condition_gaussian(mean=[0.0], cov=[[1.0]], H=[[1.0, 2.0]], y=[1.0])
    assert info.value.field == "params.H" and info.value.request_id
    with pytest.raises(InvalidRequest):
        client.request_raw("no_such_operation", {})
    with pytest.raises(UnsupportedVersion):
        doc = client.session.get(f"promplan/v1/@{client.servers()[0]}/info",
                                 payload=b'{"schema": 0}', timeout=5)
        for reply in doc:
            from promplan.service.errors import error_from_code

            err = json.loads(reply.err.payload.to_bytes())["error"]
            raise error_from_code(err["code"], err["message"])


def test_huge_request_is_refused_without_harm(raw: zenoh.Session) -> None:
    big = json.dumps({"schema": 1, "params": {"y": [0.0] * 3_000_000}}).encode()
    assert len(big) > 16 * 1024 * 1024 * 0.5
    huge = big + b" " * (17 * 1024 * 1024 - len(big))
    [(ok, doc)] = _raw_get(raw, "promplan/v1/condition_gaussian", huge)
    assert not ok and doc["error"]["code"] == "invalid_request"
    assert doc["error"]["field"] == "payload"
    [(ok, _)] = _raw_get(raw, "promplan/v1/info")
    assert ok


def test_tiny_deadline_is_deadline_exceeded(raw: zenoh.Session, client: Client) -> None:
    body = {"schema": 1, "id": "late", "deadline_ms": 0.001, "params": {
        "mean": [0.0], "cov": [[1.0]], "H": [[1.0]], "y": [1.0]}}
    [(ok, doc)] = _raw_get(raw, "promplan/v1/condition_gaussian", json.dumps(body).encode())
    assert not ok and doc["error"]["code"] == "deadline_exceeded" and doc["id"] == "late"
    with pytest.raises(Timeout):  # a spent budget is refused before sending
        client.condition_gaussian(mean=[0.0], cov=[[1.0]], H=[[1.0]], y=[1.0], timeout=1e-9)


def test_1000_concurrent_requests_from_8_threads_none_lost(client: Client) -> None:
    results: dict[int, float] = {}
    errors: list[BaseException] = []
    lock = threading.Lock()

    def work(thread: int) -> None:
        try:
            for k in range(125):
                i = thread * 125 + k
                post = client.condition_gaussian(mean=[0.0], cov=[[1.0]], H=[[1.0]],
                                                 y=[float(i)])
                with lock:
                    results[i] = float(post.mean[0])
        except BaseException as exc:  # collected and re-raised below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(t,)) for t in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors[:3]
    assert sorted(results) == list(range(1000))
    assert all(results[i] == pytest.approx(float(i)) for i in range(1000))


def test_no_server_is_a_clear_no_responder() -> None:
    port = zh.free_port()
    with Client(connect=[zh.endpoint(port)], timeout=2, discovery_timeout=0.2,
                retries=0) as c, pytest.raises(NoResponder, match="no reply"):
        c.info()


def test_no_server_fails_after_one_discovery_wait_despite_retries() -> None:
    class Counting(Client):
        choices = 0

        def _choose(self, exclude: set[str]) -> str | None:
            Counting.choices += 1
            return super()._choose(exclude)

    port = zh.free_port()
    with Counting(connect=[zh.endpoint(port)], timeout=30, discovery_timeout=0.3,
                  retries=3) as c, pytest.raises(NoResponder, match="no reply"):
        c.info()
    assert Counting.choices == 1  # one discovery wait, not one per attempt
