"""Closing Zenoh-holding objects before the interpreter waits for its threads.

zenoh-python runs Python callbacks (a liveliness subscriber, a callback queryable) on a
non-daemon thread that ends only when the callback is undeclared. A :class:`Client` or
:class:`Server` left open when the program ends would therefore keep the interpreter
waiting forever at exit (``threading._shutdown`` joins non-daemon threads before any
``atexit`` handler runs). :func:`close_before_exit` registers a hook that closes such an
object at that point, if it is still alive and open.
"""

from __future__ import annotations

import atexit
import contextlib
import threading
import weakref
from typing import Protocol

__all__ = ["close_before_exit"]


class Closeable(Protocol):
    """Anything with an idempotent ``close()``."""

    def close(self) -> None:
        """Release the resources."""


def close_before_exit(obj: Closeable) -> None:
    """Close ``obj`` when the main thread ends, before non-daemon threads are joined
    (a weak reference: the hook does not keep ``obj`` alive)."""
    ref = weakref.ref(obj)

    def hook() -> None:
        target = ref()
        if target is not None:
            with contextlib.suppress(Exception):
                target.close()

    # the hook list that concurrent.futures uses for the same reason (Python >= 3.9)
    register = getattr(threading, "_register_atexit", None)
    try:
        if register is not None:
            register(hook)
        else:  # pragma: no cover - older interpreters
            atexit.register(hook)
    except RuntimeError:  # the interpreter is already shutting down
        pass
