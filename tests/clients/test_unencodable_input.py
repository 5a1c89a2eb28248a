"""Values no encoding can carry (NaN, inf, a set) given to the client, ``promplan call``,
``promplan batch`` and the in-process ``operations.call``: an ``invalid_request`` error
naming the field (a ``PromplanError``), never a bare ``ValueError`` or a dead batch."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import promplan_zenoh_helpers as zh
import pytest

from promplan.clients.batch import run_batch
from promplan.clients.client import Client
from promplan.errors import PromplanError
from promplan.service.codec import encode_request
from promplan.service.errors import InvalidRequest
from promplan.service.operations import call


@pytest.mark.parametrize("fmt", ["json", "binary"])
@pytest.mark.parametrize(("params", "field", "what"), [
    ({"returns": [1.0, math.nan], "epsilon": 0.5}, "params.returns[1]", "nan"),
    ({"returns": [1.0, 2.0], "epsilon": math.inf}, "params.epsilon", "inf"),
    ({"a": [[1.0], [2.0, -math.inf]]}, "params.a[1][1]", "-inf"),
    ({"returns": {1.0, 2.0}}, "params.returns", "a set"),
    ({"x": np.float64("nan")}, "params.x", "nan"),
])
def test_encode_request_names_the_field(fmt: str, params: dict[str, object], field: str,
                                        what: str) -> None:
    with pytest.raises(InvalidRequest) as info:
        encode_request({"schema": 1, "id": "r-1", "params": params}, fmt,  # type: ignore[arg-type]
                       request_id="r-1")
    assert info.value.field == field and info.value.request_id == "r-1"
    assert what in info.value.message


def test_an_array_holding_nan_is_refused_in_json_and_carried_raw_in_binary() -> None:
    msg = {"schema": 1, "params": {"promp": {"mean": np.array([1.0, np.nan])}}}
    with pytest.raises(InvalidRequest) as info:
        encode_request(msg, "json")
    assert info.value.field == "params.promp.mean"
    assert "NaN or inf" in info.value.message
    assert encode_request(msg, "binary")  # the server's validation refuses it


def test_encode_request_encodes_valid_messages_as_encode_does() -> None:
    from promplan.service.codec import encode

    msg = {"schema": 1, "id": "r", "params": {"a": np.arange(3.0), "b": [1, 2.5, None]}}
    assert encode_request(msg, "json") == encode(msg, "json")
    assert encode_request(msg, "binary") == encode(msg, "binary")


def test_in_process_call_raises_invalid_request_with_the_wire_field() -> None:
    with pytest.raises(InvalidRequest) as info:
        call("reps", {"returns": [1.0, math.nan], "epsilon": 0.5})
    assert isinstance(info.value, PromplanError) and isinstance(info.value, ValueError)
    assert info.value.field == "params.returns"
    with pytest.raises(InvalidRequest) as info:
        call("reps", {"returns": [1.0, 2.0], "epsilon": "half"})
    assert info.value.field == "params.epsilon"


@pytest.mark.parametrize("encoding", ["json", "binary"])
def test_client_refuses_nan_with_a_promplan_error_and_keeps_working(
        endpoint: str, encoding: str) -> None:
    with Client(connect=[endpoint], encoding=encoding) as c:  # type: ignore[arg-type]
        c.servers(wait=5)
        with pytest.raises(InvalidRequest) as info:
            c.reps(returns=[1.0, float("nan")], epsilon=0.5)
        assert info.value.field == "params.returns[1]"
        with pytest.raises(InvalidRequest) as info:
            c.reps(returns={1.0, 2.0}, epsilon=0.5)
        assert info.value.field == "params.returns"
        assert all(n == 0 for n in c.outstanding().values())  # the server was released
        assert c.reps(returns=[1.0, 2.0, 3.0], epsilon=0.5).weights[2] > 0.3


def test_batch_records_an_unencodable_line_and_finishes_the_rest(
        endpoint: str, tmp_path: Path) -> None:
    requests, results = tmp_path / "in.jsonl", tmp_path / "out.jsonl"
    lines = [json.dumps({"id": f"q{i}", "operation": "reps",
                         "params": {"returns": [1.0, 2.0, float(i)], "epsilon": 0.5}})
             for i in range(5)]
    lines[2] = lines[2].replace("2.0]", "1e400]")  # json reads it as inf
    requests.write_text("\n".join(lines) + "\n")
    with Client(connect=[endpoint]) as c:
        first = run_batch(requests, results, c, concurrency=2, progress=False)
        assert (first.ok, first.failed, first.pending) == (4, 1, 0)
        again = run_batch(requests, results, c, concurrency=2, progress=False)
    assert (again.skipped, again.ok, again.failed) == (5, 0, 0)
    docs = {d["id"]: d for d in map(json.loads, results.read_text().splitlines())}
    assert sorted(docs) == [f"q{i}" for i in range(5)]
    assert docs["q2"]["ok"] is False
    assert docs["q2"]["error"]["code"] == "invalid_request"
    assert docs["q2"]["error"]["field"] == "params.returns[2]"
    assert all(docs[f"q{i}"]["ok"] for i in (0, 1, 3, 4))


def test_call_command_reports_nan_as_an_error_reply(endpoint: str, tmp_path: Path) -> None:
    request = tmp_path / "nan.json"
    request.write_text('{"returns": [1.0, NaN, 3.0], "epsilon": 0.5}')
    done = subprocess.run([sys.executable, "-m", "promplan", "call", "reps", str(request),
                           "--connect", endpoint], capture_output=True, text=True,
                          env=zh.env(), timeout=120)
    assert done.returncode == 1
    assert "Traceback" not in done.stderr
    reply = json.loads(done.stdout)
    assert reply["error"]["code"] == "invalid_request"
    assert reply["error"]["field"] == "params.returns[1]"
    assert done.stderr.startswith("promplan call: error: invalid_request")
