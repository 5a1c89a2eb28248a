"""Choosing the latent size M_f, and the marginal log-likelihood of any ProMP.

- PCA (DMPs): the smallest M_f whose cumulative explained variance
  ``sum_{i<=M} s_i^2 / sum s^2`` reaches a threshold (:func:`select_latent_size_pca`).
- EM (ProMPs): BIC or K-fold held-out log-likelihood over candidate sizes
  (:func:`select_latent_size_em`).

BIC ``= -2 L' + k log n`` with n the number of demos of positive weight and
``L' = (n / D) L`` (weights rescaled to mean 1, so that re-scaling every d_j changes
nothing). Free parameters k (the ``GL(M)`` invariance ``Omega -> Omega T`` removed):
parameter space ``M + M(M+1)/2 + d N_f M - M^2 + d(d+1)/2``; joint space, with
``q = r N_f``, ``q + q(q+1)/2 + d r - r^2 + d(d+1)/2``.
Both helpers return the whole table they decided from.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.promp import ProMP
from promplan.solvers.reduction.demos import compute_demo_stats
from promplan.solvers.reduction.em import latent_size_limit, linalg_errors, make_basis
from promplan.solvers.reduction.errors import LatentSizeError
from promplan.solvers.reduction.estep import LatentModel, e_step
from promplan.solvers.reduction.joint_space_em import fit_joint_space_promp
from promplan.solvers.reduction.results import ReducedFit
from promplan.solvers.reduction.weighted_em import fit_reduced_promp
from promplan.validation import FloatArray, as_array, check_choice, check_int, check_range

__all__ = [
    "EMSizeRow",
    "LatentSizeChoice",
    "PCASizeRow",
    "compute_log_likelihood",
    "count_free_parameters",
    "select_latent_size_em",
    "select_latent_size_pca",
]

CRITERIA = ("bic", "heldout")
KINDS = ("parameter", "joint")


class PCASizeRow(NamedTuple):
    """One row of the PCA table: M_f, its explained variance and the cumulative one."""

    n_latent: int
    explained: float
    cumulative: float


class EMSizeRow(NamedTuple):
    """One row of the EM table.

    Attributes
    ----------
    n_latent : int
    n_free_params : int
        k of the BIC.
    log_likelihood : float
        Weighted training L [nats] of the fit on all demos.
    bic : float
    heldout : float
        Weighted mean held-out log-likelihood per demo [nats] (NaN unless computed).
    """

    n_latent: int
    n_free_params: int
    log_likelihood: float
    bic: float
    heldout: float


class LatentSizeChoice(NamedTuple):
    """The chosen size, the criterion and the table (rows in candidate order)."""

    n_latent: int
    criterion: str
    rows: tuple[Any, ...]


def compute_log_likelihood(promp: ProMP, demos: Sequence[Any], *,
                           phases: Sequence[Any] | None = None) -> FloatArray:
    """Marginal log-likelihood ``log N(Y^j | Psi m_w, Psi Omega Sigma Omega^T Psi^T + R)``.

    Works for any ProMP (full, parameter- or joint-space reduced, with offset),
    through the Woodbury form of :mod:`promplan.solvers.reduction.estep`.

    Parameters
    ----------
    promp : ProMP
    demos : sequence of (n_j, d) arrays
    phases : sequence of (n_j,) arrays, optional

    Returns
    -------
    (N_d,) array [nats]
    """
    if not isinstance(promp, ProMP):
        raise InvalidInputError("promp", "a promplan.solvers.promp.ProMP", type(promp).__name__)
    stats = compute_demo_stats(demos, promp.basis, phases=phases)
    if stats.n_dofs != promp.n_dofs:
        raise InvalidInputError("demos", f"(n_j, {promp.n_dofs}) arrays",
                                f"{stats.n_dofs} DoFs")
    omega = np.eye(promp.n_weights) if promp.projection is None else promp.projection
    model = LatentModel(omega, promp.mean, promp.cov, promp.noise_cov, promp.offset)
    with linalg_errors("compute_log_likelihood"):
        return e_step(stats, model).loglik


def count_free_parameters(kind: str, n_latent: int, n_dofs: int, n_basis: int) -> int:
    """k of the BIC (module docstring)."""
    d = n_dofs
    if kind == "parameter":
        m = n_latent
        return m + m * (m + 1) // 2 + d * n_basis * m - m * m + d * (d + 1) // 2
    q = n_latent * n_basis
    return q + q * (q + 1) // 2 + d * n_latent - n_latent**2 + d * (d + 1) // 2


def select_latent_size_pca(singular_values: Any, threshold: float = 0.95) -> LatentSizeChoice:
    """Smallest M_f with cumulative explained variance >= ``threshold``.

    Parameters
    ----------
    singular_values : (n,) array_like
        E.g. :attr:`DMPPCAResult.singular_values` (only the numerically non-zero
        ones should be passed if M_f must stay within the rank).
    threshold : float in (0, 1]
    """
    s = as_array("singular_values", singular_values, (None,))
    if s.size == 0 or np.any(s < 0) or not s.sum() > 0:
        raise InvalidInputError("singular_values", "non-negative values, not all zero",
                                f"{s.size} values")
    thr = check_range("threshold", threshold, low=0.0, high=1.0, low_open=True)
    energy = np.sort(s)[::-1] ** 2
    share = energy / energy.sum()
    cum = np.cumsum(share)
    rows = tuple(PCASizeRow(i + 1, float(share[i]), float(cum[i])) for i in range(s.size))
    best = int(np.argmax(cum >= thr - 1e-12)) + 1
    return LatentSizeChoice(best, "explained_variance", rows)


def _fit(kind: str, demos: Sequence[Any], m: int, **kwargs: Any) -> ReducedFit:
    if kind == "parameter":
        return fit_reduced_promp(demos, m, **kwargs)
    return fit_joint_space_promp(demos, m, **kwargs)


def select_latent_size_em(
    demos: Sequence[Any],
    sizes: Sequence[int],
    *,
    criterion: str = "bic",
    kind: str = "parameter",
    weights: Any = None,
    phases: Sequence[Any] | None = None,
    n_folds: int = 5,
    seed: int = 0,
    **fit_kwargs: Any,
) -> LatentSizeChoice:
    """Choose M_f (or r) by BIC or K-fold held-out log-likelihood.

    Parameters
    ----------
    demos : sequence of (n_j, d) arrays
    sizes : sequence of int
        Candidate latent sizes, all checked before the first fit (an out-of-range
        ``sizes[i]`` raises :class:`LatentSizeError` naming ``sizes[i]`` with the valid
        range [1, d N_f], or [1, d] for ``kind="joint"``).
    criterion : {"bic", "heldout"}
        Minimise BIC, or maximise the weighted mean held-out log-likelihood per demo
        (each demo held out once, folds from a permutation drawn with ``seed``).
    kind : {"parameter", "joint"}
        :func:`fit_reduced_promp` or :func:`fit_joint_space_promp`.
    weights, phases
        As in the fits.
    n_folds : int
        Folds of the held-out criterion (2 <= n_folds <= N_d).
    **fit_kwargs
        Passed to the fit (``basis``, ``tol``, ``max_iter``, ``deadline``, ...; a
        deadline is checked in every EM iteration of every fit).

    Returns
    -------
    LatentSizeChoice
        ``rows`` are :class:`EMSizeRow` in the order of ``sizes``.
    """
    criterion = check_choice("criterion", criterion, CRITERIA)
    kind = check_choice("kind", kind, KINDS)
    if len(sizes) == 0:
        raise InvalidInputError("sizes", "a non-empty sequence of latent sizes", "empty")
    cand = [check_int(f"sizes[{i}]", s, low=1) for i, s in enumerate(sizes)]
    init = fit_kwargs.get("init")
    basis = fit_kwargs.get("basis")
    if basis is None:
        basis = init.basis if isinstance(init, ProMP) else 20
    stats = compute_demo_stats(demos, make_basis(basis), weights=weights, phases=phases)
    n_d, w = stats.n_demos, stats.weights
    limit, reason = latent_size_limit(kind, stats.n_dofs, stats.n_basis)
    for i, m in enumerate(cand):   # every candidate before any fit
        if m > limit:
            raise LatentSizeError(f"sizes[{i}]", m, limit, reason)
    n_pos = int(np.count_nonzero(w))
    phase_list = None if phases is None else list(phases)
    folds: list[np.ndarray] = []
    if criterion == "heldout":
        k = check_int("n_folds", n_folds, low=2, high=n_d)
        perm = np.random.default_rng(seed).permutation(n_d)
        folds = [np.sort(f) for f in np.array_split(perm, k)]
    rows = []
    for m in cand:
        full = _fit(kind, demos, m, weights=w, phases=phase_list, **fit_kwargs)
        ll = float(full.log_likelihood[-1])
        promp = full.promp
        n_free = count_free_parameters(kind, m, promp.n_dofs, promp.basis.n_basis)
        bic = -2.0 * ll * n_pos / float(w.sum()) + n_free * np.log(max(n_pos, 1))
        heldout = float("nan")
        if folds:
            total = 0.0
            for test in folds:
                train = np.setdiff1d(np.arange(n_d), test)
                if not w[train].sum() > 0:
                    raise InvalidInputError("weights", "positive weight in every training fold",
                                            f"fold without weight (seed {seed})")
                fit = _fit(kind, [demos[i] for i in train], m, weights=w[train],
                           phases=None if phase_list is None else [phase_list[i] for i in train],
                           **fit_kwargs)
                ll_test = compute_log_likelihood(
                    fit.promp, [demos[i] for i in test],
                    phases=None if phase_list is None else [phase_list[i] for i in test])
                total += float(w[test] @ ll_test)
            heldout = total / float(w.sum())
        rows.append(EMSizeRow(m, n_free, ll, float(bic), heldout))
    if criterion == "bic":
        best = min(rows, key=lambda r: r.bic).n_latent
    else:
        best = max(rows, key=lambda r: r.heldout).n_latent
    return LatentSizeChoice(best, criterion, tuple(rows))
