"""Dimensionality reduction of movement primitives (math.md, "Dimensionality reduction").

- :func:`fit_reduced_promp`: parameter-space reduction of a ProMP,
  ``y_t = Phi_t^T Omega v``, by the weighted EM (seed A.4 to A.11, corrected);
- :func:`fit_joint_space_promp`: joint-space (synergy) reduction ``y_t = Omega Phi_t^T v``;
- :func:`fit_dmp_pca`: parameter-space reduction of a DMP by PCA of the per-step
  least-norm weights (seed A.1 to A.3), giving a :class:`ReducedDMP`;
- :func:`select_latent_size_em`, :func:`select_latent_size_pca`: choose M_f from a table
  (held-out log-likelihood or BIC; explained variance);
- :func:`compute_log_likelihood`: per-demo marginal log-likelihood of any ProMP.

A reduced ProMP is a plain :class:`~promplan.solvers.promp.ProMP` with
``projection`` = Omega: mean, covariance, sampling and conditioning act on v.
"""

from promplan.solvers.reduction.dmp_pca import DMPPCAResult, ReducedDMP, fit_dmp_pca
from promplan.solvers.reduction.errors import LatentSizeError
from promplan.solvers.reduction.joint_space_em import (
    fit_joint_space_promp,
    joint_omega,
    projection_from_joint,
)
from promplan.solvers.reduction.latent_size import (
    EMSizeRow,
    LatentSizeChoice,
    PCASizeRow,
    compute_log_likelihood,
    select_latent_size_em,
    select_latent_size_pca,
)
from promplan.solvers.reduction.results import ReducedFit
from promplan.solvers.reduction.weighted_em import fit_reduced_promp

__all__ = [
    "DMPPCAResult",
    "EMSizeRow",
    "LatentSizeChoice",
    "LatentSizeError",
    "PCASizeRow",
    "ReducedDMP",
    "ReducedFit",
    "compute_log_likelihood",
    "fit_dmp_pca",
    "fit_joint_space_promp",
    "fit_reduced_promp",
    "joint_omega",
    "projection_from_joint",
    "select_latent_size_em",
    "select_latent_size_pca",
]
