"""Which constraints conflict: an irreducible Farkas certificate of an infeasible QP.

The one-sided rows ``G u <= h`` have no solution iff there are multipliers ``y >= 0``
with ``G^T y = 0`` and ``h^T y < 0`` (Farkas' lemma; an equality is its two sides).
Minimising ``sum y`` subject to them (``h^T y = -1``; a linear program, HiGHS dual
simplex through scipy) gives a sparse certificate: a vertex, whose support is an
irreducible infeasible subsystem (Gleeson and Ryan, 1990). Here the system carries a
box ``|u|_inf <= R`` around the conditioned mean whose rows are never reported,
``R = BOX_FACTOR * max(1, max |mu'|)`` (100 times the size of the parameters): the LP
is ``min sum y  s.t.  |G^T y| <= t, h^T y + R sum t = -1``, so a residual of
``G^T y`` costs R times its size instead of hiding inside the simplex's feasibility
tolerance. Nearly parallel rows (velocity limits at neighbouring phases) otherwise
admit "certificates" that need many more rows, all against plans with weights of
thousands, which the QP does not find either. A deletion filter over the support
(rows with multipliers above 1e-6 of the largest) then drops every row without which
the others still have a certificate: the reported rows cannot hold together at any
parameter vector within R of the mean, and without any one of them they can. (Without
a boxed certificate, the plain one is used: a set infeasible only far out.) The rows,
grouped by constraint block, side and DoF/pair, are the conflicts.

**Equalities conditioned away.** The QP is solved in whitened variables ``z`` of the
conditioned covariance ``Sigma'``; an exact via-point was conditioned on, so its rows
``H v = y*`` have no variance left (``H L = 0``) and, substituted out, could never
carry a multiplier: a limit that fights a via-point would be reported alone, as if
infeasible by itself. The certificate is therefore computed on the problem *before*
that elimination: the variables are ``v - mu' = U a + Q b`` with ``U`` an orthonormal
basis of ``range(L)`` and ``Q`` one of the directions the fixed equality rows vary
along outside it (:func:`conditioned_directions`; for a full-rank prior ``[U, Q]``
spans the whole parameter space), every row gets the columns ``[A U, A Q]``, and the
equality rows (via-points) take part like any other row. The two problems have the
same feasible set (the fixed equalities force ``Q b = 0``), and a certificate of the
larger one restricted to its ``a`` columns is one of the QP, so nothing reported is
spurious. Orthonormal coordinates also keep the LP well conditioned whatever the
spread of Sigma''s eigenvalues (feasibility does not depend on the metric). If that
system has no certificate (a fixed equality the mean itself does not meet, e.g. two
exact via-points that contradict each other at one phase), the certificate of the
rows on ``U`` alone is used. Every route works in orthonormal coordinates of the
parameter space, never in whitened ones: the box is ``R`` in the parameters' units
(in whitened coordinates it would be ``R`` standard deviations, and a prior of small
variance would have "certificates" of rows that only the box makes infeasible).

This is the exact counterpart of the elastic (slack) QP often used for the purpose:
the elastic QP says which rows to relax, the certificate says which rows fight each
other, which is what a caller needs to change the request.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import linprog

from promplan.solvers.constrained.problem import ConstraintBlock
from promplan.solvers.constrained.qp import WhitenedQP
from promplan.solvers.constrained.result import Conflict
from promplan.validation import FloatArray

BOX_FACTOR = 100.0
"""Radius of the box of the certificates, in units of ``max(1, max |mu'|)``."""

__all__ = ["conditioned_directions", "conflicts_from_rows", "find_conflicting_rows",
           "find_conflicts", "range_basis"]


def range_basis(factor: FloatArray, rel_tol: float = 1e-9) -> FloatArray:
    """Orthonormal basis (M, r') of ``range(L)``: the directions the mean can move along.

    Singular values of L below ``rel_tol`` times the largest count as zero.
    """
    U, s, _ = np.linalg.svd(factor, full_matrices=False)
    return np.asarray(U[:, s > rel_tol * float(s.max(initial=0.0))])


def conditioned_directions(equality_rows: FloatArray, basis: FloatArray,
                           rel_tol: float = 1e-9) -> FloatArray:
    """Directions of parameter space that exact equalities conditioned away.

    Parameters
    ----------
    equality_rows : (k, M) array
        Rows ``E`` of the equalities with no variance left (``E L ~ 0``).
    basis : (M, r) array
        Orthonormal basis U of ``range(L)`` (:func:`range_basis`).
    rel_tol : float
        Singular values below ``rel_tol`` times the largest count as zero.

    Returns
    -------
    (M, q) array
        Orthonormal basis of ``(I - U U^T) range(E^T)`` (q = 0 without such rows).
    """
    M = basis.shape[0]
    if equality_rows.shape[0] == 0:
        return np.zeros((M, 0))
    P = equality_rows.T - basis @ (basis.T @ equality_rows.T)
    Uq, sq, _ = np.linalg.svd(P, full_matrices=False)
    top = float(sq.max(initial=0.0))
    return np.asarray(Uq[:, sq > rel_tol * top] if top > 0 else np.zeros((M, 0)))


def _one_sided(qp: WhitenedQP, idx: np.ndarray, coordinates: FloatArray | None,
               tolerance: float | FloatArray
               ) -> tuple[FloatArray, FloatArray, np.ndarray, np.ndarray]:
    """Rows ``idx`` as normalised one-sided rows ``G u <= h``.

    Returns G (k, n), h (k,), the row of each one-sided row and its side (+1 upper,
    -1 lower). Every row is relaxed by ``tolerance`` (its units; a scalar or one per
    row of ``qp``) so that round-off is not reported as a conflict; a row that nothing
    can move (zero coefficients) is kept as it stands and is a conflict on its own when
    violated.
    """
    s = np.where(qp.scale[idx] > 0, qp.scale[idx], 1.0)
    # The whitened rows in their own units (0 when fixed), or the caller's coordinates.
    X = qp.C[idx] * s[:, None] if coordinates is None else coordinates[idx]
    lo, hi = qp.lo[idx] * s, qp.hi[idx] * s
    norms = np.sqrt(np.einsum("ij,ij->i", X, X))
    # Rows of round-off size (a millionth of a millionth of the largest: e.g. the
    # distance of two links that a pinned configuration fixes, 1e-17) are zero rows:
    # normalised, they would be random directions with bounds of 1e15 that make the LP
    # fail (QA: self-collision rows hid the via-points from the certificate).
    tiny = norms <= 1e-12 * float(norms.max(initial=0.0))
    X = np.where(tiny[:, None], 0.0, X)
    norms = np.where(tiny, 1.0, norms)
    X = X / norms[:, None]
    relax = np.broadcast_to(np.asarray(tolerance, dtype=float), qp.lo.shape)[idx]
    lo, hi, tol = lo / norms, hi / norms, relax / norms
    up = np.flatnonzero(np.isfinite(hi))
    dn = np.flatnonzero(np.isfinite(lo))
    G = np.vstack([X[up], -X[dn]])
    h = np.concatenate([hi[up] + tol[up], -lo[dn] + tol[dn]])
    rows = np.concatenate([up, dn])
    sides = np.concatenate([np.ones(up.size, int), -np.ones(dn.size, int)])
    return G, h, rows, sides


def _farkas_lp(G: FloatArray, h: FloatArray, radius: float | None) -> FloatArray | None:
    """A certificate ``y >= 0`` for ``G u <= h`` (and ``|u|_inf <= radius``), or None.

    Without a radius: ``min sum y  s.t.  G^T y = 0, h^T y = -1``. With one, Farkas for
    the system with the box, whose rows are not reported: ``min sum y  s.t.
    |G^T y| <= t, h^T y + radius sum t = -1, y, t >= 0`` (a residual of ``G^T y`` costs
    ``radius`` times its size, so that no tolerance of the simplex hides one). HiGHS'
    dual simplex runs without presolve: on these dense, nearly dependent systems its
    presolve was 5x slower (2500 rows) and once called a system with a certificate
    infeasible.
    """
    k, n = G.shape
    options: dict[str, bool | float] = {"presolve": False}
    if radius is None:
        res = linprog(np.ones(k), A_eq=np.vstack([G.T, h[None, :]]),
                      b_eq=np.concatenate([np.zeros(n), [-1.0]]), bounds=(0, None),
                      method="highs-ds", options=options)
    else:
        eye = np.eye(n)
        options |= {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
        res = linprog(np.concatenate([np.ones(k), np.zeros(n)]),
                      A_ub=np.block([[G.T, -eye], [-G.T, -eye]]), b_ub=np.zeros(2 * n),
                      A_eq=np.concatenate([h, np.full(n, radius)])[None, :], b_eq=[-1.0],
                      bounds=(0, None), method="highs-ds", options=options)
    if res.status != 0 or res.x is None:
        return None
    return np.asarray(res.x[:k], dtype=float)


def _irreducible_support(G: FloatArray, h: FloatArray, y: FloatArray, radius: float,
                         max_filter: int = 64) -> tuple[np.ndarray, FloatArray]:
    """Support of a certificate ``y``, made irreducible by a deletion filter.

    The rows with multipliers above 1e-6 of the largest (the simplex leaves round-off
    on others) are kept if they are a certificate of the system with the box of
    ``radius`` (:func:`_farkas_lp`), else all rows with a multiplier. Then each row is
    dropped in turn (smallest multiplier first) when the others still are one. Sets of
    more than ``max_filter`` rows are returned unfiltered.

    Returns
    -------
    support : (s,) int array
        Indices into the rows of G.
    weight : (s,) array
        The multipliers on them.
    """
    S = np.flatnonzero(y > 1e-6 * float(y.max(initial=0.0)))
    w = _farkas_lp(G[S], h[S], radius)
    if w is None:
        S = np.flatnonzero(y > 0)
        w = _farkas_lp(G[S], h[S], radius)
        if w is None:
            return S, y[S]
    if S.size > max_filter:
        return S, w
    for row in S[np.argsort(w)]:
        trial = np.setdiff1d(S, [row])
        wt = _farkas_lp(G[trial], h[trial], radius) if trial.size else None
        if wt is not None:
            S, w = trial, wt
    return S, w


def find_conflicting_rows(qp: WhitenedQP, rows: np.ndarray | None = None,
                          tolerance: float | FloatArray = 1e-7,
                          coordinates: FloatArray | None = None,
                          radius: float = BOX_FACTOR) -> list[tuple[int, str, float]]:
    """Rows of an infeasible QP that conflict, from an irreducible Farkas certificate.

    Parameters
    ----------
    qp : WhitenedQP
        ``lo <= C z <= hi`` (m rows).
    rows : (m,) bool array, optional
        Candidate rows (default: all).
    tolerance : float or (m,) array
        Violation that counts (rows are feasible within it), in the rows' units.
    coordinates : (m, n) array, optional
        The rows in other coordinates, in their own units (the bounds are the QP's,
        ``lo * scale``, ``hi * scale``): :func:`find_conflicts` passes ``A [U, Q]``,
        the rows on an orthonormal basis of ``range(L)`` and of the directions exact
        equalities conditioned away. Default: the whitened rows ``C * scale``.
    radius : float
        Half-width R of the box ``|u|_inf <= R`` in those coordinates (module
        docstring).

    Returns
    -------
    list of (row, side, weight)
        ``side`` is "lower", "upper" or "equal" (row with ``lo == hi``); weight = the
        certificate multiplier of the row's normalised one-sided form. The rows cannot
        hold together (within ``tolerance``) at any point of the box and every proper
        subset can (sets of more than 64 rows are not filtered). Empty when no
        certificate exists (the rows are feasible).
    """
    m = qp.C.shape[0]
    cand = np.ones(m, bool) if rows is None else rows.copy()
    idx = np.flatnonzero(cand)
    G, h, which, sides = _one_sided(qp, idx, coordinates, tolerance)
    if G.shape[0] == 0:
        return []
    # The boxed LP picks the rows (the plain one, 3x faster, picks rows that only an
    # exact certificate needs, e.g. against plans with weights of 1e4 that the QP does
    # not find either); the plain one is the fallback for a set infeasible only far out.
    y = _farkas_lp(G, h, radius)
    if y is None:
        y = _farkas_lp(G, h, None)
    if y is None:
        return []
    support, weight = _irreducible_support(G, h, y, radius)
    eq = qp.lo[idx] == qp.hi[idx]
    out: list[tuple[int, str, float]] = []
    for j, wj in zip(support, weight, strict=True):
        r = int(which[j])
        side = "equal" if eq[r] else ("upper" if sides[j] > 0 else "lower")
        out.append((int(idx[r]), side, float(wj)))
    return out


def conflicts_from_rows(rows: Sequence[tuple[int, str, float]],
                        blocks: Sequence[ConstraintBlock]) -> tuple[Conflict, ...]:
    """Group conflicting rows by (block, side, index) into :class:`Conflict` records.

    ``rows`` index the concatenation of ``blocks`` in order.
    """
    starts = np.cumsum([0] + [b.n_rows for b in blocks])
    groups: dict[tuple[int, str, int], list[tuple[float, float]]] = {}
    for row, side, weight in rows:
        bi = int(np.searchsorted(starts, row, side="right") - 1)
        block = blocks[bi]
        local = row - int(starts[bi])
        key = (bi, side, int(block.item[local]))
        groups.setdefault(key, []).append((float(block.phase[local]), weight))
    out = []
    for (bi, side, item), items in groups.items():
        phases = tuple(sorted({p for p, _ in items}))
        out.append(Conflict(blocks[bi].name, side, item, phases, max(w for _, w in items)))
    out.sort(key=lambda c: -c.weight)
    return tuple(out)


def find_conflicts(qp: WhitenedQP, blocks: Sequence[ConstraintBlock], factor: FloatArray,
                   tolerance: float = 1e-7, candidates: np.ndarray | None = None,
                   scale: float = 1.0) -> tuple[Conflict, ...]:
    """The conflicting constraints of an infeasible QP, via-points included.

    Parameters
    ----------
    qp : WhitenedQP
        The whitened rows of ``blocks`` (:func:`~promplan.solvers.constrained.sqp.
        whiten_blocks`, chance rows tightened), in the same order.
    blocks : sequence of ConstraintBlock
        The rows in parameter space (``A``), one block per constraint.
    factor : (M, r) array
        L with ``L L^T = Sigma'``.
    tolerance : float
        Violation that counts, in the rows' units (the SQP's feasibility tolerance, the
        one its fixed-row check uses). Equalities conditioned away are relaxed only by
        what the conditioned mean misses them by (twice that, at most ``tolerance``):
        the mean meets them to round-off, and relaxing them by ``tolerance`` too would
        let a limit that a via-point exceeds by between one and two tolerances go
        without a certificate (QA: "solver_failed", or the limit reported alone).
    candidates : (m,) bool array, optional
        Rows to look among first (the QP's final working set, which was infeasible
        on its own; fixed rows and equalities are added): a far smaller LP. All rows
        are tried when they have no certificate.
    scale : float
        Size of the parameters (``max |mu'|``): the box has radius
        ``BOX_FACTOR * max(1, scale)``.

    Returns
    -------
    tuple of Conflict
        An irreducible set (at the level of rows) of constraints that cannot hold
        together, the equalities that conditioned their variance away included; empty
        when the rows have no certificate (nearly feasible).
    """
    if not blocks:
        return ()
    A = np.vstack([b.A for b in blocks])
    equal = np.concatenate([b.lower == b.upper for b in blocks])
    fixed = qp.scale == 0
    # Equalities with no variance left (fixed rows of the QP): conditioned away.
    pinned = np.flatnonzero(equal & fixed)
    radius = BOX_FACTOR * max(1.0, float(scale))
    # For fixed rows qp.lo, qp.hi are unscaled: lo - a^T mu' (the mean's residual).
    relax = np.full(qp.lo.shape, float(tolerance))
    relax[pinned] = np.minimum(tolerance, 2.0 * np.abs(qp.lo[pinned]) + 1e-12)
    # The rows on an orthonormal basis of range(L) (+ range(Q), below): the box
    # |u|_inf <= R is in the parameters' units, as R is (in whitened coordinates it was
    # R standard deviations: QA, a prior of std 1e-6 whose plan lies 2e6 standard
    # deviations out, 0.34 in the parameters, had a lone one-sided limit row as its
    # "certificate"); well conditioned whatever the spread of Sigma''s eigenvalues
    # (feasibility does not depend on the metric). A row the QP treats as fixed keeps
    # no range(L) part, as there (the equalities conditioned away among them: H L = 0
    # up to round-off).
    U = range_basis(factor)
    AU = A @ U
    AU[fixed] = 0.0
    # Round-off entries (a millionth of a millionth of the row) are exact zeros.
    roundoff = 1e-12 * np.linalg.norm(A, axis=1)[:, None]
    AU[np.abs(AU) <= roundoff] = 0.0
    coordinates: list[FloatArray | None] = [AU]
    if pinned.size:
        Q = conditioned_directions(A[pinned], U)
        X = np.hstack([AU, A @ Q])
        X[np.abs(X) <= roundoff] = 0.0
        coordinates.insert(0, X)
    subsets: list[np.ndarray | None] = [None]
    if candidates is not None and candidates.shape == fixed.shape:
        first = candidates | fixed
        first[equal] = True
        subsets.insert(0, first)
    for coords in coordinates:
        for subset in subsets:
            rows = find_conflicting_rows(qp, subset, relax, coords, radius)
            if rows:
                return conflicts_from_rows(rows, blocks)
    return ()
