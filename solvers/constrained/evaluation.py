"""Evaluation of a distribution, not only its mean: violation rates by sampling.

Draws trajectories from a (constrained) ProMP and checks every constraint at every
step of a phase grid: joint limits and walls (vectorised), point clearance (analytic)
and robot clearance (the collision module's batched distance check over all samples
at once). Two figures per constraint family:

- ``row_rate``: the largest, over rows (step x DoF / pair), empirical probability that
  the row is violated: the quantity a chance constraint bounds by alpha;
- ``path_rate``: the fraction of sampled paths violating anywhere (Frank et al.'s
  "violation rate from sampled paths").
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from promplan.deadline import Deadline, check_deadline
from promplan.errors import InvalidInputError
from promplan.solvers.constrained.clearance import PointClearance
from promplan.solvers.constrained.limits import JointLimits, Wall
from promplan.validation import FloatArray, check_int, describe

__all__ = ["ViolationReport", "estimate_violation_rate"]


class ViolationReport(NamedTuple):
    """Violation rates of a sampled distribution.

    Attributes
    ----------
    n_samples : int
    path_rate : float
        Fraction of paths violating any constraint anywhere.
    row_rate : float
        Largest per-row violation probability over all constraints.
    families : dict
        Family name -> ``(row_rate, path_rate)`` ("position_limit", "velocity_limit",
        "acceleration_limit", wall names, "clearance").
    min_margin : float
        Smallest constraint margin seen over all samples (negative = violated).
    """

    n_samples: int
    path_rate: float
    row_rate: float
    families: dict[str, tuple[float, float]]
    min_margin: float

    def standard_error(self, p: float) -> float:
        """Binomial standard error of a rate p at this sample size."""
        return float(np.sqrt(max(p * (1 - p), 0.0) / max(self.n_samples, 1)))


def _rates(viol: np.ndarray) -> tuple[float, float]:
    """viol: (S, rows) bool -> (max row rate, path rate)."""
    if viol.size == 0:
        return 0.0, 0.0
    return float(viol.mean(axis=0).max()), float(viol.any(axis=1).mean())


def estimate_violation_rate(
    promp: Any,
    *,
    limits: JointLimits | None = None,
    walls: Sequence[Wall] = (),
    clearance: Sequence[Any] = (),
    steps: int = 101,
    n_samples: int = 10_000,
    rng: np.random.Generator | None = None,
    chunk: int = 2000,
    deadline: Deadline | None = None,
) -> ViolationReport:
    """Sample ``n_samples`` paths of ``promp`` and measure constraint violations.

    Parameters
    ----------
    promp : ProMP
    limits : JointLimits, optional
    walls : sequence of Wall
    clearance : sequence of PointClearance / RobotClearance
        Evaluated on their own phase grids (their ``d_safe`` is the bound).
    steps : int
        Phase grid ``linspace(0, 1, steps)`` for limits and walls.
    n_samples : int
    rng : numpy.random.Generator, optional
        Default ``default_rng(0)`` (reproducible).
    chunk : int
        Samples per batch (memory bound).
    deadline : Deadline, optional
        Wall-clock budget (:class:`promplan.deadline.Deadline`), checked before every
        batch (stage ``"violation sampling sample i"``); None: no budget.

    Returns
    -------
    ViolationReport
    """
    n = check_int("n_samples", n_samples, low=1)
    check_int("steps", steps, low=2)
    rng = np.random.default_rng(0) if rng is None else rng
    if not isinstance(rng, np.random.Generator):
        raise InvalidInputError("rng", "a numpy.random.Generator", describe(rng))
    phase = np.linspace(0.0, 1.0, steps)
    lims = None if limits is None else limits.validated(promp.n_dofs)
    fam: dict[str, list[np.ndarray]] = {}
    min_margin = np.inf

    def add(name: str, margin: FloatArray) -> None:
        nonlocal min_margin
        fam.setdefault(name, []).append(margin.reshape(margin.shape[0], -1) < 0)
        if margin.size:
            min_margin = min(min_margin, float(margin.min()))

    done = 0
    while done < n:
        check_deadline(deadline, f"violation sampling sample {done}")
        s = min(chunk, n - done)
        v = promp.sample_params(s, rng)
        if lims is not None:
            inf = np.full(promp.n_dofs, np.inf)
            bounds = (
                ("position_limit", 0, lims.position_min, lims.position_max,
                 lims.position_min is not None or lims.position_max is not None),
                ("velocity_limit", 1, None if lims.velocity_max is None else -lims.velocity_max,
                 lims.velocity_max, lims.velocity_max is not None),
                ("acceleration_limit", 2,
                 None if lims.acceleration_max is None else -lims.acceleration_max,
                 lims.acceleration_max, lims.acceleration_max is not None),
            )
            for name, order, lo, hi, present in bounds:
                if not present:
                    continue
                Y = _trajectories(promp, v, phase, order)
                lo_a = -inf if lo is None else lo
                hi_a = inf if hi is None else hi
                add(name, np.minimum(Y - lo_a, hi_a - Y))
        if walls:
            Y = _trajectories(promp, v, phase, 0)
            for w in walls:
                add(w.name, w.offset - Y @ np.asarray(w.normal, float))
        for c in clearance:
            add(getattr(c, "name", "clearance"), _clearance_margin(c, v))
        done += s
    families = {k: _rates(np.concatenate(vs, axis=0)) for k, vs in fam.items()}
    row = max((r for r, _ in families.values()), default=0.0)
    if fam:
        any_viol = np.zeros(n, bool)
        for vs in fam.values():
            any_viol |= np.concatenate(vs, axis=0).any(axis=1)
        path = float(any_viol.mean())
    else:
        path = 0.0
    return ViolationReport(n, path, row, families, float(min_margin))


def _trajectories(promp: Any, v: FloatArray, phase: FloatArray, order: int) -> FloatArray:
    """(S, n, d) trajectories of parameter samples v (S, M) at ``phase``."""
    H = promp.design(phase, order)  # (n d, M)
    c = promp.mean_trajectory(phase, order).ravel() - H @ promp.mean
    return np.asarray((v @ H.T + c).reshape(v.shape[0], phase.shape[0], promp.n_dofs))


def _clearance_margin(c: Any, v: FloatArray) -> FloatArray:
    """(S, rows) margins ``distance - d_safe`` of a clearance constraint for samples v."""
    if isinstance(c, PointClearance):
        Y = np.einsum("npm,sm->snp", c._H, v) + c._c[None]
        dist = np.linalg.norm(Y[:, :, None, :] - c.centers[None, None], axis=-1) - c.radii
        return np.asarray(dist.reshape(v.shape[0], -1) - c.d_safe)
    if hasattr(c, "checker") and hasattr(c, "joints"):
        Q = np.einsum("ndm,sm->snd", c._H, v) + c._c[None]
        S, steps, d = Q.shape
        rep = c.checker.check(Q.reshape(S * steps, d), witnesses=False)
        return np.asarray(rep.distance.reshape(S, -1) - c.d_safe)
    raise InvalidInputError("clearance", "PointClearance or RobotClearance", describe(c))
