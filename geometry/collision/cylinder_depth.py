"""Signed distance of a cylinder and a convex shape from support functions (exact in
penetration, where coal 3.0.3's GJK/EPA is not).

coal 3.0.3's EPA on a pair with a cylinder sometimes fails (``FallBack``: the distance
``-DBL_MAX`` = -1.8e308 and NaN witnesses) or silently overstates the depth (a push
along the cylinder's axis: 0.34 m reported for a 0.007 m overlap); measured on the coal
backend: a cylinder against a torus mesh 15 of 1500 poses failed and 15 of 216 crossing
poses were off; against a box 3 of 80, a cylinder 8 of 77, a capsule 2 of 80, a convex
mesh 1 of 80. Its GJK distance when apart is exact. The backends therefore compute the
penetration depth of every pair with a cylinder here.

For convex ``A`` (the cylinder) and ``B`` the overlap along a unit direction ``u`` is
``h(u) = S_A(u) + S_B(-u)`` (the support function of the Minkowski difference
``A - B``: how far ``A`` reaches past ``B`` along ``u``); the signed distance is
``d = -min_u h(u)`` (math.md: the penetration depth is the shortest translation that
separates them; apart, ``-min_u h`` is their distance). Every direction's ``h(u)`` is
the depth of a real way out, so any ``u`` found gives a depth never shallower than
the true one, and the minimum is exact when the search finds the minimiser.

Shapes: the cylinder (centre ``c``, unit axis ``a``, radius ``r``, half length ``l``,
``S(u) = u.c + l |u.a| + r |u - (u.a) a|``) against

- a polytope ``B`` with vertices ``v_i`` (a triangle, a box, a convex mesh's hull), a
  segment (a capsule's axis) or a point (a sphere's centre), inflated by a ball of
  radius ``R`` (capsule, sphere; ``R`` adds to ``h``):
  :func:`cylinder_polytope_distance` (:func:`cylinder_triangle_distance` for one
  triangle). ``h`` is smooth but on the great circles ``u.a = 0`` and ``u.e_k = 0``
  (polytope edges ``e_k``) and at ``+-a``, so its minimum is one of the closed-form
  stationary points (the axis, the face normals, ``a x e_k``, the rim points facing the
  origin, the side stationary points on ``u.a = 0``) or a 1-D minimum on one of the
  great circles ``u.e_k = 0`` (sampled, then refined on nested grids); it equals a
  brute-force minimisation to 1e-14 m.
- another cylinder: :func:`cylinder_cylinder_distance`: the closed-form points
  (``+-a_1``, ``+-a_2``, ``+-a_1 x a_2``), the 1-D minima on the circles ``u.a_1 = 0``
  and ``u.a_2 = 0``, and the smooth 2-D minima (no closed form: a Fibonacci sphere,
  each sampled basin within the sampling error of the best refined on nested 2-D grids).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from promplan.validation import FloatArray

__all__ = [
    "cylinder_cylinder_distance",
    "cylinder_polytope_distance",
    "cylinder_polytope_distances",
    "cylinder_triangle_distance",
    "polytope_features",
]

Overlap = Callable[[FloatArray], FloatArray]
"""``h(U)``: the overlap [m] along unit directions ``U (..., 3)``, shape ``(...)``."""

Contact = tuple[float, FloatArray, FloatArray, FloatArray]
"""``(distance [m], p_cylinder (3,), p_other (3,), normal (3,))``: ``p_other =
p_cylinder + distance * (-normal)``, the normal from the other shape to the cylinder."""

_CIRCLE_SAMPLES = 256
"""Samples per great circle of the 1-D searches."""

_REFINE_LEVELS = 8
"""Levels of the grid refining a sampled minimum on a circle: each samples its bracket
at :data:`_REFINE_SAMPLES` points and keeps one spacing either side of the best (16
times narrower), so 7 levels take the bracket 2 pi / 512 to 2e-11 rad; the minimum is
smooth there (the kinks are candidates of their own), so ``h`` is then exact to
round-off."""

_REFINE_SAMPLES = 33
"""Samples per level of that grid (odd: the bracket's centre is one)."""

_TIE = 1e-12
"""Relative tolerance [-] below which two support values tie (a face or edge)."""

_SPHERE_SAMPLES = 1024
"""Fibonacci-sphere samples of the 2-D search (cylinder against cylinder)."""

_SPHERE_STARTS = 12
"""Most sampled basins refined by the 2-D search."""

_GRID_2D = 11
"""Samples per side of the 2-D refining grid (odd; each level 5 times narrower)."""

_LEVELS_2D = 15
"""Levels of the 2-D refining grid: 0.22 rad to 7e-12 rad."""

_FLAT = 1e-9
"""Tolerance [-] on ``|u.a|`` or ``|u x a|`` below which a cylinder's support set along
``u`` is its side segment or its cap (witnesses of the cylinder-cylinder distance)."""


def _unit_rows(X: FloatArray) -> FloatArray:
    """The rows of ``X (M, 3)`` of norm above 1e-12, normalised (the others dropped)."""
    norm = np.linalg.norm(X, axis=-1)
    keep = norm > 1e-12
    out: FloatArray = X[keep] / norm[keep, None]
    return out


def _cylinder_support(U: FloatArray, centre: FloatArray, axis: FloatArray, radius: float,
                      half_length: float) -> FloatArray:
    """The cylinder's support value ``S(u)`` [m] for unit ``U (..., 3)``."""
    ua = U @ axis
    radial = np.linalg.norm(U - ua[..., None] * axis, axis=-1)
    out: FloatArray = U @ centre + half_length * np.abs(ua) + radius * radial
    return out


def _overlap(U: FloatArray, centre: FloatArray, axis: FloatArray, radius: float,
             half_length: float, vertices: FloatArray) -> FloatArray:
    """``h(u)`` [m] of cylinders against polytopes, one per entry of a batch: for unit
    ``U (M, ..., 3)``, centres and axes ``(M, 3)`` and ``vertices (M, n, 3)``, the
    cylinder's support value along ``u`` minus the polytope's lowest vertex, ``(M, ...)``."""
    M = U.shape[0]
    Uf = U.reshape(M, -1, 3)
    ua = np.einsum("mkj,mj->mk", Uf, axis)
    radial = np.linalg.norm(Uf - ua[..., None] * axis[:, None], axis=-1)
    low = np.matmul(Uf, vertices.transpose(0, 2, 1)).min(axis=-1)
    out: FloatArray = (np.einsum("mkj,mj->mk", Uf, centre) + half_length * np.abs(ua)
                       + radius * radial - low)
    return out.reshape(U.shape[:-1])


def _unit_or(X: FloatArray, fallback: FloatArray) -> FloatArray:
    """The rows of ``X (M, k, 3)`` normalised, those of norm below 1e-12 replaced by
    ``fallback (M, 3)`` (a direction that is a candidate anyway)."""
    norm = np.linalg.norm(X, axis=-1, keepdims=True)
    out: FloatArray = np.where(norm > 1e-12, X / np.maximum(norm, 1e-300),
                               fallback[:, None])
    return out


def _stationary_directions(centre: FloatArray, a: FloatArray, radius: float,
                           half_length: float, vertices: FloatArray, edges: FloatArray,
                           normals: FloatArray) -> FloatArray:
    """The closed-form candidate minimisers (M, C, 3) of ``h`` (unit; module text; a
    batch: ``centre, a (M, 3)``, ``vertices (M, n, 3)``, ``edges (M, E, 3)``,
    ``normals (M, F, 3)``): the points where two of its kink sets cross (``+-a``,
    ``+-`` the face ``normals``, ``+-a x e_k``), the stationary points inside a smooth
    region (for vertex ``v_i`` and cap ``s = +-1``, ``w = c + s l a - v_i``:
    ``+-(w +- r w_perp / |w_perp|)``, the rim points whose radius is along ``w``'s part
    normal to the axis) and those on ``u.a = 0`` (``+-(c - v_i)_perp``)."""
    A = a[:, None]
    rows = [A, -A, normals, np.cross(A, edges)]
    pick = np.eye(3)[np.argmin(np.abs(a), axis=1)]
    radial_any = _unit_or(np.cross(a, pick)[:, None], a)[:, 0]
    for s in (1.0, -1.0):
        w = centre[:, None] + s * half_length * A - vertices  # (M, n, 3)
        w_perp = w - np.einsum("mnj,mj->mn", w, a)[..., None] * A
        e = _unit_or(w_perp, radial_any)
        rows += [w + radius * e, w - radius * e]
    side = centre[:, None] - vertices
    rows.append(side - np.einsum("mnj,mj->mn", side, a)[..., None] * A)
    U = np.concatenate(rows, axis=1)
    return _unit_or(np.concatenate([U, -U], axis=1), a)


def _refine_on_circles(overlap: Overlap, b1: FloatArray, b2: FloatArray,
                       theta: FloatArray, step: float) -> tuple[FloatArray, FloatArray]:
    """Refine minima of ``overlap`` (taking ``(k, S, 3)`` directions, row ``i`` on
    circle ``i``) on the circles ``cos t b1 + sin t b2`` (``b1, b2 (k, 3)``) from
    ``theta (k,)`` on nested grids of half width ``step``: each one's ``(value (k,),
    direction (k, 3))``."""
    grid = np.linspace(-1.0, 1.0, _REFINE_SAMPLES)
    centre_t, half_width = theta, step
    values = np.empty(len(theta))
    for _ in range(_REFINE_LEVELS):
        t = centre_t[:, None] + half_width * grid  # (brackets, samples)
        u = np.cos(t)[..., None] * b1[:, None] + np.sin(t)[..., None] * b2[:, None]
        grid_values = overlap(u)
        best = np.argmin(grid_values, axis=1)
        rows = np.arange(len(best))
        centre_t, values = t[rows, best], grid_values[rows, best]
        half_width = half_width * 2.0 / (_REFINE_SAMPLES - 1)
    directions: FloatArray = np.cos(centre_t)[:, None] * b1 + np.sin(centre_t)[:, None] * b2
    return values, directions


def _circle_minimum(overlap: Overlap, circles: FloatArray, lipschitz: float, bound: float
                    ) -> tuple[float, FloatArray] | None:
    """The smallest ``h`` [m] and its direction (3,) on the great circles ``u . e = 0``
    for the rows ``e`` of ``circles (k, 3)`` (sampled, each sampled local minimum within
    the sampling error ``lipschitz * step`` of ``bound`` refined on a grid of
    :data:`_REFINE_LEVELS` levels), None if none is below ``bound``.

    ``lipschitz`` [m] bounds ``|grad h|`` (the largest ``|x|`` of the Minkowski
    difference): a sample is within ``lipschitz * step / 2`` of its basin's minimum."""
    E = _unit_rows(circles)
    if len(E) == 0:
        return None
    B1 = _unit_rows(np.cross(E, np.eye(3)[np.argmin(np.abs(E), axis=1)]))
    B2 = np.cross(E, B1)
    step = 2.0 * np.pi / _CIRCLE_SAMPLES
    theta = np.arange(_CIRCLE_SAMPLES) * step
    U = (np.cos(theta)[None, :, None] * B1[:, None] + np.sin(theta)[None, :, None]
         * B2[:, None])
    sampled = overlap(U)  # (k, S)
    ceiling = min(bound, float(sampled.min())) + lipschitz * step
    local = ((sampled <= np.roll(sampled, 1, axis=1))
             & (sampled <= np.roll(sampled, -1, axis=1)) & (sampled < ceiling))
    k, j = np.nonzero(local)
    if len(k) == 0:
        return None
    values, directions = _refine_on_circles(overlap, B1[k], B2[k], theta[j], step)
    i = int(np.argmin(values))
    return float(values[i]), directions[i]


def _circle_minima(centre: FloatArray, a: FloatArray, radius: float, half_length: float,
                   vertices: FloatArray, edges: FloatArray, lipschitz: FloatArray,
                   bound: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:func:`_circle_minimum` of a batch of cylinders against polytopes (arguments as
    :func:`_stationary_directions`; ``lipschitz, bound (M,)`` [m]) on the circles
    ``u . e_k = 0``: per entry ``(value (M,), direction (M, 3))`` (``inf`` where none
    is below ``bound``)."""
    M = len(centre)
    best = np.full(M, np.inf)
    best_u = np.zeros((M, 3))
    if edges.shape[1] == 0:
        return best, best_u
    E = _unit_or(edges, a)
    pick = np.eye(3)[np.argmin(np.abs(E), axis=-1)]
    B1 = _unit_or(np.cross(E, pick), a)
    B2 = np.cross(E, B1)
    step = 2.0 * np.pi / _CIRCLE_SAMPLES
    theta = np.arange(_CIRCLE_SAMPLES) * step
    U = (np.cos(theta)[:, None] * B1[:, :, None] + np.sin(theta)[:, None] * B2[:, :, None])
    sampled = _overlap(U, centre, a, radius, half_length, vertices)  # (M, k, S)
    ceiling = np.minimum(bound, sampled.min(axis=(1, 2))) + lipschitz * step
    local = ((sampled <= np.roll(sampled, 1, axis=2))
             & (sampled <= np.roll(sampled, -1, axis=2)) & (sampled < ceiling[:, None, None]))
    m, k, j = np.nonzero(local)
    if len(m) == 0:
        return best, best_u

    def overlap(X: FloatArray) -> FloatArray:
        return _overlap(X, centre[m], a[m], radius, half_length, vertices[m])

    values, directions = _refine_on_circles(overlap, B1[m, k], B2[m, k], theta[j], step)
    order = np.lexsort((values, m))
    first = order[np.flatnonzero(np.diff(m[order], prepend=-1))]
    best[m[first]] = values[first]
    best_u[m[first]] = directions[first]
    return best, best_u


def _fibonacci(n: int) -> FloatArray:
    """``n`` nearly uniform unit directions (n, 3) (a Fibonacci sphere)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    rho = np.sqrt(1.0 - z ** 2)
    out: FloatArray = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])
    return out


_SPHERE = _fibonacci(_SPHERE_SAMPLES)
_SPHERE_SPACING = float(np.sqrt(4.0 * np.pi / _SPHERE_SAMPLES))
"""About the largest angle [rad] from a direction to its nearest sample (bound)."""
_NEIGHBOURS = np.argsort(-(_SPHERE @ _SPHERE.T), axis=1)[:, 1:9]
"""The 8 nearest samples of each sample (a sampled local minimum is below all 8)."""


def _sphere_minimum(overlap: Overlap, lipschitz: float, bound: float
                    ) -> tuple[float, FloatArray] | None:
    """The smallest ``h`` [m] and its direction (3,) of a 2-D search: the Fibonacci
    sphere's sampled local minima (below their 8 nearest samples) within ``lipschitz``
    times the sampling spacing of the best (the :data:`_SPHERE_STARTS` lowest), each
    refined on nested grids in its tangent plane; None if none is below ``bound``."""
    sampled = overlap(_SPHERE)
    ceiling = min(bound, float(sampled.min())) + lipschitz * _SPHERE_SPACING
    local = np.all(sampled[:, None] <= sampled[_NEIGHBOURS], axis=1) & (sampled < ceiling)
    candidates = np.flatnonzero(local)
    starts = candidates[np.argsort(sampled[candidates])][:_SPHERE_STARTS]
    if len(starts) == 0:
        return None
    U0 = _SPHERE[starts]  # (k, 3)
    T1 = _unit_rows(np.cross(U0, np.eye(3)[np.argmin(np.abs(U0), axis=1)]))
    T2 = np.cross(U0, T1)
    g = np.linspace(-1.0, 1.0, _GRID_2D)
    gx, gy = (x.ravel() for x in np.meshgrid(g, g))
    xy = np.zeros((len(starts), 2))
    half_width = 2.0 * _SPHERE_SPACING
    values = sampled[starts]
    for _ in range(_LEVELS_2D):
        X = xy[:, 0, None] + half_width * gx  # (k, G)
        Y = xy[:, 1, None] + half_width * gy
        V = U0[:, None] + X[..., None] * T1[:, None] + Y[..., None] * T2[:, None]
        V /= np.linalg.norm(V, axis=-1, keepdims=True)
        grid_values = overlap(V)
        best = np.argmin(grid_values, axis=1)
        rows = np.arange(len(best))
        xy = np.column_stack([X[rows, best], Y[rows, best]])
        values = grid_values[rows, best]
        half_width *= 2.0 / (_GRID_2D - 1)
    i = int(np.argmin(values))
    u = U0[i] + xy[i, 0] * T1[i] + xy[i, 1] * T2[i]
    return float(values[i]), u / np.linalg.norm(u)


def polytope_features(vertices: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The convex hull of ``vertices (M, 3)`` [m] as ``(hull vertices (V, 3), edge
    directions (E, 3), face normals (F, 3))``: the kinks of its support function (one
    edge direction per set of parallel edges between faces of different normals, one
    normal per facet plane, unit)."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(np.asarray(vertices, dtype=float))
    normals = hull.equations[:, :3]
    adjacent: dict[tuple[int, int], list[int]] = {}
    for f, simplex in enumerate(hull.simplices):
        for p, q in ((0, 1), (1, 2), (2, 0)):
            key = (int(min(simplex[p], simplex[q])), int(max(simplex[p], simplex[q])))
            adjacent.setdefault(key, []).append(f)
    P = hull.points
    edges = [P[q] - P[p] for (p, q), faces in adjacent.items()
             if len(faces) != 2 or float(normals[faces[0]] @ normals[faces[1]]) < 1 - 1e-12]
    return (np.array(P[hull.vertices], dtype=float), _distinct(np.array(edges)),
            _distinct(normals, signed=True))


def _distinct(X: FloatArray, *, signed: bool = False) -> FloatArray:
    """The distinct unit directions of the rows of ``X (M, 3)`` (up to sign unless
    ``signed``; within 1e-12)."""
    U = _unit_rows(X.reshape(-1, 3))
    if not signed:
        flip = np.sign(U[np.arange(len(U)), np.argmax(np.abs(U), axis=1)])
        U = U * flip[:, None]
    kept: list[FloatArray] = []
    for u in U:
        if all(float(u @ k) < 1.0 - 1e-12 for k in kept):
            kept.append(u)
    return np.array(kept).reshape(-1, 3)


def cylinder_polytope_distance(centre: FloatArray, axis: FloatArray, radius: float,
                               half_length: float, vertices: FloatArray,
                               edges: FloatArray, normals: FloatArray,
                               inflation: float = 0.0,
                               hint: FloatArray | None = None) -> Contact:
    """Signed distance of a cylinder and a convex polytope inflated by a ball (exact;
    module text).

    Parameters
    ----------
    centre : (3,) [m]
        The cylinder's centre.
    axis : (3,)
        Its axis direction (normalised here).
    radius, half_length : float [m]
        Its radius and HALF length along the axis.
    vertices : (M, 3) [m]
        The polytope's vertices, in the same frame (a point, a segment's ends, a
        triangle, a box's corners, a hull).
    edges : (E, 3)
        Its edge directions (any length; parallel edges may be given once).
    normals : (F, 3)
        Its face normals (either sign; none for a point or a segment).
    inflation : float [m]
        The ball's radius ``R`` (a sphere's, a capsule's; 0 for a polytope).
    hint : (3,) or None
        A direction tried as well (e.g. the direction another solver found, from the
        cylinder towards the other shape).

    Returns
    -------
    distance : float [m]
        ``-min_u h(u)``: minus the penetration depth when they overlap, their distance
        when apart.
    p_cylinder, p_other : (3,) [m]
        Witness points: the cylinder's deepest point (on its support set along the
        minimiser ``u*``) and ``p_cylinder + distance * u*``, on the other shape.
    normal : (3,)
        ``-u*``, from the other shape to the cylinder (moving the cylinder along it
        increases the distance).
    """
    d, p_cyl, p_other, normal = cylinder_polytope_distances(
        np.asarray(centre, dtype=float)[None], np.asarray(axis, dtype=float)[None], radius,
        half_length, np.asarray(vertices, dtype=float).reshape(1, -1, 3),
        np.asarray(edges, dtype=float).reshape(1, -1, 3),
        np.asarray(normals, dtype=float).reshape(1, -1, 3), inflation,
        None if hint is None else np.asarray(hint, dtype=float)[None])
    return float(d[0]), p_cyl[0], p_other[0], normal[0]


def cylinder_polytope_distances(centre: FloatArray, axis: FloatArray, radius: float,
                                half_length: float, vertices: FloatArray,
                                edges: FloatArray, normals: FloatArray,
                                inflation: float = 0.0, hints: FloatArray | None = None
                                ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`cylinder_polytope_distance` of a batch of ``M`` placements (one numpy pass:
    the cost of one call is mostly Python's).

    Parameters
    ----------
    centre, axis : (M, 3)
        Each cylinder's centre [m] and axis (normalised here).
    radius, half_length : float [m]
        The cylinders' radius and half length (the same shape for the batch).
    vertices : (M, n, 3) [m], edges : (M, E, 3), normals : (M, F, 3)
        Each entry's polytope (the same counts for the batch).
    inflation : float [m]
        The ball's radius.
    hints : (M, 3) or None
        A direction tried as well per entry (NaN rows: none).

    Returns
    -------
    distance : (M,) [m], p_cylinder, p_other, normal : (M, 3)
        As :func:`cylinder_polytope_distance`, per entry.
    """
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    c = np.asarray(centre, dtype=float)
    V = np.asarray(vertices, dtype=float)
    E = np.asarray(edges, dtype=float)
    U = _stationary_directions(c, a, radius, half_length, V, E,
                               np.asarray(normals, dtype=float))
    if hints is not None:
        H = np.where(np.isfinite(hints), hints, 0.0)[:, None]
        U = np.concatenate([U, _unit_or(H, a)], axis=1)
    values = _overlap(U, c, a, radius, half_length, V)  # (M, C)
    best = np.argmin(values, axis=1)
    rows = np.arange(len(c))
    value, u = values[rows, best], U[rows, best]
    lipschitz = np.max(np.linalg.norm(c[:, None] - V, axis=-1), axis=1) + half_length + radius
    on_circle, u_circle = _circle_minima(c, a, radius, half_length, V, E, lipschitz, value)
    better = on_circle < value
    value = np.where(better, on_circle, value)
    u = np.where(better[:, None], u_circle, u)
    core = -value  # the distances to the polytopes themselves
    p_cyl = np.empty_like(c)
    p_core = np.empty_like(c)
    for m in range(len(c)):
        p_cyl[m], p_core[m] = _witnesses(c[m], a[m], radius, half_length, V[m], u[m],
                                         float(core[m]))
    return core - inflation, p_cyl, p_core - inflation * u, -u


def cylinder_triangle_distance(centre: FloatArray, axis: FloatArray, radius: float,
                               half_length: float, triangle: FloatArray) -> Contact:
    """Signed distance of a cylinder and a triangle (exact; module text):
    :func:`cylinder_polytope_distance` with the triangle as the polytope.

    Parameters
    ----------
    centre, axis, radius, half_length
        The cylinder, as for :func:`cylinder_polytope_distance`.
    triangle : (3, 3) [m]
        The triangle's vertices (rows), in the same frame.

    Returns
    -------
    distance, p_cylinder, p_triangle, normal
        As :func:`cylinder_polytope_distance` (the normal from the triangle to the
        cylinder; ``p_triangle = p_cylinder - distance * normal``).
    """
    T = np.asarray(triangle, dtype=float)
    edges = np.roll(T, -1, axis=0) - T
    return cylinder_polytope_distance(centre, axis, radius, half_length, T, edges,
                                      np.cross(edges[0], edges[1])[None])


def _witnesses(c: FloatArray, a: FloatArray, radius: float, half_length: float,
               T: FloatArray, u: FloatArray, distance: float) -> tuple[FloatArray, FloatArray]:
    """Witness points ``(p_cylinder, p_cylinder + distance u)`` of
    :func:`cylinder_polytope_distance` at its minimiser ``u`` (cylinder -> polytope
    ``T (M, 3)``): a point of the cylinder's support set along ``u`` (a point, the side
    segment when ``u`` is normal to the axis, the cap when along it) whose shift by
    ``distance u`` is in the polytope's support set along ``-u`` (a vertex, an edge, a
    face): the unique such pair for a point, a vertex-on-face or an edge crossing the
    side; for a face against a face (or an edge along the axis) the polytope's tied
    vertices' mean, clamped onto the cylinder's face."""
    ua = float(u @ a)
    radial = u - ua * a
    radial_norm = float(np.linalg.norm(radial))
    cap = c + half_length * (1.0 if ua >= 0.0 else -1.0) * a
    side = c + radius * radial / radial_norm if radial_norm > _TIE else c
    heights = T @ u
    scale = _TIE * (1.0 + float(np.max(np.abs(T))) + float(np.max(np.abs(c))))
    tied = np.flatnonzero(heights <= heights.min() + scale)
    if abs(ua) > _TIE and radial_norm > _TIE:  # the cylinder's support is a point
        p_cyl = cap + (side - c)
    elif len(tied) == 1:  # a polytope vertex
        p_cyl = T[tied[0]] - distance * u
    else:
        edge = T[tied[-1]] - T[tied[0]]
        along = float(edge @ a)
        parallel = float(edge @ edge) - along ** 2
        if abs(ua) <= _TIE and len(tied) == 2 and parallel > _TIE * float(edge @ edge):
            # an edge crossing the side segment: the side line's point nearest the edge's
            w0 = side - T[tied[0]]
            s = (along * float(edge @ w0) - float(edge @ edge) * float(a @ w0)) / parallel
            p_cyl = side + float(np.clip(s, -half_length, half_length)) * a
        else:  # face against face: the tied vertices' mean, clamped onto the face
            p_cyl = T[tied].mean(axis=0) - distance * u
            if abs(ua) <= _TIE:  # the side segment
                p_cyl = side + float(np.clip((p_cyl - side) @ a, -half_length,
                                             half_length)) * a
            else:  # the cap
                offset = p_cyl - cap
                offset = offset - float(offset @ a) * a
                norm = float(np.linalg.norm(offset))
                p_cyl = cap + (offset if norm <= radius else radius / norm * offset)
    return p_cyl, p_cyl + distance * u


def cylinder_cylinder_distance(centre_1: FloatArray, axis_1: FloatArray, radius_1: float,
                               half_length_1: float, centre_2: FloatArray,
                               axis_2: FloatArray, radius_2: float, half_length_2: float,
                               hint: FloatArray | None = None) -> Contact:
    """Signed distance of two cylinders (module text; a depth never shallower than the
    true one, equal to it to 1e-9 m on the tests' brute force).

    Parameters
    ----------
    centre_1, axis_1, radius_1, half_length_1
        The first cylinder (as :func:`cylinder_polytope_distance`'s) [m].
    centre_2, axis_2, radius_2, half_length_2
        The second [m].
    hint : (3,) or None
        A direction tried as well (from the first towards the second).

    Returns
    -------
    distance, p_1, p_2, normal
        As :func:`cylinder_polytope_distance` with the second cylinder as the other
        shape (the normal from the second to the first).
    """
    a1 = np.asarray(axis_1, dtype=float)
    a1 = a1 / np.linalg.norm(a1)
    a2 = np.asarray(axis_2, dtype=float)
    a2 = a2 / np.linalg.norm(a2)
    c1 = np.asarray(centre_1, dtype=float)
    c2 = np.asarray(centre_2, dtype=float)

    def overlap(U: FloatArray) -> FloatArray:
        out: FloatArray = (_cylinder_support(U, c1, a1, radius_1, half_length_1)
                           + _cylinder_support(-U, c2, a2, radius_2, half_length_2))
        return out

    d = c1 - c2
    rows = [a1, a2, np.cross(a1, a2), d, d - (d @ a1) * a1, d - (d @ a2) * a2]
    if hint is not None and np.all(np.isfinite(hint)):
        rows.append(np.asarray(hint, dtype=float))
    U = _unit_rows(np.array(rows))
    U = np.concatenate([U, -U])
    values = overlap(U)
    best = int(np.argmin(values))
    value, u = float(values[best]), U[best]
    lipschitz = (float(np.linalg.norm(d)) + half_length_1 + radius_1 + half_length_2
                 + radius_2)
    for found in (_circle_minimum(overlap, np.array([a1, a2]), lipschitz, value),
                  _sphere_minimum(overlap, lipschitz, value)):
        if found is not None and found[0] < value:
            value, u = found
    set_1 = _support_set(c1, a1, radius_1, half_length_1, u)
    set_2 = _support_set(c2, a2, radius_2, half_length_2, -u)
    p1 = _common_point(set_1, (set_2[0] + value * u, *set_2[1:]))
    return -value, p1, p1 - value * u, -u


_SupportSet = tuple[FloatArray, FloatArray, float, str]
"""A cylinder's support set along a direction: ``(centre (3,), axis (3,), extent, kind)``
with kind ``"point"``, ``"segment"`` (centre +- extent axis) or ``"disk"`` (radius
``extent`` normal to the axis)."""


def _support_set(c: FloatArray, a: FloatArray, radius: float, half_length: float,
                 u: FloatArray) -> _SupportSet:
    """The support set of the cylinder along unit ``u`` (tolerance :data:`_FLAT`)."""
    ua = float(u @ a)
    radial = u - ua * a
    radial_norm = float(np.linalg.norm(radial))
    cap = c + half_length * (1.0 if ua >= 0.0 else -1.0) * a
    if radial_norm <= _FLAT:
        return cap, a, radius, "disk"
    rim = radius * radial / radial_norm
    if abs(ua) <= _FLAT:
        return c + rim, a, half_length, "segment"
    return cap + rim, a, 0.0, "point"


def _project(x: FloatArray, support: _SupportSet) -> FloatArray:
    """The point of a support set nearest ``x (3,)`` [m]."""
    centre, axis, extent, kind = support
    if kind == "point":
        return centre
    along = float((x - centre) @ axis)
    if kind == "segment":
        out: FloatArray = centre + float(np.clip(along, -extent, extent)) * axis
        return out
    offset = x - centre - along * axis
    norm = float(np.linalg.norm(offset))
    return centre + (offset if norm <= extent else extent / norm * offset)


def _common_point(first: _SupportSet, second: _SupportSet) -> FloatArray:
    """A point of ``first`` at (or, if they do not meet, nearest) ``second``: the
    support sets of the two cylinders at the minimiser, the second shifted onto the
    first's plane (alternating projections from the mean of their centres)."""
    if first[3] == "point":
        return first[0]
    if second[3] == "point":
        return _project(second[0], first)
    x: FloatArray = 0.5 * (first[0] + second[0])
    for _ in range(64):
        x = _project(_project(x, second), first)
    return x
