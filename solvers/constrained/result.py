"""The result of a constrained conditioning: status, new ProMP, diagnostics.

Statuses (the documented set, :data:`STATUSES`):

- ``"solved"``: every constraint holds at the returned mean (limits and clearance
  tightened by ``kappa sigma`` when an alpha was given), via-points are hit, the SQP
  converged.
- ``"infeasible"``: no parameter vector satisfies the constraints; ``conflicts`` names
  an irreducible set of constraints that cannot hold together, the exact via-points
  they fight included (from a Farkas certificate: dropping any one of them leaves a
  set that can hold; :mod:`~promplan.solvers.constrained.infeasibility`). The
  returned ``promp`` is the unconstrained conditioned ProMP, never a silently
  violating plan dressed as a solution.
  With nonlinear constraints (clearance, task-space via-points) it is reported only
  when proven: the linear rows alone (via-points, limits, walls) have a certificate,
  or a nonlinear row that no step can change (its configuration pinned by exact
  via-points, e.g. the goal inside an obstacle) is violated. An infeasible
  *linearisation* proves nothing: the SQP then takes restoration steps.
- ``"not_converged"``: the SQP hit its iteration limit, or it is locally infeasible
  (the restoration steps cannot reduce the constraint violation: the message says
  "locally infeasible"; e.g. an unreachable task-space point), or the clearance still
  dips below ``d_safe`` between the grid phases after the refinement rounds, or the
  joint limits are still exceeded between the limit grid's phases after its refinement
  rounds (``limits_along``; ``limit_excess`` says by how much, the message where);
  ``promp`` is the last iterate and ``residuals`` say by how much it violates.
- ``"solver_failed"``: the QP backend failed (message in ``message``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np

from promplan.validation import FloatArray, freeze

__all__ = ["STATUSES", "Conflict", "ConstrainedResult", "Residuals", "Timings", "WarmStart"]

STATUSES = ("solved", "infeasible", "not_converged", "solver_failed")


class Conflict(NamedTuple):
    """One constraint taking part in an infeasibility.

    Attributes
    ----------
    name : str
        Constraint family (``"position_limit"``, ``"via_point[0]"`` (i-th joint-space
        via-point (Observation) of the request), ``"clearance"``...).
    side : str
        ``"lower"``, ``"upper"`` or ``"equal"`` (via-points and other equalities).
    item : int
        DoF (limits, via-points: one record per DoF of a via-point taking part) or
        (link, obstacle) pair index (clearance).
    phases : tuple of float
        Phases of the rows involved.
    weight : float
        Largest Farkas multiplier among the rows (relative importance).
    """

    name: str
    side: str
    item: int
    phases: tuple[float, ...]
    weight: float

    def __str__(self) -> str:
        ph = self.phases
        where = f"phase {ph[0]:.3g}" if len(ph) == 1 else f"phases {ph[0]:.3g}..{ph[-1]:.3g}"
        return f"{self.name} ({self.side}, item {self.item}, {where})"


class Residuals(NamedTuple):
    """Constraint residuals at the returned mean (0 = exactly satisfied).

    Attributes
    ----------
    equality : float
        Largest |via-point residual|: task-space points [m]; joint via-points, like
        ``inequality``, in the measure of
        :meth:`~promplan.solvers.constrained.qp.WhitenedQP.violation` (the row's own
        units [rad, rad/s, ...] where its standard deviation under the conditioned
        prior is at most one unit, standard deviations where it is larger:
        scale-invariant).
    inequality : float
        Largest violation of a (tightened) linear limit, ``max(0, ...)``, in that
        measure.
    clearance : float
        Largest violation of a (tightened) nonlinear inequality (clearance).
    min_clearance : float
        Smallest true nonlinear constraint margin ``g(v) - lower`` on the grid phases
        (inf when none).
    swept_clearance : float
        Smallest ``distance - d_safe`` of the mean path sampled between (and at) the
        clearance grid phases [m], untightened, at the resolution where ``swept_bound``
        holds (constraints with ``check_between``, e.g. RobotClearance; inf when none).
    swept_bound : float
        Certified lower bound of the same anywhere on the path [m] (exact distances at
        the samples and the motion bound in between); a "solved" result has
        ``swept_bound >= -swept_tolerance``, and the true minimum lies in
        ``[swept_bound, swept_clearance]``.
    """

    equality: float = 0.0
    inequality: float = 0.0
    clearance: float = 0.0
    min_clearance: float = float("inf")
    swept_clearance: float = float("inf")
    swept_bound: float = float("inf")


class Timings(NamedTuple):
    """Wall times [s] of the phases of one call."""

    setup: float = 0.0
    solve: float = 0.0
    total: float = 0.0


def _frozen(value: Any) -> Any:
    """A read-only deep copy: arrays copied and made read-only, mappings wrapped in
    ``MappingProxyType``, lists and tuples made tuples; other values kept."""
    if isinstance(value, np.ndarray):
        out = value.copy()
        freeze(out)
        return out
    if isinstance(value, Mapping):
        return MappingProxyType({k: _frozen(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(_frozen(v) for v in value)
    return value


@dataclass(frozen=True, eq=False)
class WarmStart:
    """Reusable solver state for a similar request (same constraint layout); immutable.

    Attributes
    ----------
    z : (M,) array
        Whitened solution (a read-only copy of what was passed).
    active : Mapping
        ``"linear"``: the rows (bool array) that were in the QP working set;
        ``"refined_phases"``: constraint index -> phases added to its clearance grid;
        ``"limit_phases"``: phases added to the limit grid (``limits_along``; only when
        some were).
        A read-only view (``MappingProxyType``, arrays read-only, copies of the input).
    """

    z: FloatArray
    active: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "z", _frozen(np.asarray(self.z, dtype=float)))
        object.__setattr__(self, "active", _frozen(dict(self.active)))


class ConstrainedResult(NamedTuple):
    """Outcome of :func:`~promplan.solvers.constrained.condition_constrained`.

    Attributes
    ----------
    status : str
        One of :data:`STATUSES`.
    promp : ProMP
        The new ProMP: mean moved to the QP solution, covariance the conditioned one.
    iterations : int
        SQP iterations (1 for a pure QP).
    qp_solves : int
        QPs solved (cutting-plane rounds summed over SQP iterations).
    residuals : Residuals
    timings : Timings
    conflicts : tuple of Conflict
        Conflicting constraints when infeasible (empty otherwise).
    objective : float
        Mahalanobis distance squared ``(v - mu')^T Sigma'^{-1} (v - mu')`` = 2 KL between
        the new and the conditioned distribution (same covariance).
    warm_start : WarmStart | None
        Pass as ``warm_start=`` to a similar request.
    message : str
    cov_scale : float
        s with covariance ``s^2 Sigma'`` (1 unless ``covariance="scale"`` shrank it).
    grid : (n,) array
        The phases the joint limits and walls were enforced on (read-only): ``steps``,
        the via-point phases and, with ``limits_along``, the phases the limit check
        added (pass it as ``steps=`` to a similar request to start from it).
    limit_excess : float or None
        With ``limits_along`` and limits: the largest excess of a (chance-tightened)
        limit of the returned ProMP along the whole movement, relative to the bound
        (:class:`~promplan.solvers.constrained.limits.LimitCheck`; <= ``LIMIT_TOLERANCE``
        when solved, negative: the margin). None when not checked.
    limit_worst : str
        Where that excess is (``"velocity_limit (upper) DoF 2 at phase 0.4973"``; ""
        when not checked).
    """

    status: str
    promp: Any
    iterations: int
    qp_solves: int
    residuals: Residuals
    timings: Timings
    conflicts: tuple[Conflict, ...]
    objective: float
    warm_start: WarmStart | None
    message: str = ""
    cov_scale: float = 1.0
    grid: FloatArray = _frozen(np.zeros(0))
    limit_excess: float | None = None
    limit_worst: str = ""

    @property
    def ok(self) -> bool:
        """True when ``status == "solved"``."""
        return self.status == "solved"
