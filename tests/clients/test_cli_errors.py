"""The command line's failures: one ``promplan <command>: error: ...`` line, an exit code,
never a traceback (bad files, bad JSON, taken ports, nonsensical limits, broken pipes)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import promplan_zenoh_helpers as zh
import pytest


def _cli(*args: str, stdin: str = "") -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "promplan", *args], capture_output=True,
                          text=True, env=zh.env(), timeout=60, input=stdin)


def _one_error_line(done: subprocess.CompletedProcess[str], command: str, code: int,
                    *names: str) -> str:
    """The run failed with ``code`` and one stderr line naming ``names``, no traceback."""
    assert done.returncode == code, (done.returncode, done.stderr)
    assert "Traceback" not in done.stderr, done.stderr
    lines = done.stderr.strip().splitlines()
    last = lines[-1]
    assert last.startswith(f"promplan {command}: error: "), done.stderr
    for name in names:
        assert name in last, (name, last)
    return last


def test_unreadable_and_malformed_request_files_exit_2(tmp_path: Path) -> None:
    missing = tmp_path / "nonexistent.json"
    _one_error_line(_cli("call", "reps", str(missing)), "call", 2, str(missing),
                    "No such file")
    line = _one_error_line(_cli("call", "reps", "-", stdin="{oops"), "call", 2, "stdin",
                           "JSON", "line 1 column 2")
    assert "oops" not in line or "invalid JSON" in line
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    _one_error_line(_cli("call", "reps", str(listed)), "call", 2, str(listed),
                    "JSON object", "list")
    _one_error_line(_cli("call", "reps", str(tmp_path)), "call", 2, str(tmp_path))
    # batch: the requests file is read before any connection is made
    _one_error_line(_cli("batch", str(missing), "-o", str(tmp_path / "out.jsonl"),
                         "--connect", "tcp/127.0.0.1:1"), "batch", 2, str(missing))
    requests = tmp_path / "in.jsonl"
    requests.write_text('{"operation": "info"}\n{oops\n')
    _one_error_line(_cli("batch", str(requests), "-o", str(tmp_path / "out.jsonl")),
                    "batch", 2, f"{requests}:2")
    requests.write_bytes(b'{"operation": "info"}\n{"id": "\xff"}\n')
    _one_error_line(_cli("batch", str(requests), "-o", str(tmp_path / "out.jsonl")),
                    "batch", 2, f"{requests}:2", "UTF-8")
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe{}")
    _one_error_line(_cli("call", "reps", str(binary)), "call", 2, str(binary), "UTF-8")
    requests.write_text('{"operation": "info"}\n')
    out = tmp_path / "no" / "such" / "dir" / "out.jsonl"
    _one_error_line(_cli("batch", str(requests), "-o", str(out)), "batch", 2, str(out))


def test_taken_listen_port_is_one_line_for_router_and_serve() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        ep = zh.endpoint(s.getsockname()[1])
        for command in ("router", "serve"):
            line = _one_error_line(_cli(command, "--listen", ep), command, 2, ep,
                                   "Address already in use")
            assert ".rs:" not in line  # no Rust source locations


@pytest.mark.parametrize(("option", "value", "valid"), [
    ("--max-queue", "-1", ">= 1"), ("--max-request-bytes", "0", ">= 1"),
    ("--workers", "0", ">= 1"), ("--inline-bytes", "-5", ">= 0"),
    ("--default-deadline-ms", "-1", "> 0"), ("--max-deadline-ms", "nan", "> 0"),
    ("--max-queue", "many", ">= 1"),
])
def test_serve_refuses_nonsensical_limits_at_parsing(option: str, value: str,
                                                     valid: str) -> None:
    done = _cli("serve", option, value)
    line = _one_error_line(done, "serve", 2, f"argument {option}", valid, repr(value))
    assert "usage: promplan serve" in done.stderr and "ready" not in done.stderr, line


def test_option_ranges_across_commands() -> None:
    _one_error_line(_cli("serve", "--default-deadline-ms", "5000", "--max-deadline-ms",
                         "4000"), "serve", 2, "--default-deadline-ms", "--max-deadline-ms")
    for command in ("call", "info", "batch"):
        args = {"call": ["info"], "info": [], "batch": ["x.jsonl", "-o", "y.jsonl"]}[command]
        _one_error_line(_cli(command, *args, "--timeout", "-1"), command, 2, "--timeout",
                        "> 0")
    _one_error_line(_cli("batch", "x.jsonl", "-o", "y.jsonl", "-j", "0"), "batch", 2,
                    "--concurrency", ">= 1")


def _closed_stdout(*args: str) -> tuple[int, str]:
    """Run with a stdout pipe whose reader is gone before anything is written."""
    proc = subprocess.Popen([sys.executable, "-m", "promplan", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=zh.env())
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read()
    return proc.wait(60), err


@pytest.mark.parametrize("command", ["call", "info"])
def test_closed_stdout_is_one_line_and_exit_141(endpoint: str, command: str) -> None:
    args = ["call", "info"] if command == "call" else ["info"]
    code, err = _closed_stdout(*args, "--connect", endpoint)
    assert code == 141, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert err.strip().splitlines() == [
        f"promplan {command}: error: the standard output was closed before the output "
        "was written (broken pipe)"]


def test_error_reply_keeps_exit_1_and_prints_the_error(endpoint: str) -> None:
    done = _cli("call", "condition_gaussian", "-", "--connect", endpoint,
                stdin=json.dumps({"mean": [0.0], "cov": [[1.0]], "H": [[1.0, 1.0]],
                                  "y": [1.0]}))
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert json.loads(done.stdout)["error"]["code"] == "invalid_request"
    assert done.stderr.startswith("promplan call: error: invalid_request")
    nobody = _cli("call", "info", "--connect", zh.endpoint(zh.free_port()), "--timeout", "1")
    _one_error_line(nobody, "call", 1, "no reply")


def test_an_unknown_option_is_named_by_its_subcommand() -> None:
    _one_error_line(_cli("call", "info", "--bogus"), "call", 2,
                    "unrecognized arguments: --bogus")
    _one_error_line(_cli("serve", "--workers", "1", "--frobnicate", "3"), "serve", 2,
                    "--frobnicate")


def test_demo_refuses_out_of_range_options_before_any_work(tmp_path: Path) -> None:
    for option, value in (("--rollouts", "0"), ("--rollouts", "1"), ("--iterations", "-1"),
                          ("--workers", "0")):
        _one_error_line(_cli("demo", "--out", str(tmp_path / "x"), option, value), "demo", 2,
                        option)
        assert not (tmp_path / "x").exists()
