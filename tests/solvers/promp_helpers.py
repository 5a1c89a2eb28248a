"""Shared builders for the ProMP tests (random SPD covariances, random ProMPs)."""

from __future__ import annotations

import numpy as np

from promplan.solvers.basis import GaussianBasis
from promplan.solvers.promp import ProMP


def random_spd(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    a = rng.standard_normal((n, n))
    return scale * (a @ a.T / n + 0.1 * np.eye(n))


def random_promp(rng: np.random.Generator, n_dofs: int = 3, n_basis: int = 6,
                 n_params: int | None = None, duration: float = 1.0,
                 noise: float = 1e-3) -> ProMP:
    nw = n_dofs * n_basis
    basis = GaussianBasis(n_basis)
    if n_params is None:
        return ProMP(basis, n_dofs, rng.standard_normal(nw), random_spd(rng, nw),
                     noise * np.eye(n_dofs), duration=duration)
    return ProMP(basis, n_dofs, rng.standard_normal(n_params), random_spd(rng, n_params),
                 noise * np.eye(n_dofs), projection=rng.standard_normal((nw, n_params)),
                 offset=rng.standard_normal(nw), duration=duration)


def design_rows(basis: GaussianBasis, n_dofs: int, phase: float, derivative: int = 0,
                duration: float = 1.0) -> np.ndarray:
    """Reference Phi_t^T = I_d kron g(x)^T (per second^r), built with np.kron."""
    g = basis(np.array([phase]), derivative)[0] / duration**derivative
    return np.kron(np.eye(n_dofs), g[None, :])
