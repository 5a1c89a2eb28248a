"""Timing and table helpers shared by the benchmark modules."""

from __future__ import annotations

import importlib.util
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["have", "median_time", "print_table", "ratio", "w1_demos"]


def median_time(fn: Callable[[], Any], *, repeat: int = 7, warmup: int = 1,
                number: int = 1) -> float:
    """Median wall time of ``fn()`` in seconds (``time.perf_counter``).

    ``number`` calls are timed together and divided, for sub-millisecond functions.
    """
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(max(repeat, 1)):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return statistics.median(samples)


def have(module: str) -> bool:
    """Whether an optional (peer) module is importable."""
    return importlib.util.find_spec(module) is not None


def ratio(peer: float | None, ours: float) -> str:
    """Speed-up ``peer / ours`` formatted, or '-' without a peer figure."""
    if peer is None or ours <= 0:
        return "-"
    return f"{peer / ours:.1f}x"


def print_table(title: str, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """Print a markdown table with a title line."""
    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    print(f"\n### {title}\n")
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for row in rows:
        print("| " + " | ".join(fmt(v) for v in row) + " |")


def w1_demos(
    n_demos: int = 20, n_dofs: int = 7, n_steps: int = 100
) -> tuple[np.ndarray, np.ndarray]:
    """Workload W1 of workloads.md: ``(t (n_steps,), Y (n_demos, n_steps, n_dofs))``."""
    rng = np.random.RandomState(0)
    t = np.linspace(0.0, 1.0, n_steps)
    y = np.empty((n_demos, n_steps, n_dofs))
    for d in range(n_dofs):
        f = 1.0 + 0.25 * d
        for i in range(n_demos):
            phase = 0.1 * rng.randn()
            amplitude = 1.0 + 0.05 * rng.randn()
            y[i, :, d] = amplitude * np.sin(2 * np.pi * f * t + phase) + 0.1 * d
    y += 0.01 * rng.randn(*y.shape)
    return t, y
