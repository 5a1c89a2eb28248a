"""Helpers for the service tests: free ports, server/router subprocesses, raw sessions."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh

import promplan

#: Directory holding the promplan package that this test run imports.
ROOT = Path(promplan.__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [e.get("PYTHONPATH")])])
    return e


class Proc:
    """A promplan subprocess whose stderr is collected; ready when a line says so."""

    def __init__(self, args: Sequence[str], ready: str = "ready", timeout: float = 60,
                 new_session: bool = False) -> None:
        self.popen = subprocess.Popen([sys.executable, "-m", "promplan", *args],
                                      stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                                      env=env(), text=True, start_new_session=new_session)
        self.lines: list[str] = []
        self._ready = threading.Event()
        self._ready_text = ready
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        if not self._ready.wait(timeout):
            self.stop()
            raise RuntimeError("process not ready:\n" + "".join(self.lines))

    def _read(self) -> None:
        assert self.popen.stderr is not None
        for line in self.popen.stderr:
            self.lines.append(line)
            if self._ready_text in line:
                self._ready.set()
        self._ready.set()

    @property
    def server_id(self) -> str:
        for line in self.lines:
            if line.startswith("promplan server ") and "ready" in line:
                return line.split()[2]
        raise RuntimeError("no server id")

    def stop(self, timeout: float = 20) -> int:
        if self.popen.poll() is None:
            self.popen.terminate()
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self._reader.join(5)
        return int(self.popen.returncode)


def start_server(*, listen: Sequence[str] = (), connect: Sequence[str] = (),
                 workers: int = 2, extra: Sequence[str] = (),
                 new_session: bool = False) -> Proc:
    args = ["serve", "--workers", str(workers)]
    for ep in listen:
        args += ["--listen", ep]
    for ep in connect:
        args += ["--connect", ep]
    return Proc([*args, *extra], new_session=new_session)


def start_router(port: int, config: Path | None = None) -> Proc:
    args = ["router", "--listen", endpoint(port)]
    if config is not None:
        args += ["--config", str(config)]
    return Proc(args)


def raw_session(connect: Sequence[str], mode: str = "peer") -> zenoh.Session:
    """A plain Zenoh session (no promplan code)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def wait_for(predicate, timeout: float = 10.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return bool(predicate())


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone for our purposes
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


def children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid:
            out.append(int(entry.name))
    return out
