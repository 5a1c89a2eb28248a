"""A program that ends with a Client or Server still open exits cleanly.

zenoh-python runs callbacks on a non-daemon thread; without the exit hook of
``promplan.service.lifecycle`` the interpreter would wait for it forever.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import promplan_zenoh_helpers as zh

PROGRAM = textwrap.dedent("""
    import sys
    from promplan.clients.client import Client
    from promplan.service.config import server_config
    from promplan.service.server import serve

    server = serve(server_config(listen=[sys.argv[1]]), workers=1, log=lambda _m: None)
    client = Client(connect=[sys.argv[1]])
    print(client.info().version, server.worker_pids[0], flush=True)
    # neither client.close() nor server.close(): the program just ends
""")


def test_open_client_and_server_do_not_block_interpreter_exit() -> None:
    ep = zh.endpoint(zh.free_port())
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [p for p in (os.environ.get("PYTHONPATH"),) if p] + sys.path))
    done = subprocess.run([sys.executable, "-c", PROGRAM, ep], capture_output=True,
                          text=True, timeout=60, env=env)
    assert done.returncode == 0, done.stderr
    version, worker_pid = done.stdout.split()
    import promplan

    assert version == promplan.__version__
    assert zh.wait_for(lambda: not zh.pid_alive(int(worker_pid)), 10)  # worker stopped too
