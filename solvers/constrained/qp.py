"""The weight-space QP in whitened variables, solved through qpsolvers (OSQP default).

With ``v = mu' + L z`` (``L L^T = Sigma'``) the objective of math.md's constrained
conditioning, ``(v - mu')^T Sigma'^{-1} (v - mu')``, is ``|z|^2`` and every linear row
``lower <= a^T v <= upper`` becomes ``lower - a^T mu' <= (L^T a)^T z <= upper - a^T mu'``;
a chance row is tightened by ``kappa |L^T a|`` (math.md: ``a^T mu <= b - z_{1-alpha}
sqrt(a^T Sigma' a)``). So the QP is the projection of the origin onto a polytope:

    minimise 1/2 |z|^2   subject to   lo <= C z <= hi,   C = A L  (rows normalised).

Most of the thousands of limit rows are inactive. They are handled by a working set
(cutting planes): solve with the rows violated or near-active at the start point plus
the warm-start rows, check *all* rows, add the violated ones, repeat. Because the
objective is a projection, a subproblem solution that satisfies every row is the
optimum of the full problem. The final active set is then re-solved exactly
(least-norm solution of the active equalities) so via-points hold to round-off,
which an ADMM solver alone does not give.

An infeasible subproblem means the full problem is infeasible; the rows taking part
are found by :func:`promplan.solvers.constrained.infeasibility.find_conflicts` (the
exact via-points included).
"""

from __future__ import annotations

import warnings
from typing import Any, NamedTuple

import numpy as np
import scipy.sparse as sp

from promplan.errors import SolverError
from promplan.validation import FloatArray

__all__ = ["FIXED_VIOLATED", "MAX_WHITENED_NORM", "QPOptions", "WhitenedQP", "WhitenedSolution",
           "solve_whitened_qp"]

FIXED_VIOLATED = "constraints violated where the distribution has no variance"
"""Message of a :class:`WhitenedSolution` infeasible because a fixed row is violated."""


MAX_WHITENED_NORM = 1e6
"""A QP whose least-norm point is farther than this (whitened units: standard
deviations of the conditioned prior) is reported infeasible by the LDP backend: such a
point is no plan, and the conflict certificate's box counts the same sets infeasible
(nearly parallel rows, e.g. velocity limits between two close via-points, meet only
there)."""


class QPOptions(NamedTuple):
    """Settings of the whitened QP.

    Attributes
    ----------
    solver : str
        "ldp" (default: dense least-distance programming by NNLS, exact, the fastest
        measured here) or a qpsolvers backend ("osqp", "clarabel"; warm-started
        with the previous iterate, sparse matrices).
    tolerance : float
        Allowed violation of a row (:meth:`WhitenedQP.violation`: in the row's units,
        relative to its standard deviation where that exceeds one unit).
    eps : float
        Solver absolute/relative tolerance.
    margin : float
        Rows whose slack at the start point is below ``margin`` (normalised units,
        i.e. whitened distance) enter the initial working set.
    max_rounds : int
        Cutting-plane rounds before giving up.
    max_iter : int
        OSQP iteration limit per solve.
    """

    solver: str = "ldp"
    tolerance: float = 1e-7
    eps: float = 1e-9
    margin: float = 0.5
    max_rounds: int = 30
    max_iter: int = 20000


class WhitenedQP(NamedTuple):
    """``minimise 1/2 |z|^2  s.t.  lo <= C z <= hi`` (rows with ``lo == hi`` are equalities).

    Attributes
    ----------
    C : (m, M) array
        Rows (normalised to unit norm where non-zero).
    lo, hi : (m,) arrays
    scale : (m,) array
        The norms the rows were divided by (0 for rows that z cannot move).
    """

    C: FloatArray
    lo: FloatArray
    hi: FloatArray
    scale: FloatArray

    @staticmethod
    def from_rows(C: FloatArray, lo: FloatArray, hi: FloatArray,
                  reference: FloatArray | None = None,
                  fixed: np.ndarray | None = None) -> WhitenedQP:
        """Normalise rows ``lo <= C z <= hi`` (rows the distribution cannot move are kept
        with scale 0 and checked as they stand).

        A row whose norm (its standard deviation, for ``C = A L``) is a millionth of
        the largest one is "fixed": the distribution cannot move it (e.g. a limit at an
        exact via-point). So is a row below ``1e-9`` times its ``reference`` (m,)
        (:func:`~promplan.solvers.constrained.sqp.whiten_blocks` passes ``|a|`` times the
        widest direction's standard deviation): the round-off of a row that exact
        conditioning removed, e.g. the via-point itself, whatever the other rows of the
        call (rows of a block of via-points alone would otherwise be normalised noise).
        Rows marked in ``fixed`` (m,) bool are fixed whatever their norm (rows the
        covariance was conditioned on exactly: ``C = 0`` up to round-off).
        """
        norms = np.sqrt(np.einsum("ij,ij->i", C, C))
        if fixed is not None:
            norms = np.where(fixed, 0.0, norms)
        big = norms > 1e-6 * float(norms.max(initial=0.0))
        if reference is not None:
            big &= norms > 1e-9 * reference
        s = np.where(big, norms, 1.0)
        Cn = np.where(big[:, None], C / s[:, None], 0.0)
        return WhitenedQP(Cn, lo / s, hi / s, np.where(big, norms, 0.0))

    def violation(self, z: FloatArray) -> FloatArray:
        """Per-row violation ``max(lo - C z, C z - hi, 0)``, the measure every tolerance
        of the QP and the SQP applies to: in the row's own units (rad, rad/s, m) where
        the row's standard deviation ``scale`` is at most one unit, and in standard
        deviations where it is larger, i.e. the original-unit violation divided by
        ``max(1, scale)`` (fixed rows, scale 0: as they stand).

        An absolute test alone is not scale-invariant: the same problem re-timed to a
        short duration has acceleration rows of standard deviation ``3e7`` rad/s^2,
        whose round-off ``1e-14`` in normalised units is ``3e-7`` rad/s^2, and the
        QP's absolute ``1e-7`` called it violated ("solver_failed" at ``T = 1e-3`` s
        while ``T = 2e-3`` s was solved; QA). A test in standard deviations alone would
        be far too strict for rows of tiny variance (near exact via-points).
        """
        r = self.C @ z
        v = np.maximum(np.maximum(self.lo - r, r - self.hi), 0.0)
        return v * np.minimum(np.where(self.scale > 0, self.scale, 1.0), 1.0)


class WhitenedSolution(NamedTuple):
    """Outcome of :func:`solve_whitened_qp`.

    Attributes
    ----------
    status : str
        "solved", "infeasible" or "solver_failed".
    z : (M,) array
        Solution (the start point when not solved).
    working : (m,) bool array
        Rows in the final working set.
    active : (m,) bool array
        Rows active at the solution.
    rounds : int
        Subproblems solved.
    message : str
    """

    status: str
    z: FloatArray
    working: np.ndarray
    active: np.ndarray
    rounds: int
    message: str = ""


def _solve_subproblem(qp: WhitenedQP, rows: np.ndarray, z0: FloatArray,
                      box: tuple[FloatArray, FloatArray] | None,
                      options: QPOptions) -> tuple[str, FloatArray, str]:
    """Solve the QP restricted to ``rows`` with qpsolvers; returns (status, z, message)."""
    n = z0.shape[0]
    C, lo, hi = qp.C[rows], qp.lo[rows], qp.hi[rows]
    eq = lo == hi
    if options.solver == "ldp":
        status, z, msg = _solve_ldp(C, lo, hi, box, n)
        if status != "solved" or _subproblem_violation(qp, rows, z, box) <= options.tolerance:
            return status, z, msg
        # Still inaccurate (every row of the subproblem is checked, the working ones
        # included): the interior-point backend on the same rows.
        options = options._replace(solver="clarabel")
    from qpsolvers import Problem, solve_problem

    up = ~eq & np.isfinite(hi)
    dn = ~eq & np.isfinite(lo)
    G = np.vstack([C[up], -C[dn]])
    h = np.concatenate([hi[up], -lo[dn]])
    problem = Problem(
        sp.eye(n, format="csc"), np.zeros(n),
        sp.csc_matrix(G) if G.shape[0] else None, h if G.shape[0] else None,
        sp.csc_matrix(C[eq]) if eq.any() else None, lo[eq] if eq.any() else None,
        None if box is None else box[0], None if box is None else box[1],
    )
    kwargs: dict[str, Any] = {}
    if options.solver == "osqp":
        kwargs = {"eps_abs": options.eps, "eps_rel": options.eps, "polishing": True,
                  "max_iter": options.max_iter, "eps_prim_inf": 1e-7}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = solve_problem(problem, solver=options.solver, initvals=z0, **kwargs)
    except Exception as exc:  # backend crash: re-raised typed
        raise SolverError(f"QP backend {options.solver!r} failed: {exc}") from exc
    if sol.found and sol.x is not None and np.all(np.isfinite(sol.x)):
        return _refined(qp, rows, np.asarray(sol.x, dtype=float), box, options, "")
    extras = sol.extras if isinstance(sol.extras, dict) else {}
    info = extras.get("info")
    text = str(getattr(info, "status", "")) if info is not None else str(extras.get("status", ""))
    text = text.replace("SolverStatus.", "").replace("PrimalInfeasible", "primal infeasible")
    if "infeasible" in text.lower() and "dual" not in text.lower():
        return "infeasible", z0, text
    x = getattr(sol, "x", None)
    if x is not None and np.all(np.isfinite(x)):
        # Inaccurate / iteration-limited: refined exactly, or usable when nearly holding.
        status, z, msg = _refined(qp, rows, np.asarray(x, dtype=float), box, options, text)
        if status == "solved":
            return status, z, msg
    return "solver_failed", z0, text or "no solution"


def _subproblem_violation(qp: WhitenedQP, rows: np.ndarray, z: FloatArray,
                          box: tuple[FloatArray, FloatArray] | None) -> float:
    """Largest violation of the subproblem's rows [their units] and box at z."""
    viol = float(qp.violation(z)[rows].max(initial=0.0))
    if box is not None:
        viol = max(viol, float(np.max(box[0] - z, initial=0.0)),
                   float(np.max(z - box[1], initial=0.0)))
    return viol


def _refined(qp: WhitenedQP, rows: np.ndarray, x: FloatArray,
             box: tuple[FloatArray, FloatArray] | None, options: QPOptions,
             text: str) -> tuple[str, FloatArray, str]:
    """A backend's solution of the subproblem on ``rows``, made exact where needed.

    ADMM (OSQP) stops at ``eps`` in its own scaling, which can leave rows violated by
    more than ``options.tolerance`` (QA: 1.6e-6 against 1e-6), and the active face of
    such a point is not always the optimal one (polishing it then fails). The same
    subproblem is then solved exactly by least-distance programming (the rows are
    the backend's final working set, so the exact solve is small); an inexact point
    within ``100 tolerance`` is kept only if that fails too.
    """
    viol = qp.violation(x)[rows].max(initial=0.0)
    if viol <= options.tolerance:
        return "solved", x, text
    C, lo, hi = qp.C[rows], qp.lo[rows], qp.hi[rows]
    status, z, msg = _solve_ldp(C, lo, hi, box, x.shape[0])
    if status == "solved" and qp.violation(z)[rows].max(initial=0.0) <= options.tolerance:
        return "solved", z, f"{text} (refined exactly on the working set)".strip()
    if viol <= 100 * options.tolerance:
        return "solved", x, text
    why = (f"QP backend {options.solver!r} returned a point violating its rows by "
           f"{viol:.3g} (tolerance {options.tolerance:.3g}; the exact re-solve "
           + (f"gave: {msg})" if msg else
              f"violates them by {qp.violation(z)[rows].max(initial=0.0):.3g})"))
    return "solver_failed", x, f"{text}: {why}" if text else why


def _ldp_rows(C: FloatArray, lo: FloatArray, hi: FloatArray,
              box: tuple[FloatArray, FloatArray] | None,
              n: int) -> tuple[FloatArray, FloatArray]:
    """The one-sided rows ``G z >= g`` of ``lo <= C z <= hi`` and the finite box bounds."""
    up = np.isfinite(hi)
    dn = np.isfinite(lo)
    G = [-C[up], C[dn]]
    g = [-hi[up], lo[dn]]
    if box is not None:  # finite bounds only (an infinite one is no row)
        eye = np.eye(n)
        below, above = np.isfinite(box[0]), np.isfinite(box[1])
        G += [eye[below], -eye[above]]
        g += [box[0][below], -box[1][above]]
    return np.vstack(G), np.concatenate(g)


def _ldp_violation(G: FloatArray, g: FloatArray, z: FloatArray) -> float:
    """Largest violation ``max(g - G z)`` of the one-sided rows (0 when all hold)."""
    return float(np.max(g - G @ z, initial=0.0))


def _solve_ldp(C: FloatArray, lo: FloatArray, hi: FloatArray,
               box: tuple[FloatArray, FloatArray] | None, n: int) -> tuple[str, FloatArray, str]:
    """Least-distance programming by NNLS (Lawson and Hanson, ch. 23), exact and dense.

    ``min |z| s.t. G z >= g`` is solved by ``u = argmin_{u >= 0} |E u - f|`` with
    ``E = [G^T; g^T / s]``, ``f = e_{n+1}``; the residual ``r = E u - f`` gives
    ``z = -s r[:n] / r[n]``, and ``r = 0`` means infeasible (then u is a Farkas
    certificate). ``|r|^2 = 1 / (1 + |z / s|^2)``: without the scale ``s`` (the
    largest ``g_i / |G_i|``, a lower bound on ``|z|``) a far solution has a residual of
    round-off size and ``-r[:n] / r[n]`` loses its accuracy (QA: ``|z| = 1.5e4``
    violated its active rows by 1.8e-6; an elastic QP with ``|z| = 8e3`` was called
    infeasible). A solution beyond ``MAX_WHITENED_NORM`` standard deviations counts as
    infeasible, explicitly (before the scaling, the test ``r[n] >= -1e-12`` did the
    same implicitly: ``-r[n] = 1 / (1 + |z|^2)``). The point is then made exact on its
    active set (NNLS's positive multipliers): the least-norm solution of those rows as
    equalities, kept when it violates no row more.
    """
    from scipy.optimize import nnls

    Gm, gv = _ldp_rows(C, lo, hi, box, n)
    if Gm.shape[0] == 0:
        return "solved", np.zeros(n), ""
    norms = np.sqrt(np.einsum("ij,ij->i", Gm, Gm))
    ratio = np.divide(gv, norms, out=np.zeros_like(gv), where=norms > 0)
    s = max(1.0, float(ratio.max(initial=0.0)))
    E = np.vstack([Gm.T, gv[None, :] / s])
    f = np.zeros(n + 1)
    f[n] = 1.0
    try:
        u, _ = nnls(E, f, maxiter=50 * E.shape[1])
    except RuntimeError as exc:
        return "solver_failed", np.zeros(n), f"NNLS: {exc}"
    r = E @ u - f
    # The residual as it is, not NNLS's own report (QA: scipy's nnls said 0 with
    # n + 1 positive multipliers, a numerically singular fit, where |r| = 0.066).
    rnorm = float(np.linalg.norm(r))
    if rnorm <= 1e-10 or r[n] >= -1e-12:
        return "infeasible", np.zeros(n), "primal infeasible (LDP residual 0)"
    z = -s * r[:n] / r[n]
    if float(np.linalg.norm(z)) > MAX_WHITENED_NORM:
        return "infeasible", np.zeros(n), (
            f"no solution within |z| <= {MAX_WHITENED_NORM:.0e} standard deviations of "
            "the mean (LDP; not a proof: one may lie farther out)")
    active = u > 0
    if active.any():
        GA, gA = Gm[active], gv[active]
        zp, *_ = np.linalg.lstsq(GA, gA, rcond=1e-12)
        if _ldp_violation(Gm, gv, zp) <= _ldp_violation(Gm, gv, z):
            z = zp
    return "solved", z, ""


def _polish(qp: WhitenedQP, z: FloatArray, active: np.ndarray,
            tol: float) -> FloatArray:
    """Least-norm point of the active rows as equalities, kept if it stays feasible.

    Minimising |z|^2 on the active face ``C_A z = b_A`` gives ``z = C_A^+ b_A``; the
    sides come from where z sits. Returns z unchanged when the active rows are
    degenerate or the polished point violates another row.
    """
    if not active.any():
        return np.zeros_like(z) if qp.violation(np.zeros_like(z)).max(initial=0.0) <= tol else z
    CA = qp.C[active]
    r = CA @ z
    b = np.where(np.abs(r - qp.lo[active]) <= np.abs(r - qp.hi[active]),
                 qp.lo[active], qp.hi[active])
    zp, *_ = np.linalg.lstsq(CA, b, rcond=1e-10)
    if np.abs(CA @ zp - b).max() > tol or qp.violation(zp).max(initial=0.0) > tol:
        return z
    # The multipliers of the face must have the right signs (else z was optimal).
    lam, *_ = np.linalg.lstsq(CA.T, zp, rcond=1e-10)
    upper = b == qp.hi[active]
    eq = qp.lo[active] == qp.hi[active]
    ok = eq | np.where(upper, lam <= 1e-8, lam >= -1e-8)
    return zp if ok.all() else z


def solve_whitened_qp(
    qp: WhitenedQP,
    *,
    z0: FloatArray | None = None,
    working: np.ndarray | None = None,
    box: tuple[FloatArray, FloatArray] | None = None,
    options: QPOptions | None = None,
    fixed_tolerance: float | None = None,
) -> WhitenedSolution:
    """Solve ``minimise 1/2 |z|^2  s.t.  lo <= C z <= hi`` by a working set of rows.

    Parameters
    ----------
    qp : WhitenedQP
        Rows (m of them) in whitened coordinates.
    z0 : (M,) array, optional
        Start point (warm start; 0 by default).
    working : (m,) bool array, optional
        Rows to include from the start (warm start across requests / SQP iterations).
    box : ((M,), (M,)) arrays, optional
        Bounds on z (the SQP's trust region).
    options : QPOptions
    fixed_tolerance : float, optional
        Allowed violation of a fixed row (scale 0: no solve can change it) [its units];
        default ``options.tolerance``. The SQP passes its feasibility tolerance, the one
        its final check and the infeasibility certificate
        (:func:`~promplan.solvers.constrained.infeasibility.find_conflicts`) use: a
        fixed row is then "infeasible" exactly when it violates the constraint beyond
        what a "solved" result may (QA: a via-point 2e-7 above a limit was
        "solver_failed" between the QP's 1e-7 and the certificate's 1e-6).

    Returns
    -------
    WhitenedSolution
    """
    options = options or QPOptions()
    m, n = qp.C.shape
    z = np.zeros(n) if z0 is None else np.asarray(z0, dtype=float)
    if box is not None:
        z = np.clip(z, box[0], box[1])
    tol = options.tolerance
    # Rows z cannot move must hold as they are.
    fixed = qp.scale == 0
    if fixed.any():
        ftol = tol if fixed_tolerance is None else fixed_tolerance
        bad = fixed & ((qp.lo > ftol) | (qp.hi < -ftol))
        if bad.any():
            return WhitenedSolution("infeasible", z, bad, np.zeros(m, bool), 0, FIXED_VIOLATED)
    r = qp.C @ z
    slack = np.minimum(r - qp.lo, qp.hi - r)
    work = (~fixed) & ((slack < options.margin) | (qp.lo == qp.hi))
    if working is not None and working.shape == (m,):
        work |= working & ~fixed
    rounds = 0
    while True:
        rounds += 1
        rows = np.flatnonzero(work)
        if rows.size == 0 and box is None:
            z = np.zeros(n)
            status, msg = "solved", ""
        else:
            status, z_new, msg = _solve_subproblem(qp, rows, z, box, options)
            if status == "solver_failed" and options.solver != "clarabel":
                fallback = options._replace(solver="clarabel")
                status2, z2, msg2 = _solve_subproblem(qp, rows, z, box, fallback)
                if status2 == "solved" or status == "solver_failed":
                    status, z_new, msg = status2, z2, msg2
            if status != "solved":
                return WhitenedSolution(status, z, work, np.zeros(m, bool), rounds, msg)
            z = z_new
        viol = qp.violation(z)
        new = (viol > tol) & ~work & ~fixed
        if not new.any():
            break
        if rounds >= options.max_rounds:
            return WhitenedSolution("solver_failed", z, work, np.zeros(m, bool), rounds,
                                    "working set did not settle")
        work |= new
    r = qp.C @ z
    act_tol = max(10 * tol, 1e-6)
    active = (~fixed) & ((r - qp.lo <= act_tol) | (qp.hi - r <= act_tol))
    if box is None:
        z = _polish(qp, z, active, tol)
        r = qp.C @ z
        active = (~fixed) & ((r - qp.lo <= act_tol) | (qp.hi - r <= act_tol))
    return WhitenedSolution("solved", z, work, active, rounds)
