"""CPU-latency requests (``promplan.service.cpu_latency``): modes, burst expiry, the real
PM QoS device when this process may write it, and a server holding one while it serves.

A regular file stands in for ``/dev/cpu_dma_latency`` where a test needs to see what was
written: the request is open exactly while the file descriptor is.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import promplan_zenoh_helpers as zh
import pytest

from promplan.clients.client import Client
from promplan.errors import InvalidInputError
from promplan.service.config import server_config
from promplan.service.cpu_latency import CPU_LATENCY_DEVICE, CPU_LATENCY_MODES, CpuLatency
from promplan.service.server import serve


def _written(path: Path) -> int:
    """The s32 value last written to the stand-in device."""
    return int(struct.unpack("i", path.read_bytes()[:4])[0])


def test_unknown_mode_lists_the_valid_ones() -> None:
    with pytest.raises(InvalidInputError, match="cpu_latency") as info:
        CpuLatency("fast")
    for mode in CPU_LATENCY_MODES:
        assert repr(mode) in str(info.value)


@pytest.mark.parametrize(("kwargs", "field"), [({"max_latency_us": -1}, "max_latency_us"),
                                               ({"max_latency_us": 1.5}, "max_latency_us"),
                                               ({"window_s": 0.0}, "window_s"),
                                               ({"window_s": float("nan")}, "window_s")])
def test_bad_numbers_are_refused_by_name(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(InvalidInputError, match=field):
        CpuLatency("off", **kwargs)  # type: ignore[arg-type]


def test_off_never_opens_the_device(tmp_path: Path) -> None:
    device = tmp_path / "missing" / "device"  # (opening it would fail)
    with CpuLatency("off", device=str(device)) as request:
        request.touch()
        assert request.mode == "off" and not request.engaged


def test_hold_writes_the_latency_until_closed(tmp_path: Path) -> None:
    device = tmp_path / "device"
    device.touch()
    request = CpuLatency("hold", max_latency_us=7, device=str(device))
    assert request.mode == "hold" and request.engaged
    assert _written(device) == 7
    request.close()
    assert not request.engaged
    request.close()  # idempotent


def test_burst_holds_while_requests_arrive_and_expires(tmp_path: Path) -> None:
    device = tmp_path / "device"
    device.touch()
    with CpuLatency("burst", window_s=0.05, device=str(device)) as request:
        assert request.mode == "burst" and not request.engaged  # nothing until a request
        request.touch()
        assert request.engaged and _written(device) == 0
        assert zh.wait_for(lambda: not request.engaged, 5)  # expired after the window
        request.touch()  # a new burst
        assert request.engaged
    assert not request.engaged


def test_burst_stays_engaged_while_touched(tmp_path: Path) -> None:
    device = tmp_path / "device"
    device.touch()
    import time

    with CpuLatency("burst", window_s=0.5, device=str(device)) as request:
        end = time.monotonic() + 1.5  # three windows, touched every 10 ms
        while time.monotonic() < end:
            request.touch()
            assert request.engaged
            time.sleep(0.01)


@pytest.mark.parametrize("mode", ["burst", "hold"])
def test_explicit_mode_on_an_unwritable_device_is_an_error(tmp_path: Path, mode: str) -> None:
    device = tmp_path / "missing" / "device"
    with pytest.raises(InvalidInputError, match="cpu_latency") as info:
        CpuLatency(mode, device=str(device))
    assert "'auto' or 'off'" in str(info.value)


def test_auto_falls_back_to_off_with_a_log_line(tmp_path: Path) -> None:
    lines: list[str] = []
    request = CpuLatency("auto", device=str(tmp_path / "missing" / "device"),
                         log=lines.append)
    assert request.mode == "off" and not request.engaged
    assert len(lines) == 1 and "stays off" in lines[0]


def test_auto_is_burst_when_the_device_opens(tmp_path: Path) -> None:
    device = tmp_path / "device"
    device.touch()
    with CpuLatency("auto", device=str(device)) as request:
        assert request.mode == "burst"


def _effective_latency() -> int:
    """The kernel's aggregate CPU-latency constraint [us] (reading the device)."""
    with open(CPU_LATENCY_DEVICE, "rb") as f:
        return int(struct.unpack("i", f.read(4))[0])


def test_the_kernel_applies_a_held_request() -> None:
    if not os.access(CPU_LATENCY_DEVICE, os.W_OK):
        pytest.skip(f"{CPU_LATENCY_DEVICE} is not writable by this process")
    with CpuLatency("hold", max_latency_us=0) as request:
        assert request.engaged
        assert _effective_latency() == 0


def test_server_engages_its_request_while_serving(tmp_path: Path) -> None:
    device = tmp_path / "device"
    device.touch()
    ep = zh.endpoint(zh.free_port())
    request = CpuLatency("burst", window_s=30.0, device=str(device))
    server = serve(server_config(listen=[ep]), workers=1, log=lambda _m: None,
                   cpu_latency=request)
    try:
        assert server.cpu_latency is request and not request.engaged
        with Client(connect=[ep]) as client:
            assert client.info().version  # a served request engages it
        assert request.engaged and _written(device) == 0
    finally:
        server.close()
    assert not request.engaged  # released with the server


def test_server_refuses_an_unknown_mode() -> None:
    with pytest.raises(InvalidInputError, match="cpu_latency"):
        serve(server_config(listen=[zh.endpoint(zh.free_port())]), workers=1,
              log=lambda _m: None, cpu_latency="always")


def test_client_holds_its_own_request_while_its_requests_flow(tmp_path: Path) -> None:
    device = tmp_path / "client-device"
    device.touch()
    ep = zh.endpoint(zh.free_port())
    server = serve(server_config(listen=[ep]), workers=1, log=lambda _m: None,
                   cpu_latency="off")
    try:
        request = CpuLatency("burst", window_s=30.0, device=str(device))
        with Client(connect=[ep], cpu_latency=request) as client:
            assert not request.engaged
            assert client.info().version
            assert request.engaged and _written(device) == 0
        assert not request.engaged  # released with the client
        with Client(connect=[ep]) as plain:  # the default: none
            assert plain.cpu_latency.mode == "off"
        with pytest.raises(InvalidInputError, match="cpu_latency"):
            Client(connect=[ep], cpu_latency="fast")
    finally:
        server.close()


def test_a_server_that_fails_to_start_releases_its_request(tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    """QA8: a failure after the request was taken (the worker pool, the queryables)
    left it held; it is released with the failure."""
    import promplan.service.server as server_module

    def broken(*_a: object, **_k: object) -> None:
        raise RuntimeError("the queryable could not be declared")

    device = tmp_path / "device"
    device.touch()
    request = CpuLatency("hold", device=str(device))
    monkeypatch.setattr(server_module, "Election", broken)
    with pytest.raises(RuntimeError, match="queryable"):
        serve(server_config(listen=[zh.endpoint(zh.free_port())]), workers=1,
              log=lambda _m: None, cpu_latency=request)
    assert not request.engaged
