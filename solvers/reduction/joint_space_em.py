"""Joint-space (DoF, synergy) reduction of ProMPs by weighted EM (math.md, joint-space variant).

Model (the book's chapter 7): ``y_t = Omega Phi_t^T v + eps`` with Omega (d, r),
``Phi_t^T = I_r kron g_t^T`` and ``v ~ N(mu_v, Sigma_v)`` of dimension r N_f: r latent
"synergy" trajectories, each with N_f weights, mixed into the d DoFs. In the
DoF-major weight layout of :mod:`promplan.solvers.basis`, ``W = Omega V`` with
``V = v.reshape(r, N_f)``, i.e. ``w = (Omega kron I_{N_f}) v``: the fit is a
:class:`~promplan.solvers.promp.ProMP` with ``projection = kron(Omega, I_{N_f})``.

E-step, Sigma_v, mu_v and Sigma_y updates are those of the parameter-space EM with
that projection; the Omega step is the joint-space one (Sigma_y cancels, exact).
Initialisation: the per-demo ridge weights normalised per DoF,
``U_j = diag(s)^-1/2 W_j`` (``s_a`` DoF a's mean square, so that no DoF dominates by its
unit), E = the r leading eigenvectors of their weighted uncentred DoF second moment
``sum_j d_j U_j U_j^T / D``, ``Omega = diag(s)^1/2 E / sqrt(mean(s))`` (orthonormal
columns when all DoFs share one scale), ``V_j = sqrt(mean(s)) E^T U_j``, mu_v and
Sigma_v their weighted moments (floored like the parameter-space initialisation),
Sigma_y the residual covariance.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from promplan.deadline import Deadline
from promplan.errors import InvalidInputError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.promp import ProMP
from promplan.solvers.reduction.demos import DemoStats, data_scales, ridge_weights
from promplan.solvers.reduction.em import (
    EMOptions,
    check_latent_size,
    latent_size_limit,
    linalg_errors,
    prepare_stats,
    run_em,
)
from promplan.solvers.reduction.estep import LatentModel
from promplan.solvers.reduction.mstep import (
    COV_FLOOR,
    NOISE_FLOOR,
    PosteriorMoments,
    update_omega_joint,
)
from promplan.solvers.reduction.results import ReducedFit
from promplan.solvers.reduction.weighted_em import (
    initial_noise,
    leading_eigenvectors,
    setup_from_init,
    weighted_moments,
)
from promplan.validation import FloatArray, as_array, check_range, freeze

__all__ = ["fit_joint_space_promp", "initial_joint_model", "joint_model_from_promp",
           "joint_omega", "projection_from_joint"]


def projection_from_joint(omega: FloatArray, n_basis: int) -> FloatArray:
    """``Omega kron I_{N_f}``: the (d N_f, r N_f) weight projection of a (d, r) Omega."""
    return np.kron(omega, np.eye(n_basis))


def joint_omega(promp: ProMP) -> FloatArray | None:
    """The (d, r) Omega of a joint-space ProMP, or None for any other ProMP.

    A ProMP is joint-space when its projection is exactly ``kron(Omega, I_{N_f})`` (as
    :func:`fit_joint_space_promp` returns it; the wire form keeps it): shape
    (d N_f, r N_f) with ``r <= d`` and every entry off the ``kron`` pattern zero.
    """
    proj = promp.projection
    nf, d = promp.basis.n_basis, promp.n_dofs
    if proj is None or proj.shape[1] % nf or proj.shape[1] // nf > d:
        return None
    omega = np.array(proj[::nf, ::nf])  # kron(Omega, I)[a N_f, b N_f] = Omega[a, b]
    if not np.array_equal(projection_from_joint(omega, nf), proj):
        return None
    return omega


def joint_model_from_promp(init: ProMP, stats: DemoStats, n_latent: int,
                           omega_init: Any) -> LatentModel:
    """The EM parameters of a joint-space warm start, checked against the data and r
    (the statistics must be those of ``init.basis``)."""
    if omega_init is not None:
        raise InvalidInputError("omega_init", "None when init is given", "both given")
    if init.n_dofs != stats.n_dofs:
        raise InvalidInputError("init", f"a ProMP with {stats.n_dofs} DoFs (the demos')",
                                f"{init.n_dofs} DoFs")
    omega = joint_omega(init)
    if omega is None or omega.shape[1] != n_latent or init.offset is not None:
        got = ("no projection" if init.projection is None else
               f"projection {init.projection.shape}" + (" (not kron(Omega, I))"
                                                        if omega is None else ""))
        raise InvalidInputError(
            "init", f"a joint-space ProMP: projection kron(Omega, I_{stats.n_basis}) with "
            f"Omega ({stats.n_dofs}, {n_latent}) (n_latent = {n_latent}) and no offset",
            got + (", offset set" if init.offset is not None else ""))
    return LatentModel(np.array(init.projection), np.array(init.mean), np.array(init.cov),
                       np.array(init.noise_cov))


def initial_joint_model(stats: DemoStats, n_latent: int, *, ridge: float = 1e-6,
                        omega: FloatArray | None = None,
                        noise_floor: float = NOISE_FLOOR) -> LatentModel:
    """PCA initialisation of the joint-space EM (module docstring); Omega (d, r) optional."""
    d, nf = stats.n_dofs, stats.n_basis
    wj = ridge_weights(stats, ridge)  # (N_d, d, N_f)
    if omega is None:
        sw = stats.weights
        scales = data_scales(stats)
        gauge = float(np.sqrt(np.mean(scales)))
        uj = wj / np.sqrt(scales)[:, None]
        top = leading_eigenvectors(np.einsum("j,jaf,jbf->ab", sw, uj, uj) / sw.sum(),
                                   n_latent)
        omega = top * (np.sqrt(scales) / gauge)[:, None]
        v = np.matmul(top.T, uj) * gauge
    else:
        v = np.linalg.lstsq(omega, wj.transpose(1, 0, 2).reshape(d, -1), rcond=None)[0]
        v = v.reshape(n_latent, -1, nf).transpose(1, 0, 2)
    v = v.reshape(stats.n_demos, n_latent * nf)
    mean, cov = weighted_moments(stats, v)
    full = projection_from_joint(omega, nf)
    noise = initial_noise(stats, (v @ full.T).reshape(-1, d, nf), noise_floor)
    return LatentModel(full, mean, cov, noise)


def fit_joint_space_promp(
    demos: Sequence[Any],
    n_latent: int,
    *,
    basis: GaussianBasis | int | None = None,
    weights: Any = None,
    phases: Sequence[Any] | None = None,
    duration: float | None = None,
    max_iter: int = 500,
    tol: float = 1e-7,
    ridge: float = 1e-6,
    omega_init: Any = None,
    init: ProMP | None = None,
    cov_floor: float = COV_FLOOR,
    noise_floor: float = NOISE_FLOOR,
    deadline: Deadline | None = None,
) -> ReducedFit:
    """Fit a joint-space reduced ProMP ``y_t = Omega Phi_t^T v`` by the weighted EM.

    Parameters are those of
    :func:`~promplan.solvers.reduction.weighted_em.fit_reduced_promp`, except
    ``n_latent`` = r (1 <= r <= d, the number of synergies), ``omega_init``
    of shape (d, r) and ``init`` a joint-space ProMP (projection exactly
    ``kron(Omega, I_{N_f})`` with Omega (d, r), :func:`joint_omega`; no offset): the
    EM continues from all its parameters on its own basis and duration
    (``log_likelihood[0]`` is its weighted log-likelihood of the data; an explicit
    ``basis`` / ``duration`` must agree with it); there is no ``update_omega``
    (``deadline=`` included: checked before every EM iteration).

    Returns
    -------
    ReducedFit
        ``omega`` is (d, r); ``promp.projection`` is ``kron(omega, I_{N_f})`` and
        ``promp.mean`` / ``promp.cov`` are over v (r N_f).

    Raises
    ------
    InvalidInputError
        Bad demos, weights or options (e.g. ``noise_floor <= 0``).
    LatentSizeError
        ``n_latent`` outside [1, d].
    SolverError
        A factorisation failed (never a raw ``LinAlgError``).
    DeadlineReached
        ``deadline`` passed before an iteration (stage ``"EM iteration k"``).
    """
    basis, duration = setup_from_init(init, basis, duration)
    b, stats, options = prepare_stats(demos, basis, weights, phases,
                                      EMOptions(max_iter, tol, cov_floor, noise_floor))
    d, nf = stats.n_dofs, stats.n_basis
    r = check_latent_size(n_latent, *latent_size_limit("joint", d, nf))
    ridge = check_range("ridge", ridge, low=0.0)
    omega0 = None if omega_init is None else as_array("omega_init", omega_init, (d, r), copy=True)
    if init is not None:
        model = joint_model_from_promp(init, stats, r, omega_init)
    with linalg_errors("fit_joint_space_promp"):
        if init is None:
            model = initial_joint_model(stats, r, ridge=ridge, omega=omega0,
                                        noise_floor=options.noise_floor)

        def omega_step(s: DemoStats, mom: PosteriorMoments) -> FloatArray:
            return projection_from_joint(update_omega_joint(s, mom, r), nf)

        result = run_em(stats, model, omega_step, options, deadline)
    fitted = result.model
    joint = np.array(fitted.omega[::nf, ::nf])  # kron(Omega, I)[a N_f, b N_f] = Omega[a, b]
    freeze(joint)
    promp = ProMP(b, d, fitted.mean, fitted.cov, fitted.noise_cov,
                  projection=fitted.omega, duration=duration)
    return ReducedFit(promp, joint, result.log_likelihood, result.n_iter, result.converged,
                      result.latents)
