"""``promplan router``: a Zenoh router from this package (a session in router mode).

zenohd is not on PyPI; a Python session opened with mode "router" routes, with the same
JSON5 configuration zenohd reads (listen/connect endpoints, TLS/mTLS, access control,
user/password). Servers and clients on several machines meet through routers.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import zenoh

from promplan.service.config import router_config

__all__ = ["open_router"]


def open_router(config: str | Path | None = None, *, listen: Sequence[str] | None = None,
                connect: Sequence[str] | None = None) -> zenoh.Session:
    """Open a router session (close it to stop routing)."""
    return zenoh.open(router_config(config, listen=listen, connect=connect))
