"""Value types of constrained conditioning: constraint blocks and the weight-space problem.

Everything here lives in the ProMP's parameter space ``v`` (``v = w`` for a full ProMP;
``w = Omega v + offset`` for a reduced one, math.md "Dimensionality reduction"). A
constraint block is a set of linear rows ``lower <= A v <= upper`` (an equality when
``lower == upper``); nonlinear constraints (obstacle clearance, task-space via-points)
produce such blocks when linearised at an iterate (see :class:`NonlinearConstraint`).

The problem solved (math.md, "Constrained conditioning (the QP)") is

    minimise (v - mu')^T Sigma'^{-1} (v - mu')  subject to the blocks,

worked in whitened variables ``v = mu' + L z`` with ``L L^T = Sigma'`` so that the
objective is ``|z|^2`` and no inverse is ever formed. A block marked ``chance`` is
tightened by ``kappa sqrt(a^T Sigma' a) = kappa |a^T L|`` per row, kappa = z_{1-alpha}.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from promplan.errors import InvalidInputError
from promplan.validation import FloatArray, freeze

__all__ = [
    "ConstrainedProblem",
    "ConstraintBlock",
    "Linearization",
    "NonlinearConstraint",
    "pinned_phases",
    "row_label",
    "whitening_factor",
]


def whitening_factor(cov: FloatArray, rel_tol: float = 1e-10,
                     reference: float | None = None) -> FloatArray:
    """Square root ``L (M, r)`` of a PSD covariance with ``L L^T = cov``, dropping the
    directions whose variance is at the round-off level.

    Exact conditioning (via-points) leaves directions of zero variance; a Cholesky with
    jitter would keep them at sqrt(jitter), and the whitened QP would then amplify
    round-off along them. Here they are removed: the mean cannot move along a direction
    of zero variance (the KL objective is infinite there), and a constraint that needs
    it becomes a "fixed" row checked as it stands.

    Parameters
    ----------
    cov : (M, M) array
        Sigma' (the conditioned covariance).
    rel_tol : float
        Eigenvalues below ``rel_tol * max(top, reference)`` are dropped (top: the
        largest eigenvalue of ``cov``).
    reference : float, optional
        The variance scale at which ``cov`` was *computed*: the largest eigenvalue of
        the prior before conditioning. ``Sigma' = Sigma - K H Sigma`` carries round-off
        of order ``eps |Sigma|`` times the conditioning's amplification (measured up
        to ``1e-12 |Sigma|`` with 10 exact via-points on 10 basis functions), whatever
        is left of ``Sigma'``: after many via-points Sigma''s own largest eigenvalue
        can be the fit's floor (``1e-8``), and a cut relative to it alone keeps
        round-off directions (QA: 7 exact via-points gave "solver_failed").
        None: relative to ``top`` only.
    """
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    top = float(vals[-1]) if vals.size else 0.0
    level = max(top, 0.0 if reference is None else float(reference))
    keep = vals > rel_tol * max(level, 1e-300)
    return np.asarray(vecs[:, keep] * np.sqrt(vals[keep]))


def pinned_phases(design: FloatArray, factor: FloatArray, rel_tol: float = 1e-9) -> np.ndarray:
    """Which phases of a nonlinear constraint the distribution cannot move at all.

    A constraint that depends on v only through ``x_t = H_t v + c_t`` (clearance, task
    via-points: the configuration or point at phase t) is constant on the feasible set
    ``mu' + range(L)`` where ``H_t L = 0``, e.g. at the phase of an exact joint
    via-point on every DoF that H_t reads: its value there can be neither improved
    nor spoiled by any step, so a violation there is a proof of infeasibility, unlike
    an infeasible linearisation.

    Parameters
    ----------
    design : (n, p, M) array
        ``H_t`` per phase.
    factor : (M, r) array
        L.
    rel_tol : float
        ``|H_t L|_F <= rel_tol |H_t|_F`` times the widest direction's standard deviation
        counts as zero (round-off of exact conditioning, as in
        :meth:`~promplan.solvers.constrained.qp.WhitenedQP.from_rows`).

    Returns
    -------
    (n,) bool array
    """
    if design.shape[0] == 0:
        return np.zeros(0, bool)
    widest = float(np.sqrt(np.einsum("ij,ij->j", factor, factor)).max(initial=0.0))
    HL = design @ factor
    moved = np.sqrt(np.einsum("npr,npr->n", HL, HL))
    size = np.sqrt(np.einsum("npm,npm->n", design, design))
    return np.asarray(moved <= rel_tol * size * widest)


class ConstraintBlock(NamedTuple):
    """Linear rows ``lower <= A v <= upper`` sharing one name.

    Attributes
    ----------
    name : str
        Constraint family, e.g. ``"position_limit"``, ``"via_point[0]"``,
        ``"clearance"``. Used to name conflicting constraints.
    A : (m, M) array
        Rows in parameter space.
    lower, upper : (m,) arrays
        Bounds (``-inf`` / ``inf`` for a missing side; equal for an equality) in the
        row's units (rad, rad/s, m ...).
    phase : (m,) array
        Phase of each row (for reports).
    item : (m,) int array
        The DoF (limits, via-points) or the pair index (clearance) of each row.
    chance : bool
        Tighten by ``kappa |a^T L|`` when the problem has an alpha.
    conditioned : bool
        The covariance was conditioned exactly on these rows (exact via-points):
        ``A Sigma' = 0``, so ``A L = 0`` and the rows are "fixed" in the whitened QP
        (checked as they stand at mu', which meets them); what a computed ``A L``
        holds is round-off, which the QP would otherwise treat as directions.
    """

    name: str
    A: FloatArray
    lower: FloatArray
    upper: FloatArray
    phase: FloatArray
    item: np.ndarray
    chance: bool = True
    conditioned: bool = False

    @property
    def n_rows(self) -> int:
        """Number of rows m."""
        return int(self.A.shape[0])


def row_label(block: ConstraintBlock, row: int, side: str) -> str:
    """Human-readable name of one row of a block (``side`` is "lower", "upper" or "equal")."""
    return f"{block.name} {side} (item {int(block.item[row])}, phase {block.phase[row]:.4g})"


class Linearization(NamedTuple):
    """A nonlinear constraint ``g(v) >= lower`` (or ``== lower``) linearised at ``v_k``.

    Attributes
    ----------
    values : (m,) array
        ``g(v_k)``.
    jacobian : (m, M) array
        ``dg/dv`` at ``v_k``.
    lower : (m,) array
        Required lower bound (``d_safe`` for clearance, the target for an equality).
    phase : (m,) array
    item : (m,) int array
        Pair / DoF index of each row.
    equality : bool
        Rows are equalities ``g(v) == lower``.
    """

    values: FloatArray
    jacobian: FloatArray
    lower: FloatArray
    phase: FloatArray
    item: np.ndarray
    equality: bool = False

    def block(self, name: str, v_k: FloatArray, chance: bool) -> ConstraintBlock:
        """Rows ``g(v_k) + J (v - v_k) >= lower`` as a linear block in ``v``."""
        shift = self.jacobian @ v_k - self.values
        lo = self.lower + shift
        hi = lo.copy() if self.equality else np.full_like(lo, np.inf)
        return ConstraintBlock(name, self.jacobian, lo, hi, self.phase, self.item,
                               chance and not self.equality)


class NonlinearConstraint(Protocol):
    """What the SQP needs from a nonlinear constraint (clearance, task via-point).

    ``linearize(v)`` returns the rows at the parameter iterate ``v`` (it may drop rows far
    from active, e.g. pairs farther than an activation distance); ``evaluate(v)`` returns
    the true values and bounds of *every* row so that the final check is exhaustive.
    Optionally, ``pinned_rows(factor) -> (m,) bool`` says which rows of ``evaluate``
    the distribution cannot move (:func:`pinned_phases`): a violation of such a row
    proves the problem infeasible.
    """

    name: str
    chance: bool

    def linearize(self, v: FloatArray) -> Linearization:
        """Rows linearised at ``v``."""
        ...

    def evaluate(self, v: FloatArray) -> Linearization:
        """All rows (with Jacobians, for the chance tightening) at ``v``."""
        ...


@dataclass(frozen=True)
class ConstrainedProblem:
    """The weight-space problem: a Gaussian and constraints on its parameters.

    Parameters
    ----------
    mean : (M,) array
        mu' (the prior conditioned on via-points and context).
    factor : (M, r) array
        L with ``L L^T = Sigma'`` (:func:`whitening_factor`: the symmetric square root
        on the r directions with non-zero variance); the whitening map is
        ``v = mean + L z``, z of size r.
    blocks : tuple of ConstraintBlock
        Linear constraints (limits, joint-space via-points, walls).
    nonlinear : tuple of NonlinearConstraint
        Constraints re-linearised by the SQP (clearance, task-space via-points).
    kappa : float
        Chance tightening z_{1-alpha} >= 0 (0 = constraints on the mean only; a
        negative kappa, alpha > 0.5, would make the rows non-convex and is refused).
    tightening : (M, s) array, optional
        Factor ``T`` (``T T^T`` the covariance the chance constraints hold under, the
        returned one) when it is not ``factor``'s: with task-space via-points the mean
        moves in the metric of the covariance before the task conditioning (``factor``,
        the via-points are nonlinear equalities of the SQP) and the rows are tightened
        by ``kappa |a^T T|`` under the task-conditioned covariance. Default: ``factor``.
    start : (r,) array, optional
        Whitened start point of the SQP when no warm start is given (default 0; with
        task-space via-points the whitened task-conditioned mode).
    """

    mean: FloatArray
    factor: FloatArray
    blocks: tuple[ConstraintBlock, ...] = ()
    nonlinear: tuple[NonlinearConstraint, ...] = ()
    kappa: float = 0.0
    tightening: FloatArray | None = None
    start: FloatArray | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.kappa) and self.kappa >= 0.0):
            raise InvalidInputError("kappa", "a finite number >= 0 (z_{1-alpha}, alpha < 0.5)",
                                    repr(self.kappa))
        if self.tightening is not None and self.tightening.shape[0] != self.mean.shape[0]:
            raise InvalidInputError("tightening", f"shape ({self.mean.shape[0]}, s)",
                                    f"shape {self.tightening.shape}")
        if self.start is not None and self.start.shape != (self.factor.shape[1],):
            raise InvalidInputError("start", f"shape ({self.factor.shape[1]},)",
                                    f"shape {self.start.shape}")
        freeze(self.mean, self.factor)
        for a in (self.tightening, self.start):
            if a is not None:
                freeze(a)

    @property
    def tightening_factor(self) -> FloatArray:
        """T of the chance tightening (``tightening``, default ``factor``)."""
        return self.factor if self.tightening is None else self.tightening

    @property
    def n_params(self) -> int:
        """Number of parameters M."""
        return int(self.mean.shape[0])

    @property
    def n_whitened(self) -> int:
        """Number r of whitened variables (directions with variance)."""
        return int(self.factor.shape[1])

    def params_from_whitened(self, z: FloatArray) -> FloatArray:
        """``v = mean + L z``."""
        return self.mean + self.factor @ z

    def whitened_from_params(self, v: FloatArray) -> FloatArray:
        """``z = L^+ (v - mean)`` (least squares; exact when v - mean is in range(L))."""
        z, *_ = np.linalg.lstsq(self.factor, v - self.mean, rcond=None)
        return np.asarray(z)
