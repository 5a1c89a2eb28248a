"""Turn a :class:`SimulationTrace` into the report's findings, vectorised.

Each function reads the recorded arrays once: tracking error statistics, limit
violations of any (K, n) quantity against per-joint bounds, penetrating contacts grouped
per (link, obstacle) and per (link, link), and the clearance of each link-obstacle pair
(the exact minimum of ``mj_geomDistance`` over the samples, bounded by the contacts).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from promplan.deadline import Deadline
from promplan.geometry.validation.clearance import compute_pair_minima
from promplan.geometry.validation.report import (
    ContactSummary,
    LimitViolation,
    PairClearance,
    TrackingError,
)
from promplan.geometry.validation.scene_model import SimulationModel
from promplan.geometry.validation.tracking import SimulationTrace
from promplan.validation import FloatArray

__all__ = [
    "compute_tracking_error",
    "find_limit_violations",
    "summarize_clearances",
    "summarize_contacts",
]

IntArray = npt.NDArray[np.int64]


def compute_tracking_error(t: FloatArray, q: FloatArray, q_ref: FloatArray) -> TrackingError:
    """RMS and max of ``q - q_ref`` per joint over the valid (finite) samples.

    Parameters
    ----------
    t : (K,) [s]
    q, q_ref : (K, n) [rad]
    """
    valid = np.all(np.isfinite(q), axis=1)
    if not np.any(valid):
        n = q.shape[1]
        return TrackingError((float("inf"),) * n, (float("inf"),) * n, (0.0,) * n)
    err = np.abs(q[valid] - q_ref[valid])
    worst = np.argmax(err, axis=0)
    return TrackingError(
        rms=tuple(float(x) for x in np.sqrt(np.mean(err**2, axis=0))),
        max=tuple(float(x) for x in err.max(axis=0)),
        time_of_max=tuple(float(x) for x in t[valid][worst]),
    )


def find_limit_violations(
    quantity: str,
    source: str,
    t: FloatArray,
    values: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    joint_names: Sequence[str],
    tolerance: float | FloatArray,
) -> list[LimitViolation]:
    """Samples where ``values`` leave ``[lower - tol, upper + tol]``, one entry per joint.

    Parameters
    ----------
    quantity, source : str
        Labels (see :class:`LimitViolation`).
    t : (K,) [s]
    values : (K, n)
        Non-finite rows (after a divergence) are ignored.
    lower, upper : (n,)
        Bounds (``±inf`` for none).
    tolerance : float or (K,)
        Allowed excess (same unit as ``values``), one for all or one per sample.
    """
    valid = np.all(np.isfinite(values), axis=1)
    v = values[valid]
    tv = t[valid]
    tol = np.broadcast_to(np.asarray(tolerance, dtype=float), t.shape)[valid][:, None]
    if len(v) == 0:
        return []
    above = v - upper
    below = lower - v
    excess = np.maximum(above, below)
    beyond = excess > tol
    counts = beyond.sum(axis=0)
    out = []
    for j in (int(i) for i in np.flatnonzero(counts)):
        k = int(np.argmax(np.where(beyond[:, j], excess[:, j], -np.inf)))
        limit = upper[j] if above[k, j] >= below[k, j] else lower[j]
        out.append(LimitViolation(
            quantity=quantity, source=source, joint=joint_names[j], count=int(counts[j]),
            limit=float(limit), worst_value=float(v[k, j]), excess=float(excess[k, j]),
            time=float(tv[k]),
        ))
    return out


def _group_contacts(names: list[tuple[str, str]], steps: IntArray, depth: FloatArray,
                    pos: FloatArray, t: FloatArray) -> tuple[ContactSummary, ...]:
    groups: dict[tuple[str, str], list[int]] = {}
    for i, key in enumerate(names):
        groups.setdefault(key, []).append(i)
    out = []
    for (link, other), idx in sorted(groups.items()):
        rows = np.asarray(idx)
        worst = rows[int(np.argmax(depth[rows]))]
        s = steps[rows]
        out.append(ContactSummary(
            link=link, other=other, n_steps=int(np.unique(s).size),
            first_time=float(t[s.min()]), last_time=float(t[s.max()]),
            max_penetration=float(depth[worst]), time_of_max=float(t[steps[worst]]),
            position=(float(pos[worst, 0]), float(pos[worst, 1]), float(pos[worst, 2])),
        ))
    return tuple(out)


def summarize_contacts(sim: SimulationModel, trace: SimulationTrace, tolerance: float
                       ) -> tuple[tuple[ContactSummary, ...], tuple[ContactSummary, ...]]:
    """Penetrating contacts (``dist < -tolerance``) per (link, obstacle) and (link, link).

    Returns
    -------
    obstacle_contacts, self_contacts : tuple of ContactSummary
        Sorted by names; a self contact lists the pair in name order.
    """
    keep = trace.contact_dist < -tolerance
    geoms = trace.contact_geoms[keep]
    steps = trace.contact_step[keep]
    depth = -trace.contact_dist[keep]
    pos = trace.contact_pos[keep]
    link = sim.geom_link[geoms]
    obstacle = sim.geom_obstacle[geoms]
    obstacle_names: list[tuple[str, str]] = []
    obstacle_rows: list[int] = []
    self_names: list[tuple[str, str]] = []
    self_rows: list[int] = []
    for i, ((l1, l2), (o1, o2)) in enumerate(zip(link, obstacle, strict=True)):
        if l1 >= 0 and l2 >= 0:
            a, b = sorted((sim.link_names[l1], sim.link_names[l2]))
            self_names.append((a, b))
            self_rows.append(i)
        elif l1 >= 0 and o2 >= 0:
            obstacle_names.append((sim.link_names[l1], sim.obstacle_names[o2]))
            obstacle_rows.append(i)
        elif l2 >= 0 and o1 >= 0:
            obstacle_names.append((sim.link_names[l2], sim.obstacle_names[o1]))
            obstacle_rows.append(i)

    def group(names: list[tuple[str, str]], rows: list[int]) -> tuple[ContactSummary, ...]:
        r = np.asarray(rows, dtype=np.int64)
        return _group_contacts(names, steps[r], depth[r], pos[r], trace.t)

    return group(obstacle_names, obstacle_rows), group(self_names, self_rows)


def summarize_clearances(sim: SimulationModel, trace: SimulationTrace,
                         contacts: Sequence[ContactSummary], threshold: float, cap: float,
                         deadline: Deadline | None = None) -> tuple[PairClearance, ...]:
    """Minimum signed distance per (link, obstacle) over all samples.

    A pair's minimum is the exact per-sample minimum of ``mj_geomDistance`` over its geom
    pairs (several geoms of a link folded together; :func:`.clearance.compute_pair_minima`),
    and at most minus its deepest contact penetration. Empty when no geom poses were
    recorded. ``deadline`` (optional) is checked before every pair.
    """
    if trace.geom_xpos.shape[0] == 0 or len(sim.distance_pairs) == 0:
        return ()
    valid = int(np.all(np.isfinite(trace.q), axis=1).sum())
    minima = compute_pair_minima(sim.model, sim.distance_pairs, sim.monitored_geoms,
                                 trace.geom_xpos[:valid], trace.geom_xmat[:valid], cap,
                                 deadline)
    best: dict[tuple[str, str], tuple[float, float]] = {}
    for key, value, k in zip(sim.pair_names(sim.distance_pairs), minima.distance.tolist(),
                             minima.step.tolist(), strict=True):
        if key not in best or value < best[key][0]:
            best[key] = (value, float(trace.t[k]))
    for c in contacts:
        key = (c.link, c.other)
        if key in best and -c.max_penetration < best[key][0]:
            best[key] = (-c.max_penetration, c.time_of_max)
    return tuple(
        PairClearance(link=link, obstacle=obstacle, min_distance=value, time=time,
                      near_miss=bool(0.0 <= value < threshold))
        for (link, obstacle), (value, time) in sorted(best.items())
    )
