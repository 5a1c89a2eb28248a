"""Service overhead: round trips vs in-process calls, worker throughput, encodings.

Run: ``PYTHONPATH=. python -m benchmarks service`` (``--quick``: fewer requests).
Servers run as separate processes (``promplan serve``) on a free loopback port.

The round trips are measured twice: with the scheduler's default placement, and (on a
machine with 2 or more CPUs) with the client pinned to one CPU and the server to another,
as latency benchmarks usually run, so the two processes never wait for each other's CPU.
A first table gives the machine's own wake-up cost (a loopback TCP ping-pong between two
threads, and on a KVM guest its ``haltpoll`` idle polling): every round trip pays it
several times. Servers run as ``promplan serve`` does by default (``--cpu-latency auto``:
a PM QoS request keeps idle CPUs polling while requests flow, when the process may make
it); one row repeats the JSON conditioning with ``--cpu-latency off``.
"""

from __future__ import annotations

import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np

import promplan
from benchmarks.common import median_time, print_table
from benchmarks.zenoh_floor import small_promp
from promplan.service.cpu_latency import CPU_LATENCY_DEVICE

_ROOT = str(Path(promplan.__file__).resolve().parent.parent)
#: Rounds of the round-trip measurements (each with fresh servers): run to run, the
#: medians on this VM vary by 10-30 %.
ROUNDS = 3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _server_env() -> dict[str, str]:
    """Environment of a server process: this checkout importable, single-threaded BLAS
    (as ``promplan serve`` sets for itself)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [_ROOT, *filter(None, [os.environ.get("PYTHONPATH")])]))
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    return env


def _pin_to(cpu: int | None) -> Any:
    """A ``preexec_fn`` pinning the child (and every thread it starts) to ``cpu``."""
    if cpu is None:
        return None
    return lambda: os.sched_setaffinity(0, {cpu})


def _start_server(workers: int, inline_bytes: int = 65_536, cpu: int | None = None,
                  cpu_latency: str = "auto") -> tuple[subprocess.Popen[str], str]:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    env = _server_env()
    proc = subprocess.Popen([sys.executable, "-m", "promplan", "serve", "--workers",
                             str(workers), "--listen", endpoint, "--max-queue", "256",
                             "--inline-bytes", str(inline_bytes), "--cpu-latency",
                             cpu_latency],
                            stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=_pin_to(cpu))
    _wait_ready(proc)
    return proc, endpoint


def _wait_ready(proc: subprocess.Popen[str]) -> None:
    """Block until the server process printed its "ready" line on stderr."""
    assert proc.stderr is not None
    for line in proc.stderr:
        if "ready" in line:
            break


def _stop(proc: subprocess.Popen[str]) -> None:
    proc.terminate()
    proc.wait(30)


def _call_times(fn: Any, n: int, warmup: int = 50) -> tuple[float, float]:
    """Median and mean [s] of ``n`` (>= 7) individually timed calls of ``fn()`` after
    ``warmup`` untimed ones. The median is the per-request median the target is set on
    (a median of batch means would fold every batch's scheduling tail into each sample);
    the mean shows the tail."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(max(n, 7)):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples), statistics.fmean(samples)


#: A row's numbers in one round: library call, operation in-process, service median and
#: mean [s] (None where the row has no such baseline).
_Sample = tuple[float | None, float | None, float, float]


def _floor_round_trips(number: int, cond_lib: float, cpu: int | None = None
                       ) -> list[tuple[str, _Sample]]:
    """Rows of the zenoh-python reference servers (:mod:`benchmarks.zenoh_floor`)."""
    import zenoh

    from promplan.service.config import client_config

    rows: list[tuple[str, _Sample]] = []
    for mode, label, in_process in (
            ("echo", "zenoh-python floor: a queryable replying 1.5 kB, no work", 0.0),
            ("condition", "zenoh-python + ProMP.condition, no promplan envelope or "
             "validation (json)", cond_lib)):
        endpoint = f"tcp/127.0.0.1:{_free_port()}"
        proc = subprocess.Popen([sys.executable, "-m", "benchmarks.zenoh_floor", endpoint,
                                 mode], stdin=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, env=_server_env(), preexec_fn=_pin_to(cpu))
        try:
            _wait_ready(proc)
            with zenoh.open(client_config(None, connect=[endpoint])) as session:
                payload = b'{"phase":1.0,"value":[0.3,0.2]}'

                def once(session: Any = session, payload: bytes = payload) -> None:
                    for reply in session.get("floor/x", payload=payload, timeout=10):
                        if reply.ok is None:
                            raise RuntimeError("reference server error")
                        reply.ok.payload.to_bytes()

                time.sleep(0.3)  # the connection is up
                median, mean = _call_times(once, number)
            rows.append((label, (in_process, None, median, mean)))
        finally:
            assert proc.stdin is not None
            proc.stdin.close()
            proc.wait(30)
    return rows


def _round(number: int, server_cpu: int | None) -> list[tuple[str, _Sample]]:
    """One round of every round-trip row, its in-process baselines measured first."""
    from promplan.clients.client import Client
    from promplan.service.operations import call
    from promplan.service.operations.promp import model_from_promp
    from promplan.solvers.promp import Observation

    promp = small_promp()
    params: dict[str, Any] = {"promp": model_from_promp(promp),
                              "observations": [{"phase": 1.0, "value": [0.3, 0.2]}]}
    info_op = _call_times(lambda: call("info", {}), number)[0]
    cond_lib = _call_times(lambda: promp.condition([Observation(1.0, np.array([0.3, 0.2]))]),
                           number)[0]
    cond_op = _call_times(lambda: call("condition_promp", params), number)[0]
    rows = _floor_round_trips(number, cond_lib, server_cpu)
    for path, inline_bytes, cpu_latency in (("dispatch thread", 65_536, "auto"),
                                            ("worker process", 0, "auto"),
                                            ("dispatch thread, --cpu-latency off", 65_536,
                                             "off")):
        proc, endpoint = _start_server(1, inline_bytes, server_cpu, cpu_latency)
        try:
            encodings: tuple[Literal["json", "binary"], ...] = (
                ("json", "binary") if cpu_latency == "auto" else ("json",))
            for encoding in encodings:
                with Client(connect=[endpoint], encoding=encoding) as c:
                    c.servers(wait=5)
                    info_srv, info_mean = _call_times(c.info, number)
                    cond_srv, cond_mean = _call_times(partial(c.condition_promp, **params),
                                                      number)
                if path == "dispatch thread":
                    rows.append((f"info ({encoding})", (None, info_op, info_srv, info_mean)))
                rows.append((f"condition_promp, 2 DoF x 5 basis, 1 via-point ({encoding}, "
                             f"{path})", (cond_lib, cond_op, cond_srv, cond_mean)))
        finally:
            _stop(proc)
    return rows


def _round_trips(quick: bool, server_cpu: int | None = None) -> None:
    """Round trips of ``info`` and a small ``condition_promp``, against two in-process
    baselines: the same operation called in-process (``operations.call``: what a process
    embedding promplan runs, request validation and typed reply included) and the bare
    library call (``ProMP.condition`` on a fresh observation). Servers run on
    ``server_cpu`` when given (the caller pins this process elsewhere).

    Every row is measured in :data:`ROUNDS` rounds (1 with ``quick``), each with fresh
    servers and its own in-process baselines; a row's figures are the medians over the
    rounds of the rounds' medians, and the last column lists each round's "added"."""
    number = 300 if quick else 1500
    rounds: dict[str, list[_Sample]] = {}
    for _ in range(1 if quick else ROUNDS):
        for label, sample in _round(number, server_cpu):
            rounds.setdefault(label, []).append(sample)

    def ms(values: Sequence[float | None]) -> float | str:
        given = [v for v in values if v is not None]
        return statistics.median(given) * 1e3 if given else ""

    rows = []
    for label, samples in rounds.items():
        lib, op, srv, mean = (ms([x[k] for x in samples]) for k in range(4))
        base = [x[1] if x[1] is not None else x[0] for x in samples]
        added = [x[2] - b for x, b in zip(samples, base, strict=True) if b is not None]
        rows.append([label, lib, op, srv, ms(added) if op != "" else "",
                     ms([x[2] - x[0] for x in samples if x[0] is not None]), mean,
                     " / ".join(f"{a * 1e3:.3f}" for a in added)])
    placement = ("default CPU placement" if server_cpu is None else
                 f"client pinned to CPU {_CLIENT_CPU}, server to CPU {server_cpu}")
    print_table("Round trip through the service (client and server processes, peer-to-peer "
                f"on loopback, {placement}) vs in-process, median of single calls",
                ["call", "library call [ms]", "operation in-process [ms]", "service [ms]",
                 "added vs operation [ms]", "added vs library [ms]", "service mean [ms]",
                 "added per round [ms]"],
                rows)


def _throughput(quick: bool) -> None:
    from promplan.clients.client import Client

    n = 200 if quick else 1000
    params: dict[str, Any] = {"mean": np.zeros(14), "cov": np.eye(14),
                              "H": np.eye(14)[:7], "y": np.ones(7)}
    rows = []
    for workers, inline_bytes in ((1, 0), (2, 0), (4, 0), (1, 65_536)):
        proc, endpoint = _start_server(workers, inline_bytes)
        try:
            with Client(connect=[endpoint], encoding="binary") as c:
                c.servers(wait=5)
                for _ in range(20):
                    c.condition_gaussian(**params)
                t0 = time.perf_counter()
                with ThreadPoolExecutor(max_workers=16) as pool:
                    results = list(pool.map(lambda _i: c.condition_gaussian(**params),
                                            range(n)))
                elapsed = time.perf_counter() - t0
            assert len(results) == n
            where = "dispatch threads" if inline_bytes else f"{workers} worker processes"
            rows.append([where, n, elapsed, n / elapsed])
        finally:
            _stop(proc)
    print_table(f"Throughput: {n} conditioning requests (condition_gaussian 14-d), "
                "16 client threads, binary encoding",
                ["served by", "requests", "wall [s]", "requests/s"], rows)


def _encodings() -> None:
    from promplan.service.codec import decode_binary, decode_json, encode_binary, encode_json

    Q = np.random.default_rng(0).normal(size=(1000, 7))
    message = {"schema": 1, "id": "x", "result": {"Q": Q}}
    rows = []
    for name, enc, dec in (("JSON", encode_json, decode_json),
                           ("binary", encode_binary, decode_binary)):
        payload = enc(message)
        t_enc = median_time(lambda enc=enc: enc(message), number=20)  # type: ignore[misc]
        t_dec = median_time(lambda dec=dec, p=payload: dec(p), number=20)  # type: ignore[misc]
        rows.append([name, len(payload), t_enc * 1e3, t_dec * 1e3])
    print_table("Encoding a 1000x7 float64 trajectory",
                ["encoding", "bytes", "encode [ms]", "decode [ms]"], rows)


#: CPUs of the pinned round trips (when the machine has both).
_CLIENT_CPU, _SERVER_CPU = 0, 1


def _thread_ping_pong(n: int = 2000) -> float:
    """Median round trip [s] of 100 bytes over loopback TCP between two threads."""
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()

        def echo() -> None:
            conn, _ = listener.accept()
            with conn:
                while data := conn.recv(100):
                    conn.sendall(data)

        thread = threading.Thread(target=echo, daemon=True)
        thread.start()
        with socket.create_connection(listener.getsockname()) as conn:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            samples = []
            for _ in range(n):
                t0 = time.perf_counter()
                conn.sendall(b"x" * 100)
                conn.recv(100)
                samples.append(time.perf_counter() - t0)
        thread.join(5)
    return statistics.median(samples)


def _read_sys(path: str) -> str:
    try:
        return Path(path).read_text().strip()
    except OSError:
        return "n/a"


def _machine() -> None:
    """The machine's wake-up cost: what every message of a round trip pays."""
    rows: list[list[Any]] = [
        ["loopback TCP ping-pong between two threads [ms]", _thread_ping_pong() * 1e3],
        ["cpuidle driver", _read_sys("/sys/devices/system/cpu/cpuidle/current_driver")],
        ["KVM guest halt polling, guest_halt_poll_ns (0: every idle wait halts the vCPU)",
         _read_sys("/sys/module/haltpoll/parameters/guest_halt_poll_ns")],
        ["CPUs", len(os.sched_getaffinity(0))],
        ["PM QoS CPU-latency request (`promplan serve --cpu-latency auto`: idle CPUs poll "
         "while requests flow)", "burst" if os.access(CPU_LATENCY_DEVICE, os.W_OK)
         else f"off ({CPU_LATENCY_DEVICE} not writable)"],
    ]
    print_table("This machine's wake-up cost", ["quantity", "value"], rows)


def _pinned_round_trips(quick: bool) -> None:
    """The round trips again, client and servers on separate CPUs (a child process
    pinned to :data:`_CLIENT_CPU` from its start, so every thread it spawns is too)."""
    if not {_CLIENT_CPU, _SERVER_CPU} <= os.sched_getaffinity(0):
        print(f"\n(pinned round trips skipped: CPUs {_CLIENT_CPU} and {_SERVER_CPU} are "
              "not both available)")
        return
    args = [sys.executable, "-m", "benchmarks.bench_service", "--pinned-round-trips"]
    sys.stdout.flush()  # the child's table comes after ours
    subprocess.run([*args, *(["--quick"] if quick else [])], check=True,
                   env=_server_env(), preexec_fn=_pin_to(_CLIENT_CPU))


def main(quick: bool = False) -> None:
    """Print the service benchmark tables."""
    _encodings()
    _machine()
    _round_trips(quick)
    _pinned_round_trips(quick)
    _throughput(quick)


if __name__ == "__main__":
    if "--pinned-round-trips" in sys.argv:
        _round_trips("--quick" in sys.argv, server_cpu=_SERVER_CPU)
    else:
        main(quick="--quick" in sys.argv)
