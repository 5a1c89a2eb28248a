"""Per-demonstration sufficient statistics for the reduction EM (computed once).

For ``Phi_t^T = I_d kron g_t^T`` (math.md, notation) every quantity the EM needs
from a trajectory ``Y^j`` (n_j, d) is a function of three small matrices:

    K_j = sum_t g_t g_t^T   (N_f, N_f)   the basis Gram of the demo's phase grid,
    C_j = sum_t y_t g_t^T   (d, N_f)     = Y_j^T g_j,
    Q_j = sum_t y_t y_t^T   (d, d)       = Y_j^T Y_j,

so that ``G_j = sum_t Phi_t Sigma_y^{-1} Phi_t^T = Sigma_y^{-1} kron K_j`` and
``sum_t Phi_t Sigma_y^{-1} y_t = vec(Sigma_y^{-1} C_j)`` (DoF-major). Demos that
share a phase grid share ``K``; they form a *group*, and per-iteration work is done
once per group plus a few small operations per demo, independent of N_t.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.promp.floors import dof_scales, weighted_mean_square
from promplan.validation import FloatArray, as_array, check_magnitude, describe

__all__ = [
    "DemoStats",
    "compute_demo_stats",
    "data_scale",
    "data_scales",
    "ridge_weights",
    "validate_weights",
]


class DemoStats(NamedTuple):
    """Sufficient statistics of N_d demonstrations (see the module docstring).

    Attributes
    ----------
    n_dofs, n_basis : int
        d and N_f.
    weights : (N_d,) array
        Trajectory weights d_j >= 0 (sum > 0).
    lengths : (N_d,) int array
        Steps n_j of every demo.
    C : (N_d, d, N_f) array
        ``Y_j^T g_j``.
    Q : (N_d, d, d) array
        ``Y_j^T Y_j``.
    grams : (n_groups, N_f, N_f) array
        ``K`` of every distinct phase grid.
    groups : tuple of (n_g,) int arrays
        Demo indices of every group (same order as ``grams``).
    ref : (d, N_f) array, optional
        A reference weight matrix W_ref (the least-squares fit of all demos pooled).
    C_ref, Q_ref : (N_d, d, N_f), (N_d, d, d) arrays, optional
        ``E_j^T g_j`` and ``E_j^T E_j`` of the residuals ``E_j = Y_j - g_j W_ref^T``,
        computed from the data: the E-step evaluates the likelihood's quadratic forms
        around W_ref from them, which avoids the cancellation of the uncentred ``Q_j``
        against the model's mean (``tr(Sigma_y^-1 Q_j)`` is ~1e11 per demo for unit-size
        motion with Sigma_y ~ 5e-9, so its round-off alone moved L by ~1e-4, 3e-9 of L,
        and made EM steps look like decreases).
    """

    n_dofs: int
    n_basis: int
    weights: FloatArray
    lengths: np.ndarray
    C: FloatArray
    Q: FloatArray
    grams: FloatArray
    groups: tuple[np.ndarray, ...]
    ref: FloatArray | None = None
    C_ref: FloatArray | None = None
    Q_ref: FloatArray | None = None

    @property
    def weighted_C(self) -> FloatArray:
        """``d_j C_j``, shape (N_d, d, N_f)."""
        return self.weights[:, None, None] * self.C

    @property
    def weighted_Q(self) -> FloatArray:
        """``sum_j d_j Q_j``, shape (d, d)."""
        return np.tensordot(self.weights, self.Q, axes=1)

    @property
    def group_weights(self) -> FloatArray:
        """``D_g = sum_{j in g} d_j`` per group, shape (n_groups,)."""
        return np.array([self.weights[m].sum() for m in self.groups])

    @property
    def n_demos(self) -> int:
        """Number of demonstrations N_d."""
        return int(self.weights.shape[0])


def data_scale(stats: DemoStats) -> float:
    """The data's weighted mean square averaged over DoFs [units^2] (a summary; the
    floors use the per-DoF :func:`data_scales`).

    ``s = sum_j d_j tr(Q_j) / (d sum_j d_j n_j)``; 1.0 when it is zero (all-zero
    demos: the only absolute guard, so that the floors still give a positive-definite
    model). Scaling the data by c scales s by c^2; scaling the weights leaves it
    (:func:`promplan.solvers.promp.floors.weighted_mean_square`).
    """
    return weighted_mean_square(stats.weights, stats.Q, stats.lengths)


def data_scales(stats: DemoStats) -> FloatArray:
    """The per-DoF scales of every floor, DoF a's weighted mean square [units_a^2], (d,).

    ``s_a = sum_j d_j (Q_j)_aa / sum_j d_j n_j``; a zero or round-off DoF (scale below
    1e-20 of the largest) gets the mean of the others, all-zero data 1.0
    (:func:`promplan.solvers.promp.floors.dof_scales`; the reduced models have no
    offset, so a DoF's mean is part of its signal). Scaling DoF a by k scales s_a by
    k^2 and leaves the other entries (within that range).
    """
    return dof_scales(stats.weights, stats.Q, stats.lengths)


def validate_weights(weights: Any, n_demos: int) -> FloatArray:
    """Check per-trajectory weights: shape (N_d,), finite, >= 0, positive sum."""
    if weights is None:
        return np.ones(n_demos)
    w = as_array("weights", weights, (n_demos,), copy=True)
    if np.any(w < 0.0):
        raise InvalidInputError("weights", "non-negative values d_j >= 0", f"min {w.min():.6g}")
    if not np.sum(w) > 0.0:
        raise InvalidInputError("weights", "at least one positive weight (sum d_j > 0)",
                                "all weights zero")
    return w


def compute_demo_stats(
    demos: Sequence[Any],
    basis: GaussianBasis,
    *,
    weights: Any = None,
    phases: Sequence[Any] | None = None,
) -> DemoStats:
    """Validate demonstrations and compute their sufficient statistics once.

    Parameters
    ----------
    demos : sequence of (n_j, d) arrays
        Trajectories, possibly of different lengths n_j >= 1, same d.
    basis : GaussianBasis
        The N_f basis functions (per DoF).
    weights : (N_d,) array_like, optional
        Trajectory weights d_j >= 0 with a positive sum (default: all 1).
    phases : sequence of (n_j,) arrays in [0, 1], optional
        Phase of every step (default ``linspace(0, 1, n_j)``).

    Returns
    -------
    DemoStats
        Cost O(sum_j n_j N_f (N_f + d)), done once per fit.
    """
    if isinstance(demos, np.ndarray) and demos.ndim == 3:
        demos = list(demos)
    if not isinstance(demos, Sequence) or isinstance(demos, (str, bytes)) or len(demos) == 0:
        raise InvalidInputError("demos", "a non-empty sequence of (n_j, d) arrays",
                                describe(demos))
    sizes: dict[str, int] = {}
    ys = [as_array(f"demos[{j}]", y, (None, "d"), sizes=sizes) for j, y in enumerate(demos)]
    for j, y in enumerate(ys):
        if y.shape[0] < 1 or y.shape[1] < 1:
            raise InvalidInputError(f"demos[{j}]", "shape (n_j >= 1, d >= 1)", f"shape {y.shape}")
        check_magnitude(f"demos[{j}]", y)
    n_d = len(ys)
    if phases is not None:
        if len(phases) != n_d:
            raise InvalidInputError("phases", f"a sequence of {n_d} phase arrays",
                                    f"length {len(phases)}")
        xs = [as_array(f"phases[{j}]", p, (ys[j].shape[0],)) for j, p in enumerate(phases)]
        for j, x in enumerate(xs):
            if x.size and (x.min() < 0.0 or x.max() > 1.0):
                raise InvalidInputError(f"phases[{j}]", "values in [0, 1]",
                                        f"range [{x.min():.6g}, {x.max():.6g}]")
    else:
        xs = [np.linspace(0.0, 1.0, y.shape[0]) for y in ys]
    w = validate_weights(weights, n_d)
    d, nf = ys[0].shape[1], basis.n_basis
    keys: dict[bytes, int] = {}
    cache: dict[bytes, FloatArray] = {}
    grams: list[FloatArray] = []
    members: list[list[int]] = []
    C = np.empty((n_d, d, nf))
    Q = np.empty((n_d, d, d))
    for j, (y, x) in enumerate(zip(ys, xs, strict=True)):
        key = x.tobytes()
        if key not in keys:
            g_new = basis(x, check=False)
            keys[key] = len(grams)
            cache[key] = g_new
            grams.append(g_new.T @ g_new)
            members.append([])
        g = cache[key]
        members[keys[key]].append(j)
        C[j] = y.T @ g
        Q[j] = y.T @ y
    # the pooled least-squares weights: the reference the likelihood is centred at
    k_tot = sum(len(m) * k for m, k in zip(members, grams, strict=True))
    ref = np.linalg.lstsq(k_tot, C.sum(axis=0).T, rcond=None)[0].T      # (d, N_f)
    c_ref = np.empty_like(C)
    q_ref = np.empty_like(Q)
    for j, (y, x) in enumerate(zip(ys, xs, strict=True)):
        g = cache[x.tobytes()]
        e = y - g @ ref.T
        c_ref[j] = e.T @ g
        q_ref[j] = e.T @ e
    return DemoStats(
        n_dofs=d, n_basis=nf, weights=w,
        lengths=np.array([y.shape[0] for y in ys]),
        C=C, Q=Q, grams=np.array(grams),
        groups=tuple(np.array(m, dtype=int) for m in members),
        ref=ref, C_ref=c_ref, Q_ref=q_ref,
    )


def ridge_weights(stats: DemoStats, ridge: float) -> FloatArray:
    """Per-demo ridge weights ``W_j = C_j (K_j + ridge I)^{-1}`` (math.md, ProMP fit).

    Returns
    -------
    W : (N_d, d, N_f) array
        ``W[j].reshape(-1)`` is the DoF-major weight vector w_j.
    """
    out = np.empty_like(stats.C)
    eye = np.eye(stats.n_basis)
    for k, members in zip(stats.grams, stats.groups, strict=True):
        rhs = stats.C[members].reshape(-1, stats.n_basis)  # rows: (j, dof)
        sol = np.linalg.solve(k + ridge * eye, rhs.T).T
        out[members] = sol.reshape(members.size, stats.n_dofs, stats.n_basis)
    return out
