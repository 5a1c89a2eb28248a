"""Which constraints conflict: a sparse Farkas certificate of an infeasible QP.

The rows ``lo <= C z <= hi`` have no solution iff there are multipliers ``y >= 0`` on
the one-sided rows ``G z <= h`` (``G = [C_up; -C_lo]``) with ``G^T y = 0`` and
``h^T y < 0`` (Farkas' lemma). Minimising ``sum y`` subject to ``G^T y = 0``,
``h^T y = -1`` (a linear program, HiGHS through scipy) gives a vertex, hence a
small set of rows that are infeasible together; those rows (grouped by constraint
block, side and DoF/pair) are the reported conflicts. This is the exact counterpart
of the elastic (slack) QP often used for the purpose: the elastic QP says which
rows to relax, the certificate says which rows fight each other, which is what a
caller needs to change the request.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import linprog

from promplan.solvers.constrained.problem import ConstraintBlock
from promplan.solvers.constrained.qp import WhitenedQP
from promplan.solvers.constrained.result import Conflict

__all__ = ["conflicts_from_rows", "find_conflicting_rows"]


def find_conflicting_rows(qp: WhitenedQP, rows: np.ndarray | None = None,
                          tolerance: float = 1e-7) -> list[tuple[int, str, float]]:
    """Rows of an infeasible QP that conflict, from a minimal Farkas certificate.

    Parameters
    ----------
    qp : WhitenedQP
    rows : (m,) bool array, optional
        Candidate rows (default: all).
    tolerance : float
        Violation that counts (rows are feasible within it).

    Returns
    -------
    list of (row, side, weight)
        ``side`` is "lower", "upper" or "equal"; weight = certificate multiplier.
        Empty when no certificate exists (the rows are feasible).
    """
    m, n = qp.C.shape
    cand = np.ones(m, bool) if rows is None else rows.copy()
    # Rows the distribution cannot move (no variance left) and that are violated are a
    # conflict on their own (with whatever conditioned their variance away).
    fixed = cand & (qp.scale == 0)
    bad_hi = fixed & (qp.hi < -tolerance)
    bad_lo = fixed & (qp.lo > tolerance)
    if bad_hi.any() or bad_lo.any():
        eq = qp.lo == qp.hi
        out_fixed = [(int(r), "equal" if eq[r] else "upper", float(-qp.hi[r]))
                     for r in np.flatnonzero(bad_hi)]
        out_fixed += [(int(r), "equal" if eq[r] else "lower", float(qp.lo[r]))
                      for r in np.flatnonzero(bad_lo & ~bad_hi)]
        return out_fixed
    idx = np.flatnonzero(cand)
    C, lo, hi = qp.C[idx], qp.lo[idx], qp.hi[idx]
    # Relax every row by the tolerance so round-off is not reported as a conflict.
    tol = tolerance / np.where(qp.scale[idx] > 0, qp.scale[idx], 1.0)
    up = np.flatnonzero(np.isfinite(hi))
    dn = np.flatnonzero(np.isfinite(lo))
    G = np.vstack([C[up], -C[dn]])
    h = np.concatenate([hi[up] + tol[up], -lo[dn] + tol[dn]])
    k = G.shape[0]
    if k == 0:
        return []
    res = linprog(np.ones(k), A_eq=np.vstack([G.T, h[None, :]]),
                  b_eq=np.concatenate([np.zeros(n), [-1.0]]), bounds=(0, None),
                  method="highs")
    if res.status != 0 or res.x is None:
        return []
    y = res.x
    keep = y > 1e-6 * max(float(y.max()), 1e-300)
    out: list[tuple[int, str, float]] = []
    eq = lo == hi
    for j in np.flatnonzero(keep):
        if j < up.size:
            r = int(up[j])
            side = "equal" if eq[r] else "upper"
        else:
            r = int(dn[j - up.size])
            side = "equal" if eq[r] else "lower"
        out.append((int(idx[r]), side, float(y[j])))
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
