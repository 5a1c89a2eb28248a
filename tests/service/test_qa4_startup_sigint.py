"""QA round 4: Ctrl-C during ``promplan serve`` start-up prints one line, no traceback.

The server is interrupted right after it spawned its workers (they are still importing):
it exits; its workers find their pipe gone (a broken pipe writing "ready", or EOF) and
must exit quietly. Interrupting the server alone is what QA did; interrupting the whole
process group is what a terminal's Ctrl-C does (the workers then get SIGINT during
their interpreter's start-up too).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import promplan_zenoh_helpers as zh
import pytest


def _spawned(pid: int, n: int, timeout: float = 60.0) -> list[int]:
    """Children of ``pid`` as soon as there are ``n`` (polled every few ms)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        kids = zh.children(pid)
        if len(kids) >= n:
            return kids
        time.sleep(0.002)
    raise AssertionError(f"the server did not spawn {n} workers")


@pytest.mark.parametrize("whole_group", [False, True], ids=["server", "process-group"])
def test_ctrl_c_right_after_the_workers_are_spawned_prints_no_traceback(
        whole_group: bool) -> None:
    server = subprocess.Popen(
        [sys.executable, "-m", "promplan", "serve", "--listen", zh.endpoint(zh.free_port()),
         "--workers", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=zh.env(), text=True,
        start_new_session=True)
    try:
        workers = _spawned(server.pid, 2)
        if whole_group:
            os.killpg(server.pid, signal.SIGINT)
        else:
            os.kill(server.pid, signal.SIGINT)
        # (stderr reaches EOF once the workers, which share it, have exited too)
        _, err = server.communicate(timeout=60)
    finally:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait()
    assert "Traceback" not in err, err
    assert server.returncode == 130, (server.returncode, err)
    assert err.splitlines() == ["promplan serve: interrupted"], err
    assert zh.wait_for(lambda: not any(zh.pid_alive(p) for p in workers), 10)
