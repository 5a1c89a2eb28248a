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

__all__ = ["JointLimits", "Wall", "limit_blocks", "wall_blocks"]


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
    if limits.position_min is not None or limits.position_max is not None:
        lo, hi = limits.position_bounds(d)
        H, c = _rows(promp, phase, 0)
        b = _block("position_limit", H, c, lo, hi, phase, d)
        if b is not None:
            out.append(b)
    for name, r, bound in (("velocity_limit", 1, limits.velocity_max),
                           ("acceleration_limit", 2, limits.acceleration_max)):
        if bound is None:
            continue
        H, c = _rows(promp, phase, r)
        b = _block(name, H, c, -bound, bound, phase, d)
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
