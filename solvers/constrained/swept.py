"""Clearance between the grid phases: certify a smooth path by Lipschitz bounds.

The SQP enforces ``d_p(q(x)) >= lower`` (math.md, obstacle clearance) at the phases
``x_k`` of a grid only. Between two grid phases the plan ``q(x)`` (the ProMP mean, smooth
through the basis) is checked here with exact distances and a motion bound:

- the path is sampled at sub-phases so that no robot point moves more than ``step``
  between samples (the motion bound ``B = |q_{i+1} - q_i| R^T`` of the collision
  module, :func:`promplan.geometry.collision.motion_bound_matrix`); the grid phases
  are samples too (their distances are known from the SQP's final evaluation);
- on the chord between two samples, pair p's distance changes at most at rate
  ``B_p`` (per unit of the chord), so it is at least
  ``min(d_i, d_{i+1}, (d_i + d_{i+1} - B_p) / 2)`` (the two Lipschitz cones meet);
- the path leaves the chord by at most ``h^2 / 8 max|q''|`` per joint (h the phase
  step; ``|q''|`` [rad per unit phase^2] taken as the larger of the two samples'), which
  lowers the bound by ``(h^2 / 8) max|q''| R_p^T``;
- a segment whose bound is below ``lower - tolerance`` is bisected (a new exact sample
  at its midpoint) until either a sample is below ``lower - tolerance`` (a violation
  between grid phases: its phase is reported for the refinement of the grid) or every
  bound holds (certified), up to ``max_depth`` bisections.

This is conservative advancement along the planned path (rather than along straight
joint-space segments): nothing between samples can come closer than the bound.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from promplan.validation import FloatArray

__all__ = ["SweptCheck", "certify_between"]


class SweptCheck(NamedTuple):
    """Clearance of a path between (and at) the phases of its grid.

    Attributes
    ----------
    lower_bound : float
        Certified lower bound of ``distance - lower`` anywhere on the path between the
        first and last grid phase [m] (>= ``-tolerance`` when ``certified`` and no
        violation).
    min_sampled : float
        Smallest sampled ``distance - lower`` [m] (an upper bound of the true minimum).
    violations : (k,) array
        One phase per grid interval whose sampled distance falls below
        ``lower - tolerance``, or whose bound did not settle (the interval's smallest
        sample), sorted; empty when none.
    n_samples : int
        Exact distance evaluations (configurations) used.
    certified : bool
        Every segment's bound holds or lies in a violated interval (False when
        ``max_depth`` bisections did not settle it).
    tolerance : float
        The tolerance used [m].
    """

    lower_bound: float
    min_sampled: float
    violations: FloatArray
    n_samples: int
    certified: bool
    tolerance: float

    @property
    def ok(self) -> bool:
        """No violation and the bound certified to ``lower - tolerance``."""
        return self.violations.size == 0 and self.certified \
            and self.lower_bound >= -self.tolerance


def _subphases(grid: FloatArray, motion: FloatArray, step: float) -> FloatArray:
    """Interior phases cutting interval k into ``max(1, ceil(motion_k / step))`` parts."""
    m = np.maximum(1, np.ceil(motion / step - 1e-12)).astype(np.int64)
    seg = np.repeat(np.arange(grid.size - 1), m - 1)
    start = np.concatenate([[0], np.cumsum(m - 1)[:-1]])
    j = np.arange(seg.size) - np.repeat(start, m - 1) + 1
    out: FloatArray = grid[seg] + (j / m[seg]) * (grid[seg + 1] - grid[seg])
    return out


def certify_between(
    grid: FloatArray,
    positions: Callable[[FloatArray], FloatArray],
    curvature: Callable[[FloatArray], FloatArray],
    distances: Callable[[FloatArray], FloatArray],
    rate: FloatArray,
    lower: float,
    tolerance: float,
    step: float,
    max_depth: int = 12,
    grid_distances: FloatArray | None = None,
    max_samples: int = 20_000,
) -> SweptCheck:
    """Check ``distances(positions(x)) >= lower - tolerance`` for x between grid phases.

    Parameters
    ----------
    grid : (n,) array
        Sorted, unique grid phases (the constraint holds there; checked between).
    positions : callable
        ``x (m,) -> q(x) (m, d)``, the path [rad].
    curvature : callable
        ``x (m,) -> |d^2 q / dx^2| (m, d)`` [rad per unit phase^2].
    distances : callable
        ``Q (m, d) -> (m, P)`` exact signed distances [m].
    rate : (P, d) array
        Pair p's distance changes by at most ``rate[p] @ |dq|`` [m] for a joint motion dq.
    lower : float
        Required distance (d_safe) [m].
    tolerance : float
        Allowed dip below ``lower`` [m] (> 0).
    step : float
        Initial motion bound between samples [m].
    max_depth : int
        Bisection rounds.
    grid_distances : (n, P) array, optional
        ``distances(positions(grid))`` when already known.
    max_samples : int
        Stop bisecting beyond this many samples.

    Returns
    -------
    SweptCheck
    """
    n = grid.size
    if n < 2 or rate.shape[0] == 0:
        return SweptCheck(np.inf, np.inf, np.zeros(0), 0, True, tolerance)
    Qg = positions(grid)
    motion = (np.abs(np.diff(Qg, axis=0)) @ rate.T).max(axis=1)
    xs = _subphases(grid, motion, step)
    X = np.concatenate([grid, xs])
    Qs = positions(xs)
    Dg = distances(Qg) if grid_distances is None else grid_distances
    D = np.concatenate([Dg, distances(Qs)]) if xs.size else Dg
    Q = np.concatenate([Qg, Qs])
    A = curvature(X)
    on_grid = np.concatenate([np.ones(n, bool), np.zeros(xs.size, bool)])
    floor = lower - tolerance
    need = np.zeros(0, bool)
    for depth in range(max_depth + 1):
        order = np.argsort(X, kind="stable")
        X, Q, D, A, on_grid = X[order], Q[order], D[order], A[order], on_grid[order]
        h = np.diff(X)
        B = np.abs(np.diff(Q, axis=0)) @ rate.T  # (S, P) chord motion bound per pair
        C = (h**2 / 8.0)[:, None] * (np.maximum(A[:-1], A[1:]) @ rate.T)
        lb = np.minimum(np.minimum(D[:-1], D[1:]), 0.5 * (D[:-1] + D[1:] - B)) - C
        seg_lb = lb.min(axis=1)
        interval = np.clip(np.searchsorted(grid, X, side="right") - 1, 0, n - 2)
        d_min = D.min(axis=1)
        bad = ~on_grid & (d_min < floor)
        violated = np.zeros(n - 1, bool)
        violated[interval[bad]] = True
        ends_ok = np.minimum(d_min[:-1], d_min[1:]) >= floor
        need = (seg_lb < floor) & ends_ok & ~violated[interval[:-1]]
        if not need.any() or depth == max_depth or X.size + need.sum() > max_samples:
            break
        mid = 0.5 * (X[:-1] + X[1:])[need]
        Qm = positions(mid)
        X = np.concatenate([X, mid])
        Q = np.concatenate([Q, Qm])
        D = np.concatenate([D, distances(Qm)])
        A = np.concatenate([A, curvature(mid)])
        on_grid = np.concatenate([on_grid, np.zeros(mid.size, bool)])
    # Intervals whose bound did not settle (within max_depth / max_samples) count as
    # violated as well: their smallest interior sample is where the grid needs a phase.
    unsettled = np.zeros(n - 1, bool)
    unsettled[interval[:-1][need]] = True
    phases = []
    for k in np.flatnonzero(violated | unsettled):
        idx = np.flatnonzero((bad if violated[k] else ~on_grid) & (interval == k))
        if idx.size:
            phases.append(float(X[idx[np.argmin(d_min[idx])]]))
    return SweptCheck(float(seg_lb.min()) - lower, float(d_min.min()) - lower,
                      np.array(sorted(phases)), int(X.size), not bool(need.any()), tolerance)
