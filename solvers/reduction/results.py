"""Result types of the reduction fits (immutable NamedTuples)."""

from __future__ import annotations

from typing import NamedTuple

from promplan.solvers.promp import ProMP
from promplan.validation import FloatArray

__all__ = ["ReducedFit"]


class ReducedFit(NamedTuple):
    """A reduced ProMP fitted by the weighted EM, with its diagnostics.

    Attributes
    ----------
    promp : ProMP
        ``ProMP(projection=Omega_w, mean=mu_v, cov=Sigma_v, noise_cov=Sigma_y)``, with
        ``Omega_w`` = Omega (parameter space) or ``Omega kron I_{N_f}`` (joint space).
    omega : array
        The fitted projection: (d N_f, M_f) in parameter space, (d, r) in joint space.
    log_likelihood : (n_iter + 1,) array
        Weighted marginal log-likelihood L [nats] before the first and after every
        M-step; the last entry is L of ``promp`` on the training data.
    n_iter : int
        Number of M-steps taken.
    converged : bool
        Whether the change of L per weighted observed value fell to ``tol`` [nats]
        before ``max_iter``.
    latents : (N_d, M) array
        Posterior means E[v | Y^j] of every demo under ``promp`` (M = M_f, or r N_f).
    """

    promp: ProMP
    omega: FloatArray
    log_likelihood: FloatArray
    n_iter: int
    converged: bool
    latents: FloatArray
