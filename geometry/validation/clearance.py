"""Exact minimum clearance of every link-obstacle pair over a simulated motion, cheaply.

Calling ``mj_geomDistance`` for every pair at every step costs K x P calls (56 000 for a
2 s motion at 1 kHz with 28 pairs, about 35 ms from Python). Only each pair's minimum
over time (and when it happened) is reported, so a branch and bound gives the same
answer with a few calls per pair:

1. every geom is enclosed in a *swept sphere*, a segment plus a radius (a capsule or a
   cylinder: its axis and radius; a sphere: its centre and radius; anything else: its
   centre and bounding radius ``geom_rbound``; a box: its longest axis, its bounding
   sphere and the separation along its three axes); an infinite plane stays a plane;
2. vectorised over steps and pairs (numpy; in blocks of :data:`CHUNK_ELEMENTS` for
   groups of pairs of :data:`BOUND_ELEMENTS` bounds, so memory stays bounded however
   long the motion and however many obstacles), the signed distance of the enclosing
   shapes is a lower bound ``LB[k, p]`` of the true signed distance (distances of
   supersets are smaller; a translation separating the supersets separates the shapes,
   so penetration depths are bounded too);
3. per pair, steps are visited by increasing bound and evaluated exactly with
   ``mj_geomDistance`` (the recorded geom pose written into ``d.geom_xpos`` /
   ``d.geom_xmat``, no kinematics) until the bound comes within ``RESOLUTION`` of the
   best value found: the remaining steps cannot be closer by more than that. The
   result is the minimum of the per-step distances to within ``RESOLUTION`` plus twice
   MuJoCo's ``ccd_tolerance`` (the accuracy of its convex distances, which the bound
   may exceed by that much), found with a handful of calls per pair.

The swept-sphere bound needs segment-segment distances, computed vectorised by the
closest-point algorithm for two segments (clamped line parameters; Ericson, Real-Time
Collision Detection, section 5.1.9).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, NamedTuple

import mujoco
import numpy as np
import numpy.typing as npt

from promplan.deadline import Deadline, check_deadline
from promplan.validation import FloatArray

__all__ = ["BOUND_ELEMENTS", "CHUNK_ELEMENTS", "RESOLUTION", "PairMinima",
           "compute_pair_minima", "lower_bounds", "segment_distance", "static_poses"]

IntArray = npt.NDArray[np.int64]

RESOLUTION = 1e-6
"""[m] Steps whose bound is within this of the best distance found are not evaluated."""

CHUNK_ELEMENTS = 1 << 15
"""(step, pair) elements per vectorised block of :func:`lower_bounds` (its temporaries:
a few dozen arrays of this many elements, or three times it, about 20 MB at most)."""

BOUND_ELEMENTS = 1 << 20
"""(step, pair) bounds held at once by :func:`compute_pair_minima` (8 MB)."""

_EPS = 1e-12  # relative parallelism test
_POINT = 1e-300  # squared length below which a segment is a point
# A segment shorter than this fraction of the problem's scale is a point (its squared
# length relative to a + e + |p1 - p2|^2): a segment of 1e-69 m beside one of 1 m would
# otherwise pass for a segment and wreck the parallelism test.
_REL_POINT = 1e-24


def segment_distance(p1: FloatArray, q1: FloatArray, p2: FloatArray, q2: FloatArray
                     ) -> FloatArray:
    """Distance between segments ``[p1, q1]`` and ``[p2, q2]``, broadcast over leading axes.

    Parameters
    ----------
    p1, q1, p2, q2 : (..., 3) [m]
        Segment end points (a segment may be a point).

    Returns
    -------
    (...,) [m]
    """
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = np.einsum("...k,...k->...", d1, d1)
    e = np.einsum("...k,...k->...", d2, d2)
    f = np.einsum("...k,...k->...", d2, r)
    c = np.einsum("...k,...k->...", d1, r)
    b = np.einsum("...k,...k->...", d1, d2)
    scale2 = a + e + np.einsum("...k,...k->...", r, r)
    a_point = (a <= _POINT) | (a <= _REL_POINT * scale2)
    e_point = (e <= _POINT) | (e <= _REL_POINT * scale2)
    safe_a = np.where(a_point, 1.0, a)
    safe_e = np.where(e_point, 1.0, e)
    denom = a * e - b * b
    general = denom > _EPS * np.maximum(a * e, _EPS)
    s = np.where(general, np.clip((b * f - c * e) / np.where(general, denom, 1.0), 0.0, 1.0),
                 0.0)
    t = (b * s + f) / safe_e
    s = np.where(t < 0.0, np.clip(-c / safe_a, 0.0, 1.0),
                 np.where(t > 1.0, np.clip((b - c) / safe_a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # Degenerate segments (points).
    s = np.where(a_point, 0.0, np.where(e_point, np.clip(-c / safe_a, 0.0, 1.0), s))
    t = np.where(a_point, np.where(e_point, 0.0, np.clip(f / safe_e, 0.0, 1.0)),
                 np.where(e_point, 0.0, t))
    gap = p1 + d1 * s[..., None] - p2 - d2 * t[..., None]
    out: FloatArray = np.sqrt(np.einsum("...k,...k->...", gap, gap))
    return out


def _swept_sphere(m: Any, geoms: IntArray) -> tuple[IntArray, FloatArray, FloatArray]:
    """(local axis 0/1/2, half length, radius) of a swept sphere enclosing each geom.

    Capsule / cylinder: their z axis and radius. Sphere: a point. Box: the longest axis,
    radius the norm of the two other half extents. Anything else: centre + ``rbound``.
    """
    kind = m.geom_type[geoms]
    size = m.geom_size[geoms]
    axial = (kind == mujoco.mjtGeom.mjGEOM_CAPSULE) | (kind == mujoco.mjtGeom.mjGEOM_CYLINDER)
    sphere = kind == mujoco.mjtGeom.mjGEOM_SPHERE
    box = kind == mujoco.mjtGeom.mjGEOM_BOX
    longest = np.argmax(size, axis=1)
    axis = np.where(box, longest, 2).astype(np.int64)
    box_half = size[np.arange(len(geoms)), longest]
    box_radius = np.sqrt(np.maximum((size**2).sum(axis=1) - box_half**2, 0.0))
    half: FloatArray = np.select([axial, box], [size[:, 1], box_half], 0.0)
    radius: FloatArray = np.select([axial | sphere, box], [size[:, 0], box_radius],
                                   m.geom_rbound[geoms])
    return axis, half, radius


def _segments(xpos: FloatArray, xmat: FloatArray, axis: IntArray, half: FloatArray
              ) -> tuple[FloatArray, FloatArray]:
    """End points of each geom's swept-sphere segment (world), broadcast over steps."""
    rows = xmat.reshape(*xmat.shape[:-1], 3, 3)  # row-major rotation: columns = local axes
    direction = np.take_along_axis(rows, np.broadcast_to(axis[:, None, None],
                                                         (*rows.shape[:-1], 1)), axis=-1)
    offset = direction[..., 0] * half[..., None]
    return xpos - offset, xpos + offset


def _box_slab_bound(p: FloatArray, q: FloatArray, centre: FloatArray, xmat: FloatArray,
                    half: FloatArray) -> FloatArray:
    """Largest signed separation of segments ``[p, q]`` (K, B, 3) from boxes along their axes.

    For convex sets, the signed distance is at least the signed separation of their
    projections on any unit axis (a penetration is undone by moving that far along it),
    so the maximum over the three box axes is a lower bound, exact for a segment end
    facing a face.
    """
    R = xmat.reshape(-1, 3, 3)  # row-major: columns are the box axes in world
    local_p = np.einsum("bij,kbi->kbj", R, p - centre)
    local_q = np.einsum("bij,kbi->kbj", R, q - centre)
    low = np.minimum(local_p, local_q)
    high = np.maximum(local_p, local_q)
    separation = np.maximum(low - half, -half - high)
    out: FloatArray = separation.max(axis=-1)
    return out


def _local_index(geoms: IntArray, ids: IntArray) -> IntArray:
    """Position of each geom id of ``ids`` in the sorted ``geoms``."""
    index: IntArray = np.searchsorted(geoms, ids)
    if np.any(index >= len(geoms)) or np.any(geoms[np.minimum(index, len(geoms) - 1)] != ids):
        raise ValueError("every moving geom of the pairs must be among the recorded geoms")
    return index


def static_poses(m: Any) -> tuple[FloatArray, FloatArray]:
    """World poses ``(ngeom, 3)``, ``(ngeom, 9)`` of all geoms at ``qpos0`` (static ones hold)."""
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    return d.geom_xpos.copy(), d.geom_xmat.copy()


def lower_bounds(m: Any, pairs: IntArray, geoms: IntArray, xpos: FloatArray,
                 xmat: FloatArray, static_xpos: FloatArray, static_xmat: FloatArray,
                 *, chunk: int = CHUNK_ELEMENTS) -> FloatArray:
    """``LB[k, p]`` <= signed distance of pair p at step k (see the module docstring).

    Parameters
    ----------
    m : mujoco.MjModel
    pairs : (P, 2) int
        (moving geom, static geom) ids.
    geoms : (G,) int
        Sorted ids of the moving geoms whose poses were recorded.
    xpos : (K, G, 3), xmat : (K, G, 9)
        Their recorded world poses per step.
    static_xpos : (ngeom, 3), static_xmat : (ngeom, 9)
        World poses of the static geoms (:func:`static_poses`).
    chunk : int
        Steps are processed in blocks of ``max(1, chunk // P)``, so the temporaries
        (a few dozen ``(block, P)`` and ``(block, P, 3)`` arrays) stay bounded by
        ``chunk`` elements each, whatever ``K``; only the (K, P) result grows with both.

    Returns
    -------
    (K, P) [m]
    """
    K, P = xpos.shape[0], len(pairs)
    out: FloatArray = np.empty((K, P))
    if P == 0 or K == 0:
        return out
    b = pairs[:, 1]
    # Only the moving geoms these pairs use: (U,) recorded columns, pair -> column.
    columns, pair_column = np.unique(_local_index(geoms, pairs[:, 0]), return_inverse=True)
    axis_a, half_a, radius_u = _swept_sphere(m, geoms[columns])
    radius_a = radius_u[pair_column]
    axis_b, half_b, radius_b = _swept_sphere(m, b)
    pb, qb = _segments(static_xpos[b], static_xmat[b], axis_b, half_b)  # (P, 3)
    box = np.flatnonzero(m.geom_type[b] == mujoco.mjtGeom.mjGEOM_BOX)
    plane = np.flatnonzero(m.geom_type[b] == mujoco.mjtGeom.mjGEOM_PLANE)
    centre, box_xmat, box_half = static_xpos[b[box]], static_xmat[b[box]], m.geom_size[b[box]]
    box_rbound = m.geom_rbound[b[box]]
    normal = static_xmat[b[plane]][:, [2, 5, 8]]
    origin = static_xpos[b[plane]]
    block = max(1, int(chunk) // P)
    for k0 in range(0, K, block):
        rows = slice(k0, min(K, k0 + block))
        ends_p, ends_q = _segments(xpos[rows][:, columns], xmat[rows][:, columns], axis_a,
                                   half_a)  # (B, U, 3)
        pa, qa = ends_p[:, pair_column], ends_q[:, pair_column]  # (B, P, 3)
        bound = segment_distance(pa, qa, pb[None], qb[None]) - radius_a - radius_b
        if len(box):  # also: separation along the box axes, and the bounding sphere
            pa_box, qa_box = pa[:, box], qa[:, box]
            slab = _box_slab_bound(pa_box, qa_box, centre, box_xmat, box_half)
            sphere = segment_distance(pa_box, qa_box, centre[None], centre[None]) - box_rbound
            bound[:, box] = np.maximum(bound[:, box],
                                       np.maximum(slab, sphere) - radius_a[box])
        if len(plane):
            height_p = np.einsum("kpi,pi->kp", pa[:, plane] - origin, normal)
            height_q = np.einsum("kpi,pi->kp", qa[:, plane] - origin, normal)
            bound[:, plane] = np.minimum(height_p, height_q) - radius_a[plane]
        out[rows] = bound
    return out


def _by_increasing_bound(lb: FloatArray, limit: float, batch: int = 64) -> Iterator[int]:
    """Steps by increasing bound (ties by step), only those below ``limit``, lazily: the
    search usually stops after a few, so the order is handed out in small batches."""
    order = np.argsort(lb, kind="stable")
    n_open = int(np.searchsorted(lb[order], limit))
    for start in range(0, n_open, batch):
        yield from order[start:min(start + batch, n_open)].tolist()


class PairMinima(NamedTuple):
    """Per pair: the smallest signed distance over the steps and where it happened.

    Attributes
    ----------
    distance : (P,) [m]
        Capped at ``cap`` (a pair never closer than the cap reports the cap).
    step : (P,) int
        Step of the minimum (of the smallest bound for capped pairs).
    evaluations : int
        ``mj_geomDistance`` calls made.
    """

    distance: FloatArray
    step: IntArray
    evaluations: int


def compute_pair_minima(m: Any, pairs: IntArray, geoms: IntArray, xpos: FloatArray,
                        xmat: FloatArray, cap: float,
                        deadline: Deadline | None = None, *,
                        chunk: int = CHUNK_ELEMENTS,
                        bound_elements: int = BOUND_ELEMENTS) -> PairMinima:
    """Per-pair minimum of ``mj_geomDistance`` over recorded steps (branch and bound).

    Parameters
    ----------
    m : mujoco.MjModel
    pairs : (P, 2) int
        (moving geom, static geom) ids; the second geom must not move.
    geoms : (G,) int
        Sorted ids of the moving geoms whose poses were recorded.
    xpos : (K, G, 3), xmat : (K, G, 9)
        Their world poses recorded per step.
    cap : float [m]
        ``distmax``: distances are exact below it.
    deadline : Deadline, optional
        Checked before every pair (stage ``"clearance pair p of P"``).
    chunk : int
        Element budget of the temporaries of :func:`lower_bounds`.
    bound_elements : int
        Pairs are bounded and searched in groups of ``max(1, bound_elements // K)``, so
        the bounds held at once, ``(K, group)``, stay near ``8 * bound_elements`` bytes
        (8 MB by default) however long the motion and however many pairs.
    """
    P = len(pairs)
    K = xpos.shape[0]
    distance = np.full(P, float(cap))
    step = np.zeros(P, dtype=np.int64)
    if P == 0 or K == 0:
        return PairMinima(distance, step, 0)
    static_xpos, static_xmat = static_poses(m)
    d = mujoco.MjData(m)
    d.geom_xpos[:] = static_xpos
    d.geom_xmat[:] = static_xmat
    geom_xpos, geom_xmat = d.geom_xpos, d.geom_xmat
    local = _local_index(geoms, pairs[:, 0]).tolist()
    evaluations = 0
    group = max(1, int(bound_elements) // K)
    for p0 in range(0, P, group):
        bound = lower_bounds(m, pairs[p0:p0 + group], geoms, xpos, xmat, static_xpos,
                             static_xmat, chunk=chunk)
        for j, (ga, gb) in enumerate(pairs[p0:p0 + group].tolist()):
            p = p0 + j
            check_deadline(deadline, f"clearance pair {p + 1} of {P}")
            lb = bound[:, j]
            step[p] = int(np.argmin(lb))
            best = float(cap)
            i = local[p]
            for k in _by_increasing_bound(lb, best - RESOLUTION):
                if lb[k] >= best - RESOLUTION:
                    break
                geom_xpos[ga] = xpos[k, i]
                geom_xmat[ga] = xmat[k, i]
                value = mujoco.mj_geomDistance(m, d, ga, gb, cap, None)
                evaluations += 1
                if value < best:
                    best = value
                    step[p] = k
            distance[p] = best
    return PairMinima(distance, step, evaluations)
