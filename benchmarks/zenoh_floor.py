"""Reference servers for the service benchmark: what plain zenoh-python costs.

``python -m benchmarks.zenoh_floor <endpoint> echo|condition`` serves ``floor/*`` on a
peer listening on ``endpoint`` until stdin closes:

- ``echo`` replies a fixed payload of ``REPLY_BYTES`` (the size of a small conditioning
  reply): the zenoh-python round trip with no work at all.
- ``condition`` parses the JSON query, conditions a prebuilt ProMP on one via-point with
  the library (``ProMP.condition``) and replies the posterior mean and covariance as
  JSON (orjson): the round trip plus the library call, without promplan's envelope,
  validation, model conversion or typed replies.

The service benchmark subtracts these from promplan's own round trip, so the table shows
what the transport costs on this machine and what promplan adds on top.
"""

from __future__ import annotations

import json
import sys
import threading
from typing import Any

import numpy as np
import orjson
import zenoh

__all__ = ["KEY", "REPLY_BYTES", "main", "small_promp"]

#: Key expression the reference servers answer.
KEY = "floor/*"
#: Payload size [bytes] of the echo reply.
REPLY_BYTES = 1500


def small_promp() -> Any:
    """The benchmark's small ProMP: 2 DoF x 5 basis functions, fitted to 8 demos."""
    from promplan.solvers.promp import fit_promp

    t = np.linspace(0, 1, 50)
    demos = [np.stack([np.sin(2 * t + 0.1 * k), np.cos(t) + 0.05 * k], 1) for k in range(8)]
    return fit_promp(demos, 5).promp


def _handler(mode: str) -> Any:
    if mode == "echo":
        payload = b"x" * REPLY_BYTES
        return lambda _query_payload: payload
    from promplan.solvers.promp import Observation

    promp = small_promp()

    def condition(query_payload: bytes) -> bytes:
        doc = orjson.loads(query_payload)
        value = np.asarray(doc["value"], dtype=float)
        post = promp.condition([Observation(float(doc["phase"]), value)]).promp
        return orjson.dumps({"mean": post.mean, "cov": post.cov},
                            option=orjson.OPT_SERIALIZE_NUMPY)

    return condition


def main(endpoint: str, mode: str) -> None:
    """Serve ``KEY`` on a peer listening on ``endpoint`` until stdin closes."""
    if mode not in ("echo", "condition"):
        raise SystemExit(f"mode must be 'echo' or 'condition', got {mode!r}")
    handle = _handler(mode)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    with zenoh.open(conf) as session:
        queryable = session.declare_queryable(KEY, zenoh.handlers.FifoChannel(1024),
                                              complete=True)

        def serve() -> None:
            while True:
                try:
                    query = queryable.handler.recv()
                except zenoh.ZError:
                    return
                with query:
                    body = query.payload.to_bytes() if query.payload is not None else b""
                    query.reply(query.key_expr, handle(body))

        thread = threading.Thread(target=serve, daemon=True)
        thread.start()
        print("ready", file=sys.stderr, flush=True)
        sys.stdin.read()  # the benchmark closes our stdin to stop us
        queryable.undeclare()
        thread.join()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
