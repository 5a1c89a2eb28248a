"""Curvature of the constraints in the SQP's QP (task-space via-points).

The SQP of :mod:`~promplan.solvers.constrained.sqp` minimises ``|z|^2`` over the
linearised constraints: its model of the Lagrangian's Hessian is the identity, which
converges linearly where the multipliers are large (a task point far from the prior:
100 iterations and more, or a 2-cycle between two iterates) and lets restoration steps
stall. Constraints that know their second derivatives (``curvature(v, multipliers)``,
:class:`~promplan.solvers.constrained.viapoints.TaskViaPointConstraint`) add them:

    minimise  1/2 |x|^2 + 1/2 (x - z)^T B (x - z)   s.t. the linearised rows,

``B = L^T (sum_i lambda_i d^2 g_i / dv^2) L`` with the multipliers lambda of the
previous QP (an SQP step on the Lagrangian: quadratic convergence near a regular KKT
point). B is made safe first: its eigenvalues below ``-(1 - MIN_EIGENVALUE)`` are
raised so that ``W = I + B >= MIN_EIGENVALUE I``. With ``W = R^T R`` and
``c = R^-T B z`` the objective is ``1/2 |R x - c|^2`` + const, so ``y = R x - c`` turns
the QP back into a projection of the origin (the whitened QP's form, solved by the same
working-set LDP), rows ``C R^-1`` shifted by ``C R^-1 c``; the trust region is a box on
y around the iterate.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import solve_triangular

from promplan.solvers.constrained.problem import ConstrainedProblem, ConstraintBlock
from promplan.solvers.constrained.qp import (
    QPOptions,
    WhitenedQP,
    WhitenedSolution,
    solve_whitened_qp,
)
from promplan.validation import FloatArray

__all__ = ["MIN_EIGENVALUE", "estimate_multipliers", "lagrangian_curvature",
           "solve_with_curvature"]

#: Smallest eigenvalue of ``W = I + B`` (negative curvature is kept down to -0.9).
MIN_EIGENVALUE = 0.1


def lagrangian_curvature(problem: ConstrainedProblem, z: FloatArray,
                         multipliers: dict[int, FloatArray]) -> FloatArray | None:
    """``B = L^T (sum over constraints of their curvature) L`` (r, r) at ``z``, or None
    when no constraint with multipliers has a ``curvature`` method."""
    v = problem.params_from_whitened(z)
    total = None
    for j, lam in multipliers.items():
        nl = problem.nonlinear[j]
        if not hasattr(nl, "curvature") or not np.any(lam):
            continue
        part = nl.curvature(v, lam)
        total = part if total is None else total + part
    if total is None:
        return None
    L = problem.factor
    B: FloatArray = L.T @ total @ L
    return 0.5 * (B + B.T)


def solve_with_curvature(qp: WhitenedQP, z: FloatArray, B: FloatArray,
                         working: np.ndarray, radius: float, options: QPOptions,
                         fixed_tolerance: float) -> WhitenedSolution:
    """The QP of ``qp``'s rows with the curvature ``B`` (module docstring), trust region
    ``radius`` (a box on y); the solution's ``z`` is the new iterate x."""
    n = z.shape[0]
    w, V = np.linalg.eigh(B)
    w = np.maximum(w, MIN_EIGENVALUE - 1.0)
    B_safe = (V * w) @ V.T
    R = np.linalg.cholesky(np.eye(n) + B_safe).T  # W = R^T R, R upper triangular
    c = solve_triangular(R, B_safe @ z, trans="T")
    R_inv = solve_triangular(R, np.eye(n))
    Cy = qp.C @ R_inv
    shift = Cy @ c
    norms = np.sqrt(np.einsum("ij,ij->i", Cy, Cy))
    moving = qp.scale > 0
    s = np.where(moving, norms, 1.0)
    qp_y = WhitenedQP(np.where(moving[:, None], Cy / s[:, None], 0.0),
                      np.where(moving, (qp.lo - shift) / s, qp.lo),
                      np.where(moving, (qp.hi - shift) / s, qp.hi),
                      np.where(moving, qp.scale * norms, 0.0))
    y0 = R @ z - c
    sol = solve_whitened_qp(qp_y, z0=y0, working=working, box=(y0 - radius, y0 + radius),
                            options=options, fixed_tolerance=fixed_tolerance)
    return sol._replace(z=R_inv @ (sol.z + c))


def estimate_multipliers(problem: ConstrainedProblem, qp: WhitenedQP,
                         sol: WhitenedSolution, z: FloatArray, B: FloatArray | None,
                         nl_blocks: Sequence[ConstraintBlock], m_lin: int
                         ) -> dict[int, FloatArray]:
    """Multipliers of the rows of the nonlinear constraints that have a curvature, from
    the QP's stationarity ``x + B (x - z) + C_A^T mu = 0`` on its active rows (least
    squares), in the constraints' own units (``lambda = mu / scale``)."""
    x = sol.z
    grad = x if B is None else x + B @ (x - z)
    active = np.flatnonzero(sol.active & (qp.scale > 0))
    out: dict[int, FloatArray] = {}
    if active.size == 0:
        return out
    mu = np.zeros(qp.C.shape[0])
    mu[active] = np.linalg.lstsq(qp.C[active].T, -grad, rcond=1e-10)[0]
    lam = np.divide(mu, qp.scale, out=np.zeros_like(mu), where=qp.scale > 0)
    start = m_lin
    for j, block in enumerate(nl_blocks):
        rows = slice(start, start + block.n_rows)
        start += block.n_rows
        if hasattr(problem.nonlinear[j], "curvature"):
            out[j] = lam[rows].copy()
    return out
