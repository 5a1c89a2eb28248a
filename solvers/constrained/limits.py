"""Joint position / velocity / acceleration limits and walls as linear rows in v.

With the design rows ``H_r = design(phase, r)`` (derivative r in {0, 1, 2}, rows
``k d + j``) and the constant ``c_r`` of the offset (``mean_trajectory - H_r mu``),
math.md's limits ``q_min <= Phi_t^T w <= q_max`` (and the same with the basis
derivatives for velocities and accelerations) are ``lo - c <= H v <= hi - c`` at every
step of the phase grid. The chance tightening ``kappa sigma_t`` is applied later, in
whitened variables (``sigma = |L^T a|``), by
:func:`promplan.solvers.constrained.sqp.whiten_blocks`.

A *wall* is a half-space on the (task-space) trajectory of a point ProMP:
``normal^T y_t <= offset`` at every step (Frank et al.'s 2D walls).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.constrained.problem import ConstraintBlock
from promplan.validation import FloatArray, as_array, check_range, describe

__all__ = ["LIMIT_TOLERANCE", "JointLimits", "LimitCheck", "Wall", "check_limits",
           "limit_blocks", "wall_blocks"]

LIMIT_TOLERANCE = 1e-6
"""Allowed excess of a limit along the movement (:func:`check_limits`), relative to
the bound: ``LIMIT_TOLERANCE * max(1, |bound|)`` in the limit's units (rad, rad/s,
rad/s^2), so that it scales with the velocity and acceleration bounds of a re-timed
movement."""

_CANDIDATE_MARGIN = 1e-2
"""Local maxima of the sampled excess above ``-_CANDIDATE_MARGIN`` (relative to the
bound) are refined between their neighbouring samples (:func:`check_limits`)."""

_GOLDEN_STEPS = 40
"""Golden-section steps refining a local maximum (the bracket shrinks by 0.618 each)."""


def _vector(name: str, value: Any, n: int) -> FloatArray | None:
    if value is None:
        return None
    try:
        raw = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    except (ValueError, TypeError) as exc:
        raise InvalidInputError(name, f"a scalar or shape ({n},)", describe(value)) from exc
    arr = as_array(name, raw, (n,), finite=False, copy=True)
    if np.isnan(arr).any():
        raise InvalidInputError(name, "numbers or +-inf", "NaN entries")
    return arr


class JointLimits(NamedTuple):
    """Per-DoF bounds (``None`` or +-inf entries: unbounded).

    Attributes
    ----------
    position_min, position_max : (d,) arrays or None  [rad]
    velocity_max : (d,) array or None  [rad/s], ``|qdot| <= velocity_max``
    acceleration_max : (d,) array or None  [rad/s^2], ``|qddot| <= acceleration_max``
    """

    position_min: FloatArray | None = None
    position_max: FloatArray | None = None
    velocity_max: FloatArray | None = None
    acceleration_max: FloatArray | None = None

    def position_bounds(self, n_dofs: int) -> tuple[FloatArray, FloatArray]:
        """``(lower, upper)`` (n_dofs,) [rad], ``-inf`` / ``inf`` where unbounded."""
        inf = np.full(n_dofs, np.inf)
        lo = -inf if self.position_min is None else np.asarray(self.position_min, float)
        hi = inf if self.position_max is None else np.asarray(self.position_max, float)
        return lo, hi

    @classmethod
    def from_robot(cls, robot: Any, *, velocity: bool = True,
                   acceleration_max: Any = None) -> JointLimits:
        """The robot model's ``q_min``, ``q_max`` (and ``v_max``) as limits."""
        return cls(np.asarray(robot.q_min, float), np.asarray(robot.q_max, float),
                   np.asarray(robot.v_max, float) if velocity else None,
                   None if acceleration_max is None else np.asarray(acceleration_max, float))

    def validated(self, n_dofs: int) -> JointLimits:
        """Checked copy with (d,) arrays; raises InvalidInputError on bad shapes or order."""
        lo = _vector("limits.position_min", self.position_min, n_dofs)
        hi = _vector("limits.position_max", self.position_max, n_dofs)
        vel = _vector("limits.velocity_max", self.velocity_max, n_dofs)
        acc = _vector("limits.acceleration_max", self.acceleration_max, n_dofs)
        if lo is not None and hi is not None and np.any(lo > hi):
            j = int(np.flatnonzero(lo > hi)[0])
            raise InvalidInputError("limits.position_min", f"<= position_max (DoF {j})",
                                    f"{lo[j]} > {hi[j]}")
        for name, a in (("limits.velocity_max", vel), ("limits.acceleration_max", acc)):
            if a is not None and np.any(a < 0):
                raise InvalidInputError(name, "non-negative bounds", repr(a))
        return JointLimits(lo, hi, vel, acc)


class Wall(NamedTuple):
    """Half-space ``normal^T y <= offset`` on the trajectory (all steps).

    Attributes
    ----------
    normal : (d,) array
    offset : float
    name : str
    """

    normal: FloatArray
    offset: float
    name: str = "wall"


def _rows(promp: Any, phase: FloatArray, derivative: int) -> tuple[FloatArray, FloatArray]:
    """Design rows (n d, M) and their constant (n d,) for one derivative order."""
    H = promp.design(phase, derivative)
    c = promp.mean_trajectory(phase, derivative).ravel() - H @ promp.mean
    return H, c


def _block(name: str, H: FloatArray, c: FloatArray, lo: FloatArray, hi: FloatArray,
           phase: FloatArray, d: int) -> ConstraintBlock | None:
    n = phase.shape[0]
    lo_r = np.tile(lo, n) - c
    hi_r = np.tile(hi, n) - c
    keep = np.isfinite(lo_r) | np.isfinite(hi_r)
    if not keep.any():
        return None
    return ConstraintBlock(name, H[keep], lo_r[keep], hi_r[keep],
                           np.repeat(phase, d)[keep], np.tile(np.arange(d), n)[keep])


def _bounds(limits: JointLimits, d: int) -> list[tuple[str, int, FloatArray, FloatArray]]:
    """``(block name, derivative order, lower (d,), upper (d,))`` of every limit given."""
    out = []
    if limits.position_min is not None or limits.position_max is not None:
        out.append(("position_limit", 0, *limits.position_bounds(d)))
    for name, r, bound in (("velocity_limit", 1, limits.velocity_max),
                           ("acceleration_limit", 2, limits.acceleration_max)):
        if bound is not None:
            b = np.asarray(bound, dtype=float)
            out.append((name, r, -b, b))
    return out


def limit_blocks(promp: Any, limits: JointLimits, phase: FloatArray) -> list[ConstraintBlock]:
    """Rows of the joint limits at every phase (blocks "position_limit", "velocity_limit",
    "acceleration_limit").

    Parameters
    ----------
    promp : ProMP
        Any ProMP (full or reduced): rows come from ``promp.design``.
    limits : JointLimits
        Validated for ``promp.n_dofs``.
    phase : (n,) array
        Phase grid in [0, 1].
    """
    d = promp.n_dofs
    out: list[ConstraintBlock] = []
    for name, r, lo, hi in _bounds(limits, d):
        H, c = _rows(promp, phase, r)
        b = _block(name, H, c, lo, hi, phase, d)
        if b is not None:
            out.append(b)
    return out


def wall_blocks(promp: Any, walls: tuple[Wall, ...], phase: FloatArray) -> list[ConstraintBlock]:
    """Rows ``normal^T y_t <= offset`` at every phase, one block per wall."""
    if not walls:
        return []
    d = promp.n_dofs
    H, c = _rows(promp, phase, 0)
    n = phase.shape[0]
    H3 = H.reshape(n, d, -1)
    c2 = c.reshape(n, d)
    out = []
    for i, wall in enumerate(walls):
        normal = as_array(f"walls[{i}].normal", wall.normal, (d,))
        offset = check_range(f"walls[{i}].offset", wall.offset)
        A = np.einsum("j,njm->nm", normal, H3)
        hi = offset - c2 @ normal
        out.append(ConstraintBlock(wall.name, A, np.full(n, -np.inf), hi, phase.copy(),
                                   np.full(n, i)))
    return out


class LimitCheck(NamedTuple):
    """Limits of a ProMP's mean checked along the movement (:func:`check_limits`).

    Attributes
    ----------
    excess : float
        Largest excess over a bound, relative to it (``(value - bound) / max(1,
        |bound|)``, tightened by ``kappa`` standard deviations; <= 0 inside every
        limit), at the sampled phases and the refined local maxima between them.
    phases : (k,) array
        Sorted phases of the maxima whose excess is above the tolerance (the phases to
        add to a limit grid).
    worst : str
        Where the largest excess is (``"velocity_limit DoF 2 at phase 0.4973"``).
    tolerance : float
    """

    excess: float
    phases: FloatArray
    worst: str
    tolerance: float

    @property
    def ok(self) -> bool:
        """No excess above the tolerance."""
        return self.excess <= self.tolerance


def _excess(promp: Any, x: FloatArray, r: int, lo: FloatArray, hi: FloatArray,
            kappa: float) -> FloatArray:
    """Relative excess (n, 2 d) at phases x: columns ``[upper_0..d-1, lower_0..d-1]``."""
    y = promp.mean_trajectory(x, r)
    s = kappa * promp.std_trajectory(x, r, include_noise=False) if kappa > 0 else 0.0
    with np.errstate(invalid="ignore"):
        up = (y + s - hi) / np.maximum(1.0, np.abs(hi))
        dn = (lo - (y - s)) / np.maximum(1.0, np.abs(lo))
    out = np.concatenate([up, dn], axis=1)
    return np.where(np.isnan(out), -np.inf, out)


def _refine_maxima(promp: Any, x: FloatArray, E: FloatArray, r: int, lo: FloatArray,
                   hi: FloatArray, kappa: float) -> tuple[FloatArray, np.ndarray, FloatArray]:
    """Golden-section refinement of the sampled local maxima of each column of E
    (above ``-_CANDIDATE_MARGIN``) between their neighbouring samples; returns the
    maxima's (phase, column, excess)."""
    n = x.shape[0]
    left = np.vstack([np.full((1, E.shape[1]), -np.inf), E[:-1]])
    right = np.vstack([E[1:], np.full((1, E.shape[1]), -np.inf)])
    k, c = np.nonzero((left <= E) & (right <= E) & (E > -_CANDIDATE_MARGIN))
    if k.size == 0:
        return np.zeros(0), np.zeros(0, int), np.zeros(0)
    a = x[np.maximum(k - 1, 0)]
    b = x[np.minimum(k + 1, n - 1)]
    rows = np.arange(k.size)

    def f(t: FloatArray) -> FloatArray:
        return np.asarray(_excess(promp, t, r, lo, hi, kappa)[rows, c])

    g = 0.5 * (np.sqrt(5.0) - 1.0)
    t1, t2 = b - g * (b - a), a + g * (b - a)
    f1, f2 = f(t1), f(t2)
    for _ in range(_GOLDEN_STEPS):
        up = f1 < f2  # the maximum lies in [t1, b]
        a = np.where(up, t1, a)
        b = np.where(up, b, t2)
        t1n = np.where(up, t2, b - g * (b - a))
        t2n = np.where(up, a + g * (b - a), t1)
        fn = f(np.where(up, t2n, t1n))
        f1, f2 = np.where(up, f2, fn), np.where(up, fn, f1)
        t1, t2 = t1n, t2n
    best_t = np.where(f1 >= f2, t1, t2)
    best_f = np.maximum(f1, f2)
    keep = best_f >= E[k, c]  # (else the sample itself is the maximum found)
    return (np.where(keep, best_t, x[k]), c, np.where(keep, best_f, E[k, c]))


def check_limits(promp: Any, limits: JointLimits, phase: Any, *, kappa: float = 0.0,
                 tolerance: float = LIMIT_TOLERANCE) -> LimitCheck:
    """Check the limits of a ProMP's mean at ``phase`` and between those phases.

    The excess of every bound (``q`` and ``qdot``, ``qddot`` against ``limits``, with
    the chance tightening ``kappa sigma_t`` of math.md, ``sigma_t`` the returned
    ProMP's standard deviation of the row) is sampled at ``phase``; every local
    maximum of a DoF's excess near or above its bound is refined by golden-section
    search between its neighbouring samples, so that a peak between the samples is
    found (a limit grid coarser than the movement's motion: QA had 2.28 v_max between
    the 5 phases it was enforced on). Resolution: a peak narrower than the sample
    spacing can be missed; sample well below the basis functions' width.

    Parameters
    ----------
    promp : ProMP
        The (conditioned) ProMP whose mean is checked.
    limits : JointLimits
        Validated for ``promp.n_dofs``.
    phase : (n,) array
        Phases in [0, 1] (sorted and de-duplicated here).
    kappa : float
        Chance tightening ``z_{1-alpha}`` (0: the mean only).
    tolerance : float
        Allowed relative excess (``LIMIT_TOLERANCE``).

    Returns
    -------
    LimitCheck
    """
    x = np.unique(np.clip(as_array("phase", phase, (None,)), 0.0, 1.0))
    d = promp.n_dofs
    worst, where = -np.inf, ""
    found: list[FloatArray] = []
    for name, r, low, high in _bounds(limits, d):
        if not (np.isfinite(low).any() or np.isfinite(high).any()):
            continue
        E = _excess(promp, x, r, low, high, kappa)
        t, c, e = _refine_maxima(promp, x, E, r, low, high, kappa)
        k, j = np.unravel_index(int(np.argmax(E)), E.shape)
        candidates = [(float(E[k, j]), float(x[k]), int(j))]
        if e.size:
            i = int(np.argmax(e))
            candidates.append((float(e[i]), float(t[i]), int(c[i])))
        value, at, col = max(candidates)
        if value > worst:
            side = "upper" if col < d else "lower"
            worst, where = value, f"{name} ({side}) DoF {col % d} at phase {at:.6g}"
        found.append(t[e > tolerance])
    phases = np.unique(np.concatenate(found)) if found else np.zeros(0)
    return LimitCheck(float(worst) if np.isfinite(worst) else 0.0, phases, where,
                      float(tolerance))
