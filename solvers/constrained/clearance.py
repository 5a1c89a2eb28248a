"""Obstacle clearance rows: signed distance >= d_safe, linearised for the SQP.

math.md: ``n^T (p(w_k) + J_p (w - w_k)) >= d_safe`` with p the closest point on the robot,
n the separating normal and J_p its Jacobian with respect to w (chain rule through
the kinematics and ``Phi_t^T``; for a reduced ProMP also through Omega: the design
rows of :meth:`ProMP.design` already include it). Two implementations of the SQP's
:class:`~promplan.solvers.constrained.problem.NonlinearConstraint`:

- :class:`PointClearance`: a point ProMP (its DoFs are coordinates, Frank et al.'s 2D
  setups) among spheres / circles; distances and normals are analytic,
  ``d = |y_t - c| - r``, ``dd/dv = n^T H_t``.
- :class:`RobotClearance` (in :mod:`~promplan.solvers.constrained.robot_clearance`):
  a joint-space ProMP of a robot in a scene, with the collision module's signed
  distances, witness points and distance Jacobians.

Rows are kept at every phase of a grid (``evaluate`` checks every row). For
:class:`PointClearance` choose the grid denser than the steps the plan is executed at
(the basis makes the trajectory smooth); :class:`RobotClearance` also checks its path
between the grid phases and refines the grid where it dips (``check_between``,
:mod:`~promplan.solvers.constrained.refinement`).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.constrained.problem import Linearization, pinned_phases
from promplan.validation import FloatArray, as_array, check_range

__all__ = ["PointClearance", "normals_with_fallback"]


def normals_with_fallback(diff: FloatArray, tangent: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit normals ``diff / |diff|`` and the norms; a zero ``diff`` uses a direction
    orthogonal to the path tangent (so that a path through an obstacle's centre is
    pushed sideways, not left without a gradient).

    Parameters
    ----------
    diff : (..., p) array
        Point minus obstacle centre.
    tangent : (..., p) array
        Path velocity at the same steps (broadcastable to diff).
    """
    dist = np.linalg.norm(diff, axis=-1)
    n = diff / np.maximum(dist, 1e-300)[..., None]
    small = dist < 1e-9
    if small.any():
        p = diff.shape[-1]
        t = np.broadcast_to(tangent, diff.shape)[small]
        e = np.zeros_like(t)
        e[:, -1 if p > 1 else 0] = 1.0
        # Gram-Schmidt of a fixed axis against the tangent.
        tn = t / np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-300)
        alt = e - np.sum(e * tn, axis=-1, keepdims=True) * tn
        bad = np.linalg.norm(alt, axis=-1) < 1e-6
        alt[bad] = np.roll(e[bad], 1, axis=-1)
        n[small] = alt / np.linalg.norm(alt, axis=-1, keepdims=True)
    return n, dist


class PointClearance:
    """Spheres (circles in 2D) that the trajectory point must clear by ``d_safe``.

    Parameters
    ----------
    promp : ProMP
        The point ProMP (conditioned prior); ``dofs`` of it are the coordinates.
    centers : (K, p) array
        Obstacle centres in the coordinates of ``dofs``.
    radii : (K,) array
        Radii (> 0).
    phase : (n,) array
        Phase grid where the clearance is enforced.
    d_safe : float
        Required signed distance (>= 0) [units of the DoFs].
    dofs : sequence of int, optional
        DoFs of the point (default: all, p = d).
    activation : float, optional
        ``linearize`` keeps only rows with distance below ``d_safe + activation``, > 0
        (default: all rows).
    chance : bool
        Tighten by ``kappa |J L|`` under an alpha (linearised variance of the distance).
    """

    name = "clearance"

    def __init__(self, promp: Any, centers: Any, radii: Any, phase: FloatArray,
                 d_safe: float = 0.0, *, dofs: Any = None, activation: float | None = None,
                 chance: bool = True) -> None:
        d = promp.n_dofs
        sel = np.arange(d) if dofs is None else np.asarray(dofs, dtype=int)
        if sel.ndim != 1 or sel.size == 0 or sel.min() < 0 or sel.max() >= d:
            raise InvalidInputError("clearance.dofs", f"DoF indices in [0, {d - 1}]",
                                    repr(dofs))
        p = sel.size
        c = as_array("clearance.centers", np.atleast_2d(centers), (None, p))
        r = as_array("clearance.radii", np.atleast_1d(radii), (c.shape[0],))
        if np.any(r <= 0):
            raise InvalidInputError("clearance.radii", "positive radii", repr(r))
        self.d_safe = check_range("clearance.d_safe", d_safe, low=0.0)
        self.activation = None if activation is None else check_range(
            "clearance.activation", activation, low=0.0, low_open=True)
        self.chance = bool(chance)
        self.centers, self.radii, self.phase = c, r, np.asarray(phase, dtype=float)
        # Per obstacle: the side a path through it is pushed to is the opposite of the
        # default (with_sides; chosen by the SQP when the path is inside).
        self.flipped = np.zeros(r.size, bool)
        n = self.phase.shape[0]
        H = promp.design(self.phase, 0).reshape(n, d, -1)[:, sel]  # (n, p, M)
        self._H = H
        self._c = promp.mean_trajectory(self.phase, 0)[:, sel] - H @ promp.mean
        Hd = promp.design(self.phase, 1).reshape(n, d, -1)[:, sel]
        self._Hd = Hd
        self._cd = promp.mean_trajectory(self.phase, 1)[:, sel] - Hd @ promp.mean

    def points(self, v: FloatArray) -> FloatArray:
        """The point trajectory (n, p) for parameters v."""
        return np.asarray(self._H @ v + self._c)

    def _rows(self, v: FloatArray) -> Linearization:
        return self._geometry(v)[0]

    def _geometry(self, v: FloatArray) -> tuple[Linearization, FloatArray, FloatArray]:
        """Rows at v, the normals (n, K, p) and the curvature factor (n, K) of each row:
        ``1 / |y - c|`` (the Hessian of the distance in y is ``(I - n n^T) / |y - c|``),
        0 for rows inside an obstacle (their normal is held fixed: linear rows)."""
        y = self.points(v)  # (n, p)
        vel = self._Hd @ v + self._cd
        diff = y[:, None, :] - self.centers[None, :, :]  # (n, K, p)
        normal, dist = normals_with_fallback(diff, vel[:, None, :])
        sd = dist - self.radii[None, :]  # (n, K)
        inside = sd < 0
        for k in np.flatnonzero(inside.any(axis=0)):
            # A path through an obstacle: the steps inside get one separating normal, the
            # offset of the deepest step across the path (perpendicular to the tangent), so
            # that their half-spaces agree instead of pushing the entering steps back and
            # the leaving steps forward.
            deep = int(np.argmin(sd[:, k]))
            t = vel[deep] / max(float(np.linalg.norm(vel[deep])), 1e-300)
            across = diff[deep, k] - (diff[deep, k] @ t) * t
            n_k, _ = normals_with_fallback(across[None, :], vel[deep][None, :])
            if self.flipped[k]:
                n_k = -n_k
            normal[inside[:, k], k] = n_k[0]
            sd[inside[:, k], k] = diff[inside[:, k], k] @ n_k[0] - self.radii[k]
        values = sd.ravel()  # row t*K + k
        jac = np.einsum("nkp,npm->nkm", normal, self._H).reshape(values.size, -1)
        K = self.radii.size
        curv = np.where(inside | (dist < 1e-9), 0.0, 1.0 / np.maximum(dist, 1e-300))
        return (Linearization(values, jac, np.full(values.size, self.d_safe),
                              np.repeat(self.phase, K), np.tile(np.arange(K), self.phase.size)),
                normal, curv)

    def linearize_tightened(self, v: FloatArray, factor: FloatArray,
                            kappa: float) -> Linearization:
        """Rows of the chance-tightened constraint ``d(v) - kappa sigma(v) >= d_safe``
        linearised at v, ``sigma(v) = |n(v)^T H_t T|`` (T = ``factor``, the
        linearised standard deviation of the distance), with its gradient:

            d sigma / d v = H_t^T (I - n n^T) / |y - c| H_t T T^T H_t^T n / sigma

        (the distance's Hessian in y is ``(I - n n^T) / |y - c|``). Leaving it out
        (sigma frozen at the iterate) makes the SQP stop at a point that is not the
        optimum of the tightened problem (QA: 23.83 against IPOPT's 23.73 on
        ``frank_2d(1)``, alpha 0.1). The rows whose *tightened* value is below
        ``d_safe + activation`` (the tightening can exceed the activation band).
        """
        lin, normal, curv = self._geometry(v)
        HT = self._H @ factor  # (n, p, s)
        b = np.einsum("nkp,nps->nks", normal, HT)  # rows' J T
        sigma = np.sqrt(np.einsum("nks,nks->nk", b, b))
        w = np.einsum("nps,nks->nkp", HT, b) / np.maximum(sigma, 1e-300)[..., None]
        pw = (w - np.einsum("nkp,nkp->nk", w, normal)[..., None] * normal) * curv[..., None]
        dsig = np.einsum("nkp,npm->nkm", pw, self._H).reshape(lin.values.size, -1)
        out = lin._replace(values=lin.values - kappa * sigma.ravel(),
                           jacobian=lin.jacobian - kappa * dsig)
        return self._active(out, out.values)  # (the band on the tightened value)

    def _active(self, lin: Linearization, values: FloatArray) -> Linearization:
        """The rows with ``values`` below ``d_safe + activation``."""
        if self.activation is None:
            return lin
        keep = values <= self.d_safe + self.activation
        return Linearization(lin.values[keep], lin.jacobian[keep], lin.lower[keep],
                             lin.phase[keep], lin.item[keep])

    def evaluate(self, v: FloatArray) -> Linearization:
        """All rows at v: signed distances (n K,), Jacobians (n K, M), bounds, labels."""
        return self._rows(v)

    def signed_distances(self, v: FloatArray) -> FloatArray:
        """The true signed distances ``|y_t - c_k| - r_k`` (n K,), rows as
        :meth:`evaluate` (whose rows inside an obstacle measure along one shared
        normal instead): the restoration merit's measure
        (:func:`~promplan.solvers.constrained.sqp.violation_sum_squares`)."""
        diff = self.points(v)[:, None, :] - self.centers[None, :, :]
        return np.asarray((np.linalg.norm(diff, axis=-1) - self.radii[None, :]).ravel())

    def inside_obstacles(self, v: FloatArray) -> np.ndarray:
        """Indices of the obstacles the point path at v passes through (some grid phase
        inside the sphere): those whose side the linearisation has to choose."""
        diff = self.points(v)[:, None, :] - self.centers[None, :, :]
        return np.flatnonzero((np.linalg.norm(diff, axis=-1) < self.radii[None, :]).any(axis=0))

    def with_sides(self, flip: np.ndarray) -> PointClearance:
        """A copy pushing a path through obstacle k to the other side where ``flip[k]``
        (the across-the-path normal of the steps inside, negated)."""
        out = copy.copy(self)
        out.flipped = self.flipped ^ np.asarray(flip, bool)
        return out

    def pinned_rows(self, factor: FloatArray) -> np.ndarray:
        """Rows of :meth:`evaluate` (n K,) at phases whose point ``L`` cannot move."""
        return np.repeat(pinned_phases(self._H, factor), self.radii.size)

    def linearize(self, v: FloatArray) -> Linearization:
        """Rows at v, restricted to distances below ``d_safe + activation``."""
        lin = self._rows(v)
        return self._active(lin, lin.values)
