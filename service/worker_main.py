"""Entry point of a worker process: ``python -m promplan.service.worker_main SERVER_ID LIMITS``.

Reads request frames on stdin and writes frames on the original stdout (``print`` in
operations goes to stderr). A frame is a 4-byte little-endian length and a pickled
tuple; see :mod:`promplan.service.workers` for the protocol. Started by the server
(trusted pipes only).
"""

from __future__ import annotations

import json
import os
import pickle
import signal
import struct
import sys
import threading
import time
from typing import IO, Any

__all__ = ["STOP_SIGNALS", "main", "read_frame", "write_frame"]

_HEADER = struct.Struct("<I")
#: Signals a worker ignores: its server stops it (the server blocks them around the
#: spawn, so none interrupts the worker before :func:`main` ignores them).
STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})


def write_frame(out: IO[bytes], message: Any) -> None:
    """Write one frame (length + pickle) and flush."""
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    out.write(_HEADER.pack(len(data)) + data)
    out.flush()


def _read_exact(fd: int, n: int) -> bytes:
    chunks = []
    while n:
        chunk = os.read(fd, n)
        if not chunk:
            raise EOFError("pipe closed")
        chunks.append(chunk)
        n -= len(chunk)
    return b"".join(chunks)


def read_frame(fd: int) -> Any:
    """Read one frame from file descriptor ``fd`` (EOFError when the pipe closes)."""
    (n,) = _HEADER.unpack(_read_exact(fd, _HEADER.size))
    return pickle.loads(_read_exact(fd, n))


def main(argv: list[str]) -> int:
    """Serve request frames until EOF or a ``None`` frame; 0 also when the server's
    pipes are gone (it stopped or died, also during this worker's start-up): a worker
    whose server went away exits quietly, never with a traceback."""
    # The server owns its workers: a Ctrl-C or a SIGTERM sent to the whole process group
    # (a terminal, a service manager) stops the server, which drains and stops them; were
    # they to die first, it would replace them on its way out. They exit on their pipe's
    # EOF when the server goes, however it goes. (Ignored before unblocked: a signal
    # that arrived during the start-up, pending since, is discarded.)
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # stray prints must not corrupt the frame stream
    try:
        return _serve(argv, out)
    except (EOFError, OSError):  # (BrokenPipeError: the pipe's reader closed it)
        # the server is gone: nothing to report to, and nothing left to flush at exit
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, out.fileno())
        os.close(null)
        return 0


#: How often a worker checks that its server process is still its parent [s].
WATCH_PERIOD = 0.2


def watch_server(parent: int, period: float = WATCH_PERIOD) -> None:
    """End this process as soon as its server (``parent``) is gone, even in the middle of
    a request (its pipe's EOF is only read between requests, and a long one would run on
    with nothing to stop it: the server's deadline guard died with it). Run on a daemon
    thread: a killed server's workers are re-parented, which ``os.getppid`` shows."""
    while True:
        time.sleep(period)
        if os.getppid() != parent:
            os._exit(0)


def _serve(argv: list[str], out: IO[bytes]) -> int:
    from promplan.service.dispatch import serve_request
    from promplan.service.operations import Limits, registry

    threading.Thread(target=watch_server, args=(os.getppid(),), name="promplan-watch",
                     daemon=True).start()
    server_id = argv[0]
    limits = Limits(**json.loads(argv[1]))
    registry()
    write_frame(out, ("ready", os.getpid()))
    fd = sys.stdin.fileno()
    while True:
        try:
            message = read_frame(fd)
        except (EOFError, OSError):
            return 0
        if message is None:
            return 0
        operation, payload, fmt, received_at = message
        reply = serve_request(operation, payload, fmt, received_at=received_at,
                              server_id=server_id, limits=limits,
                              on_deadline=lambda at: write_frame(out, ("deadline", at)))
        write_frame(out, ("reply", *reply))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
