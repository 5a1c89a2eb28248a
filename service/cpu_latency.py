"""CPU-latency requests: keep idle CPUs polling, not halting, while requests flow.

Between two messages of a round trip a CPU is idle for a fraction of a millisecond, and
the kernel's cpuidle governor halts it; waking it costs every message. On a KVM guest
whose halt polling is off (``/sys/module/haltpoll/parameters/guest_halt_poll_ns`` = 0,
as on the machine the benchmarks run on) a zenoh-python echo round trip measured
0.265 ms halting and 0.115 ms polling, and the service benchmark's small conditioning
0.76-0.92 ms with the server's request off and 0.60-0.68 ms with it (interleaved runs).

Linux's PM QoS interface (``Documentation/power/pm_qos_interface.rst``) lets a process
ask for it: while a process holds ``/dev/cpu_dma_latency`` open with an s32 value
written, the governor keeps every CPU in idle states whose exit latency is at most that
many microseconds (0: the polling state). The request is **system-wide** and ends when
the file is closed. An idle CPU then spins instead of sleeping: power for latency, the
trade latency-critical robot processes make (``cyclictest`` requests 0 the same way).

:class:`CpuLatency` holds such a request in one of four modes (:data:`CPU_LATENCY_MODES`):

- ``"off"``: never.
- ``"hold"``: from construction to :meth:`CpuLatency.close`.
- ``"burst"``: from a request's arrival (:meth:`CpuLatency.touch`) until ``window_s``
  have passed without one, so an idle server costs nothing; the first request of a
  burst still pays the wake-ups.
- ``"auto"``: ``"burst"`` when this process may open the device (root, or a udev rule
  granting write access), else ``"off"``.

``promplan serve`` runs with ``"auto"``; :func:`~promplan.service.server.attach` and
:class:`~promplan.clients.Client` default to ``"off"`` (they live in processes that are
not promplan's to tune).
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import threading
import time
from collections.abc import Callable
from typing import Literal

from promplan.errors import InvalidInputError
from promplan.validation import check_choice, check_int, check_range

__all__ = [
    "CPU_LATENCY_DEVICE",
    "CPU_LATENCY_MODES",
    "CpuLatency",
    "CpuLatencyMode",
    "cpu_latency_from",
]

#: The PM QoS CPU-latency device of Linux.
CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"

CpuLatencyMode = Literal["auto", "burst", "hold", "off"]
#: The modes of :class:`CpuLatency`.
CPU_LATENCY_MODES: tuple[CpuLatencyMode, ...] = ("auto", "burst", "hold", "off")


class CpuLatency:
    """A PM QoS CPU-latency request held by mode (see the module docstring).

    Parameters
    ----------
    mode : {"auto", "burst", "hold", "off"}
        When the request is held.
    max_latency_us : int
        The exit latency asked for [us], >= 0 (0: idle CPUs poll).
    window_s : float
        ``"burst"``: how long after the last request the request is kept [s], > 0.
    device : str
        The PM QoS device (another path only in tests).
    log : callable, optional
        Receives one line when ``"auto"`` falls back to ``"off"``.

    Raises
    ------
    InvalidInputError
        An unknown mode (the message lists the valid ones), a bad number, or ``"burst"`` /
        ``"hold"`` when ``device`` cannot be opened for writing.
    """

    def __init__(self, mode: str = "off", *, max_latency_us: int = 0, window_s: float = 0.05,
                 device: str = CPU_LATENCY_DEVICE,
                 log: Callable[[str], None] | None = None) -> None:
        check_choice("cpu_latency", mode, CPU_LATENCY_MODES)
        self.max_latency_us = check_int("max_latency_us", max_latency_us, 0, 2**31 - 1)
        self.window_s = check_range("window_s", window_s, 0.0, None, low_open=True)
        self.device = device
        self.mode: CpuLatencyMode = "off"  # (resolved: never "auto")
        self._fd: int | None = None
        self._last = -math.inf
        self._closed = False
        self._wake = threading.Condition()
        self._thread: threading.Thread | None = None
        if mode == "off":
            return
        try:
            self._open()
        except OSError as exc:
            if mode != "auto":
                raise InvalidInputError(
                    "cpu_latency", f"'auto' or 'off', or a process that may write "
                    f"{device} (root, or a udev rule granting write access) for {mode!r}",
                    f"{mode!r}: {exc}") from exc
            if log is not None:
                log(f"cpu latency: 'auto' stays off ({device}: {exc.strerror})")
            return
        if mode == "hold":
            self.mode = "hold"
            return
        self.mode = "burst"
        self._release()  # (the probe's request: none until a request arrives)
        self._thread = threading.Thread(target=self._expire, name="promplan-cpu-latency",
                                        daemon=True)
        self._thread.start()

    @property
    def engaged(self) -> bool:
        """Whether the request is held now."""
        return self._fd is not None

    def touch(self) -> None:
        """A request arrived: in ``"burst"`` mode, hold the request (for ``window_s``
        from now). Costs a clock read while held."""
        if self.mode != "burst":
            return
        self._last = time.monotonic()
        if self._fd is None:
            with self._wake:
                if self._fd is None and not self._closed:
                    try:
                        self._open()
                    except OSError:  # (the device went away: latency, not correctness)
                        return
                    self._wake.notify()

    def close(self) -> None:
        """Release the request and stop the expiry thread; idempotent."""
        with self._wake:
            self._closed = True
            self._release()
            self._wake.notify()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()

    def __enter__(self) -> CpuLatency:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open(self) -> None:
        fd = os.open(self.device, os.O_WRONLY)
        try:
            os.write(fd, struct.pack("i", self.max_latency_us))
        except OSError:
            os.close(fd)
            raise
        self._fd = fd

    def _release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)

    def _expire(self) -> None:
        """``"burst"``: release the request once ``window_s`` passed without a request."""
        with self._wake:
            while not self._closed:
                if self._fd is None:
                    self._wake.wait()
                    continue
                idle = time.monotonic() - self._last
                if idle >= self.window_s:
                    self._release()
                    # a touch that saw the request still held while it was released
                    # (it reads the fd without the lock): hold it again for that one
                    if time.monotonic() - self._last < self.window_s:
                        with contextlib.suppress(OSError):  # (latency, not correctness)
                            self._open()
                else:
                    self._wake.wait(self.window_s - idle)


def cpu_latency_from(request: str | CpuLatency,
                     log: Callable[[str], None] | None = None) -> CpuLatency:
    """The request given, or a :class:`CpuLatency` of that mode (a server's or client's
    ``cpu_latency`` argument)."""
    return request if isinstance(request, CpuLatency) else CpuLatency(request, log=log)
