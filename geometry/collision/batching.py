"""Backend calls over a trajectory in chunks of waypoints, with a deadline check per chunk.

The backends answer a whole batch ``Q (N, n)`` in one C++ loop, which cannot be
interrupted. With a :class:`~promplan.deadline.Deadline`, the checker splits ``Q`` into
chunks of :data:`CHUNK` waypoints and checks the deadline before each (one clock read
per chunk); without one, the backend gets the whole batch as before. Waypoints are
independent, so the joined flags and distances equal a single call's (coal's witness
points and normals depend at round-off on the previous query, GJK's warm start, split or
not).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, TypeVar, cast

import numpy as np

from promplan.deadline import Deadline
from promplan.geometry.collision.results import DistanceArrays
from promplan.validation import FloatArray

__all__ = ["CHUNK", "chunks", "join_arrays", "join_distances", "map_chunks"]

CHUNK = 256
"""Waypoints per backend call between two deadline checks (a few ms for an arm)."""

T = TypeVar("T")
A = TypeVar("A", bound=np.ndarray[Any, Any])


def chunks(Q: FloatArray, deadline: Deadline | None, stage: str) -> Iterator[FloatArray]:
    """``Q (N, n)`` whole (no deadline) or in chunks of :data:`CHUNK` rows, checking
    ``deadline`` before each (stage ``"<stage> waypoint i"``, i the chunk's first row)."""
    if deadline is None:
        yield Q
        return
    for start in range(0, max(len(Q), 1), CHUNK):
        deadline.check(f"{stage} waypoint {start}")
        yield Q[start:start + CHUNK]


def map_chunks(call: Callable[[FloatArray], T], Q: FloatArray, deadline: Deadline | None,
               stage: str) -> list[T]:
    """``[call(chunk) for chunk in chunks(Q, deadline, stage)]``."""
    return [call(part) for part in chunks(Q, deadline, stage)]


def join_arrays(parts: list[A]) -> A:
    """Row-wise concatenation (the single part itself when there is one)."""
    if len(parts) == 1:
        return parts[0]
    return cast(A, np.concatenate(parts, axis=0))


def join_distances(parts: list[DistanceArrays]) -> DistanceArrays:
    """:class:`DistanceArrays` of consecutive chunks joined along the waypoint axis."""
    if len(parts) == 1:
        return parts[0]
    def join(values: list[FloatArray | None]) -> FloatArray | None:
        return None if values[0] is None else join_arrays(cast(list[FloatArray], values))

    return DistanceArrays(join_arrays([p.distance for p in parts]),
                          join([p.point_robot for p in parts]),
                          join([p.point_other for p in parts]), join([p.normal for p in parts]))
