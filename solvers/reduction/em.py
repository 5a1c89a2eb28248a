"""The weighted EM loop shared by parameter-space and joint-space reduction.

One iteration: E-step (posteriors and L(theta_k)), then the M-step blocks
(mu_v, Sigma_v) -> Omega -> Sigma_y (math.md, ProMPs DR). The loop stops when the
change of the weighted marginal log-likelihood per weighted observed value,
``|L_k - L_{k-1}| / n_obs`` with ``n_obs = d sum_j d_j n_j``, falls to ``tol``
[nats], or after ``max_iter`` M-steps. Scaling every weight scales L and n_obs alike
and scaling the data adds a constant to L, so the rule (and the iteration count)
depends on neither: only the weights' ratios and the data's shape matter. The
returned trace holds L(theta_0), ..., L(theta_K) [nats]: the last entry belongs to
the returned parameters.

The floors of Sigma_v and Sigma_y are applied in per-DoF-normalised coordinates,
relative to each DoF's mean square
(:func:`~promplan.solvers.reduction.demos.data_scales`, see
:mod:`promplan.solvers.reduction.mstep`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import numpy as np

from promplan.deadline import Deadline, check_deadline
from promplan.errors import InvalidInputError, SolverError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.reduction.demos import DemoStats, compute_demo_stats, data_scales
from promplan.solvers.reduction.errors import LatentSizeError
from promplan.solvers.reduction.estep import LatentModel, e_step
from promplan.solvers.reduction.mstep import (
    COV_FLOOR,
    NOISE_FLOOR,
    PosteriorMoments,
    posterior_moments,
    update_latent_gaussian,
    update_noise,
)
from promplan.validation import FloatArray, check_int, check_range, freeze

__all__ = [
    "EMOptions",
    "EMTrace",
    "check_latent_size",
    "latent_size_limit",
    "linalg_errors",
    "make_basis",
    "prepare_stats",
    "run_em",
]

OmegaStep = Callable[[DemoStats, PosteriorMoments], FloatArray]


class EMOptions(NamedTuple):
    """Stopping rule and floors of the EM (validated by :meth:`checked`).

    ``tol`` is in nats per weighted observed value (module docstring); ``cov_floor``
    and ``noise_floor`` are relative (:mod:`promplan.solvers.reduction.mstep`).
    ``noise_floor`` must be > 0 (as in :func:`~promplan.solvers.promp.fit_promp`): it is
    what keeps Sigma_y, and hence the E-step's information matrices, positive definite
    on data the model can fit exactly (with 0, Sigma_y collapsed to round-off, the
    likelihood trace fell by 1e13 and the E-step's factorisation failed).
    """

    max_iter: int = 500
    tol: float = 1e-7
    cov_floor: float = COV_FLOOR
    noise_floor: float = NOISE_FLOOR

    def checked(self) -> EMOptions:
        """Validate every field (raises InvalidInputError naming it)."""
        return EMOptions(
            check_int("max_iter", self.max_iter, low=0),
            check_range("tol", self.tol, low=0.0),
            check_range("cov_floor", self.cov_floor, low=0.0, high=1.0),
            check_range("noise_floor", self.noise_floor, low=0.0, low_open=True),
        )


class EMTrace(NamedTuple):
    """Final parameters, the log-likelihood trace of :func:`run_em` and the posterior
    means ``latents`` (N_d, M) of every demo under the final parameters."""

    model: LatentModel
    log_likelihood: FloatArray
    n_iter: int
    converged: bool
    latents: FloatArray


@contextlib.contextmanager
def linalg_errors(stage: str) -> Iterator[None]:
    """Re-raise a numpy/scipy ``LinAlgError`` of ``stage`` as a
    :class:`~promplan.errors.SolverError` (``from`` the original): no raw linear-algebra
    exception leaves the reduction package."""
    try:
        yield
    except np.linalg.LinAlgError as exc:
        raise SolverError(f"{stage}: linear algebra failed ({exc}); the data are "
                          "numerically degenerate for the model: raise noise_floor or "
                          "cov_floor") from exc


def make_basis(basis: GaussianBasis | int) -> GaussianBasis:
    """A GaussianBasis, or one with that many functions (default widths, no margin)."""
    if isinstance(basis, GaussianBasis):
        return basis
    return GaussianBasis(check_int("basis", basis, low=1))


def prepare_stats(demos: Any, basis: GaussianBasis | int, weights: Any, phases: Any,
                  options: EMOptions) -> tuple[GaussianBasis, DemoStats, EMOptions]:
    """Validate the inputs of a fit and compute the sufficient statistics once."""
    b = make_basis(basis)
    stats = compute_demo_stats(demos, b, weights=weights, phases=phases)
    return b, stats, options.checked()


def latent_size_limit(kind: str, n_dofs: int, n_basis: int) -> tuple[int, str]:
    """The largest latent size of a fit of ``kind`` and why: d N_f weights (parameter
    space) or d DoFs (joint space)."""
    if kind == "parameter":
        return n_dofs * n_basis, "at most d N_f, the number of weights"
    return n_dofs, "at most d, the number of DoFs"


def check_latent_size(n_latent: int, limit: int, reason: str) -> int:
    """Validate a latent size in [1, limit] (LatentSizeError above the limit)."""
    m = check_int("n_latent", n_latent, low=1)
    if m > limit:
        raise LatentSizeError("n_latent", m, limit, reason)
    return m


def run_em(stats: DemoStats, model: LatentModel, omega_step: OmegaStep | None,
           options: EMOptions, deadline: Deadline | None = None) -> EMTrace:
    """Iterate the weighted EM from ``model`` (see the module docstring).

    Parameters
    ----------
    omega_step : callable or None
        ``(stats, posterior moments) -> Omega (d N_f, M)``; None keeps Omega fixed.
    deadline : Deadline, optional
        Checked before every E-step (stage ``"EM iteration k"``, k = 1 for the E-step of
        the initial parameters); raises :class:`~promplan.errors.DeadlineReached`.
    """
    w = stats.weights
    scales = data_scales(stats)
    s_bar = float(np.mean(scales))
    n_obs = stats.n_dofs * float(w @ stats.lengths)  # weighted number of observed values
    trace: list[float] = []
    converged = False
    n_iter = 0
    while True:
        check_deadline(deadline, f"EM iteration {n_iter + 1}")
        es = e_step(stats, model)
        ll = es.weighted_loglik(w)
        if not np.isfinite(ll):
            raise InvalidInputError("demos", "data with a finite likelihood under the model",
                                    f"L = {ll} at iteration {n_iter}")
        if trace and abs(ll - trace[-1]) <= options.tol * n_obs:
            trace.append(ll)
            converged = True
            break
        trace.append(ll)
        if n_iter >= options.max_iter:
            break
        mean, cov = update_latent_gaussian(stats, es, options.cov_floor,
                                           options.cov_floor * s_bar)
        mom = posterior_moments(stats, es)
        omega = model.omega if omega_step is None else omega_step(stats, mom)
        noise = update_noise(stats, mom, omega, floor=options.cov_floor,
                             absolute=options.noise_floor, scales=scales)
        model = LatentModel(omega, mean, cov, noise)
        n_iter += 1
    out = np.array(trace)
    latents = es.post_mean
    freeze(out, latents)
    return EMTrace(model, out, n_iter, converged, latents)
