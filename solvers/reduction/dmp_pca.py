"""Parameter-space reduction of DMPs by PCA (seed A.1 to A.3, math.md "DMPs").

The forcing term is ``f_t = Phi_t^T Omega v`` (+ an optional offset) with
``Phi_t^T = I_d kron a_t^T`` and ``a_t`` the DMP's forcing features
(:meth:`promplan.solvers.dmp.DMP.forcing_features`, phase scaling folded in).

1. Per step, the least-norm weights explaining f_t:
   ``w_t = (Phi_t^T)^+ f_t = vec(f_t a_t^T) / |a_t|^2`` (d N_f); steps whose
   ``|a_t|^2`` is below ``1e-12`` of the largest (no basis support) are skipped.
   First, a DoF whose targets are all within 10 times their round-off level ``r_a``
   (:meth:`~promplan.solvers.dmp.DMP.forcing_roundoff`, ~ 16 eps max|y_a| (tau/h)^2: the
   finite differences of a constant DoF on a float grid leave ~1e-13 of its value)
   has no forcing: its targets are set to zero.
2. ``W = [w_1 .. w_Nt]`` (d N_f x N_t); its numerical rank is
   ``#{s_i > rank_tol * s_1}`` (singular values s_i; default
   ``rank_tol = max(d N_f, N_t) * eps``, numpy's ``matrix_rank`` rule). So a constant
   DoF at 100 next to 1e-3-sized DoFs does not raise the rank, and an all-constant
   demo has rank 0 (any M_f raises :class:`LatentSizeError`). A smooth forcing term has
   rank(W) far below d N_f.
3. ``Omega`` = the M_f leading left singular vectors of W (uncentred, the model has
   no offset), or with ``center=True`` of ``W - w_bar 1^T`` with the offset
   ``w_bar = mean_t w_t`` so that ``f_t = Phi_t^T (w_bar + Omega v)`` (math.md).
   Asking for M_f > rank(W) raises :class:`LatentSizeError` (the extra directions
   would be arbitrary round-off, not a subspace of the data): a documented error,
   not a warning.
4. ``v = (Omega^T G Omega)^{-1} Omega^T (sum_t Phi_t f_t - G w_bar)``,
   ``G = sum_t Phi_t Phi_t^T = I_d kron (A^T A)``: the Omega-restricted least squares.

The result, a :class:`ReducedDMP`, rolls out like a DMP (its weights are
``Omega v + w_bar``) and exposes the latent v for policy search (:meth:`ReducedDMP.with_latent`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.dmp import DMP, DMPRollout
from promplan.solvers.linalg import cholesky
from promplan.solvers.reduction.em import linalg_errors
from promplan.solvers.reduction.errors import LatentSizeError
from promplan.validation import FloatArray, as_array, check_int, check_range, freeze

__all__ = ["DMPPCAResult", "ReducedDMP", "fit_dmp_pca", "per_step_weights"]

#: Steps with |a_t|^2 below this fraction of the largest are left out of W.
FEATURE_CUTOFF = 1e-12
#: Forcing within this factor of its round-off level (DMP.forcing_roundoff) is round-off.
ROUNDOFF_FACTOR = 10.0


@dataclass(frozen=True, eq=False)
class ReducedDMP:
    """A DMP whose forcing weights are ``w = Omega v + offset``.

    Parameters
    ----------
    base : DMP
        Gains, basis, start and goal; its weights are replaced by ``Omega v + offset``.
    projection : (d N_f, M_f) array
        Omega.
    latent : (M_f,) array
        v.
    offset : (d N_f,) array, optional
        w_bar (None = 0).
    """

    base: DMP
    projection: FloatArray
    latent: FloatArray
    offset: FloatArray | None = None

    def __post_init__(self) -> None:
        nw = self.base.n_weights
        proj = as_array("projection", self.projection, (nw, None), copy=True)
        v = as_array("latent", self.latent, (proj.shape[1],), copy=True)
        off = None if self.offset is None else as_array("offset", self.offset, (nw,), copy=True)
        freeze(proj, v, *(() if off is None else (off,)))
        object.__setattr__(self, "projection", proj)
        object.__setattr__(self, "latent", v)
        object.__setattr__(self, "offset", off)
        object.__setattr__(self, "base", self.base.with_weights(self.weights_from_latent(v)))

    @property
    def n_latent(self) -> int:
        """M_f."""
        return int(self.projection.shape[1])

    @property
    def dmp(self) -> DMP:
        """The plain DMP with weights ``Omega v + offset``."""
        return self.base

    def weights_from_latent(self, latent: Any) -> FloatArray:
        """``Omega v + offset`` for a latent (M_f,) or a batch (n, M_f) of latents."""
        v = np.asarray(latent, dtype=float)
        v = as_array("latent", v, (self.n_latent,) if v.ndim == 1 else (None, self.n_latent))
        w = v @ self.projection.T
        return w if self.offset is None else w + self.offset

    def with_latent(self, latent: Any) -> ReducedDMP:
        """The same reduced DMP with another latent v (M_f,)."""
        return ReducedDMP(self.base, self.projection, latent, self.offset)

    def rollout(self, **kwargs: Any) -> DMPRollout:
        """:meth:`DMP.rollout` of :attr:`dmp` (same keyword arguments)."""
        return self.base.rollout(**kwargs)


class DMPPCAResult(NamedTuple):
    """Result of :func:`fit_dmp_pca`.

    Attributes
    ----------
    reduced : ReducedDMP
        The reduced DMP with the least-squares latent of the demonstration.
    rank : int
        Numerical rank of W.
    singular_values : (min(d N_f, N_t'),) array
        Singular values of W (or of the centred W), descending.
    explained_variance : (min(d N_f, N_t'),) array
        ``s_i^2 / sum s^2`` (share of W's energy along each principal direction).
    residual_rms : float
        RMS of ``f_t - Phi_t^T w`` over the demonstration [forcing units].
    """

    reduced: ReducedDMP
    rank: int
    singular_values: FloatArray
    explained_variance: FloatArray
    residual_rms: float


def per_step_weights(features: FloatArray, forcing: FloatArray) -> FloatArray:
    """Least-norm weights of every step, ``w_t = vec(f_t a_t^T) / |a_t|^2`` (seed A.3).

    Parameters
    ----------
    features : (N_t, N_f) array
        a_t (steps with negligible |a_t| should be removed by the caller).
    forcing : (N_t, d) array
        f_t.

    Returns
    -------
    W : (d N_f, N_t) array
        Column t is w_t (DoF-major).
    """
    norm2 = np.sum(features * features, axis=1)
    w = forcing[:, :, None] * (features / norm2[:, None])[:, None, :]  # (N_t, d, N_f)
    return w.reshape(features.shape[0], -1).T


def fit_dmp_pca(dmp: DMP, t: Any, y: Any, n_latent: int, *, center: bool = False,
                rank_tol: float | None = None) -> DMPPCAResult:
    """Reduce a DMP's forcing weights to M_f latent dimensions (module docstring).

    Parameters
    ----------
    dmp : DMP
        Gains, basis and reference start/goal (e.g. ``DMP.fit(y, t)``).
    t : (N_t,) array [s] or float dt [s]
        Sample times of the demonstration.
    y : (N_t, d) array
        Demonstrated positions.
    n_latent : int
        M_f, 1 <= M_f <= rank(W).
    center : bool
        Centre W and keep the offset w_bar (module docstring, step 3).
    rank_tol : float, optional
        Relative singular-value threshold of the rank (default: numpy's rule).

    Returns
    -------
    DMPPCAResult

    Raises
    ------
    InvalidInputError
        Bad demonstration (via :meth:`DMP.compute_forcing_term`) or options.
    LatentSizeError
        ``n_latent`` larger than rank(W) (the message gives the rank).
    """
    if not isinstance(dmp, DMP):
        raise InvalidInputError("dmp", "a promplan.solvers.dmp.DMP", type(dmp).__name__)
    m = check_int("n_latent", n_latent, low=1)
    phase, forcing = dmp.compute_forcing_term(t, y)
    tol = (max(dmp.n_weights, forcing.shape[0]) * np.finfo(float).eps if rank_tol is None
           else check_range("rank_tol", rank_tol, low=0.0, high=1.0))
    # a DoF whose targets are all within ROUNDOFF_FACTOR of its round-off level has no
    # forcing (a constant DoF: np.gradient on a float grid leaves ~1e-13 of its value)
    roundoff = dmp.forcing_roundoff(t, y)
    silent = np.max(np.abs(forcing), axis=0) <= ROUNDOFF_FACTOR * roundoff
    forcing = np.where(silent[None, :], 0.0, forcing)
    a = dmp.forcing_features(phase)
    norm2 = np.sum(a * a, axis=1)
    keep = norm2 > FEATURE_CUTOFF * float(norm2.max())
    w_steps = per_step_weights(a[keep], forcing[keep])
    offset = w_steps.mean(axis=1) if center else None
    centred = w_steps if offset is None else w_steps - offset[:, None]
    with linalg_errors("fit_dmp_pca"):
        u, s, _ = np.linalg.svd(centred, full_matrices=False)
    rank = int(np.sum(s > tol * s[0])) if s.size and s[0] > 0 else 0
    if m > rank:
        raise LatentSizeError("n_latent", m, rank,
                              f"at most rank(W) = {rank} of the per-step weights W "
                              f"({centred.shape[0]} x {centred.shape[1]})")
    omega = u[:, :m].copy()
    d, nf = dmp.n_dofs, dmp.basis.n_basis
    gram_a = a.T @ a
    omega3 = omega.reshape(d, nf, m)
    lhs = omega.T @ np.matmul(gram_a, omega3).reshape(d * nf, m)  # Omega^T G Omega
    rhs_w = (forcing.T @ a).reshape(-1)  # sum_t Phi_t f_t, DoF-major
    if offset is not None:
        rhs_w = rhs_w - (offset.reshape(d, nf) @ gram_a).reshape(-1)
    latent = cholesky(lhs).solve(omega.T @ rhs_w)
    reduced = ReducedDMP(dmp, omega, latent, offset)
    fit_w = reduced.dmp.weights.reshape(d, nf)
    residual = forcing - a @ fit_w.T
    energy = s * s
    explained = energy / energy.sum() if energy.sum() > 0 else energy
    freeze(s, explained)
    return DMPPCAResult(reduced, rank, s, explained, float(np.sqrt(np.mean(residual**2))))
