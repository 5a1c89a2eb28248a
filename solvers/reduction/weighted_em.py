"""Parameter-space reduction of ProMPs by weighted EM (seed A.4 to A.11, math.md corrected).

Model: ``y_t = Phi_t^T Omega v + eps``, ``v ~ N(mu_v, Sigma_v)`` (M_f dims),
``Omega`` (d N_f, M_f), ``eps ~ N(0, Sigma_y)``; every trajectory j has a weight
d_j >= 0 (policy-search re-weighting). The fit maximises the weighted marginal
log-likelihood ``L = sum_j d_j log N(Y^j | A mu_v, A Sigma_v A^T + R)``.

Initialisation (math.md): per-demo ridge weights w_j, normalised per DoF,
``u_j = S^-1/2 w_j`` with ``S = diag(s) kron I_{N_f}`` (``s_a`` DoF a's mean square,
:func:`~promplan.solvers.reduction.demos.data_scales`), so that no DoF dominates the
PCA by its unit; U = the M_f leading eigenvectors of their weighted *uncentred*
second moment ``sum_j d_j u_j u_j^T / D`` (so the mean weight lies in the span; the
model has no offset), ``Omega = S^1/2 U / sqrt(mean(s))`` (unit-norm columns when all
DoFs share one scale, as a plain PCA), ``v_j = sqrt(mean(s)) U^T u_j`` (v in units of
``sqrt(mean(s))``); mu_v and Sigma_v their weighted mean and covariance (eigenvalues
lifted to 1e-3 of their mean so that EM can move every direction, and to at least
``COV_FLOOR mean(s)``), Sigma_y the residual
covariance of ``Phi^T Omega v_j`` (eigenvalues of ``diag(s)^-1/2 Sigma_y diag(s)^-1/2``
lifted to ``max(1e-6 trace / d, noise_floor)``). The start, like the EM, is therefore
equivariant under per-DoF units and under scaling the data.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from promplan.deadline import Deadline
from promplan.errors import InvalidInputError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.linalg import floor_covariance
from promplan.solvers.promp import ProMP
from promplan.solvers.promp.floors import floor_cov_scaled
from promplan.solvers.reduction.demos import DemoStats, data_scales, ridge_weights
from promplan.solvers.reduction.em import (
    EMOptions,
    check_latent_size,
    latent_size_limit,
    linalg_errors,
    prepare_stats,
    run_em,
)
from promplan.solvers.reduction.estep import LatentModel, weighted_scatter
from promplan.solvers.reduction.mstep import (
    COV_FLOOR,
    NOISE_FLOOR,
    PosteriorMoments,
    update_omega_parameter,
)
from promplan.solvers.reduction.results import ReducedFit
from promplan.validation import FloatArray, as_array, check_range, freeze

__all__ = [
    "INIT_COV_FLOOR",
    "fit_reduced_promp",
    "initial_model",
    "initial_noise",
    "leading_eigenvectors",
    "model_from_promp",
    "weighted_moments",
]

#: Relative eigenvalue floor of the initial Sigma_v (times its mean eigenvalue).
INIT_COV_FLOOR = 1e-3


def leading_eigenvectors(second: FloatArray, n: int) -> FloatArray:
    """The n leading eigenvectors (columns) of a symmetric PSD matrix, signs fixed.

    Each column's entry of largest magnitude is made positive, so that the PCA start
    (and the fit) does not depend on LAPACK's arbitrary signs: scaling the data or
    the weights gives the same Omega.
    """
    _, vecs = np.linalg.eigh(second)
    top = vecs[:, ::-1][:, :n]
    pivot = top[np.argmax(np.abs(top), axis=0), np.arange(n)]
    return np.asarray(top * np.where(pivot < 0.0, -1.0, 1.0))


def weighted_moments(stats: DemoStats, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Weighted mean (M,) and covariance (M, M) of latents v (N_d, M), the covariance's
    eigenvalues lifted to ``max(INIT_COV_FLOOR trace / M, COV_FLOOR s_bar)``
    (``s_bar`` the mean of the per-DoF scales, module docstring)."""
    w = stats.weights
    mean = w @ v / w.sum()
    dev = v - mean
    cov = (w[:, None] * dev).T @ dev / w.sum()
    s_bar = float(np.mean(data_scales(stats)))
    return mean, floor_covariance(cov, INIT_COV_FLOOR, absolute=COV_FLOOR * s_bar)


def initial_noise(stats: DemoStats, w_fit: FloatArray, noise_floor: float) -> FloatArray:
    """Residual covariance of the weights ``w_fit`` (N_d, d, N_f) to the data, (d, d).

    Eigenvalues of ``diag(s)^-1/2 Sigma_y diag(s)^-1/2`` lifted to
    ``max(1e-6 trace / d, noise_floor)`` (``s`` the per-DoF mean squares).
    """
    total = weighted_scatter(stats, w_fit, stats.weights)
    return floor_cov_scaled(total / float(stats.weights @ stats.lengths), data_scales(stats),
                            1e-6, max(noise_floor, 1e-300))


def initial_model(stats: DemoStats, n_latent: int, *, ridge: float = 1e-6,
                  omega: FloatArray | None = None,
                  noise_floor: float = NOISE_FLOOR) -> LatentModel:
    """PCA initialisation of the parameter-space EM (module docstring).

    Parameters
    ----------
    omega : (d N_f, M_f) array, optional
        Use this Omega instead of the PCA one (v_j by least squares).
    """
    d, nf = stats.n_dofs, stats.n_basis
    wj = ridge_weights(stats, ridge).reshape(stats.n_demos, d * nf)
    v: FloatArray
    if omega is None:
        sw = stats.weights
        scales = data_scales(stats)
        root = np.repeat(np.sqrt(scales), nf)
        gauge = float(np.sqrt(np.mean(scales)))
        uj = wj / root
        top = leading_eigenvectors((sw[:, None] * uj).T @ uj / sw.sum(), n_latent)
        omega = top * (root / gauge)[:, None]
        v = (uj @ top) * gauge
    else:
        v = np.linalg.lstsq(omega, wj.T, rcond=None)[0].T
    mean, cov = weighted_moments(stats, v)
    noise = initial_noise(stats, (v @ omega.T).reshape(-1, d, nf), noise_floor)
    return LatentModel(omega, mean, cov, noise)


def model_from_promp(init: Any, stats: DemoStats, n_latent: int, omega_init: Any) -> LatentModel:
    """The EM parameters of a warm-start ProMP, checked against the data and M_f (the
    statistics must be those of ``init.basis``: :func:`setup_from_init`)."""
    if not isinstance(init, ProMP):
        raise InvalidInputError("init", "a promplan.solvers.promp.ProMP", type(init).__name__)
    if omega_init is not None:
        raise InvalidInputError("omega_init", "None when init is given", "both given")
    if init.n_dofs != stats.n_dofs:
        raise InvalidInputError("init", f"a ProMP with {stats.n_dofs} DoFs (the demos')",
                                f"{init.n_dofs} DoFs")
    if init.n_params != n_latent or init.offset is not None:
        raise InvalidInputError("init", f"n_params = n_latent = {n_latent} and no offset",
                                f"n_params {init.n_params}, offset "
                                f"{'set' if init.offset is not None else 'None'}")
    omega = np.eye(init.n_weights) if init.projection is None else np.array(init.projection)
    return LatentModel(omega, np.array(init.mean), np.array(init.cov),
                       np.array(init.noise_cov))


def describe_basis(basis: GaussianBasis) -> str:
    """A short description of a basis: its size, centre range and width(s)."""
    c, h = basis.center_values, basis.widths
    width = f"{h[0]:.6g}" if np.all(h == h[0]) else f"{h.min():.6g} to {h.max():.6g}"
    return (f"GaussianBasis with {basis.n_basis} functions, centres {c.min():.6g} to "
            f"{c.max():.6g}, width {width}")


def same_basis(a: GaussianBasis, b: GaussianBasis) -> bool:
    """Whether two bases are the same functions (same centres and widths)."""
    return (a.n_basis == b.n_basis and np.array_equal(a.center_values, b.center_values)
            and np.array_equal(a.widths, b.widths))


def setup_from_init(init: Any, basis: GaussianBasis | int | None,
                    duration: float | None) -> tuple[GaussianBasis | int, float]:
    """The basis and duration of a fit: the warm start's own when ``init`` is given.

    Without ``init``: ``basis`` (default 20 functions) and ``duration`` (default 1 s).
    With ``init``: ``init.basis`` and ``init.duration``; an explicit ``basis`` must be
    that basis or its number of functions, an explicit ``duration`` that duration
    (else :class:`InvalidInputError` naming it and stating what ``init`` has): the
    EM's parameters only mean the init's model on the init's basis functions.
    """
    if init is None:
        return (20 if basis is None else basis), (1.0 if duration is None else duration)
    if not isinstance(init, ProMP):
        raise InvalidInputError("init", "a promplan.solvers.promp.ProMP", type(init).__name__)
    own = init.basis
    if isinstance(basis, GaussianBasis):
        if not same_basis(basis, own):
            raise InvalidInputError("basis", f"None or the basis of init ({describe_basis(own)})",
                                    describe_basis(basis))
    elif basis is not None and not (isinstance(basis, (int, np.integer))
                                    and not isinstance(basis, bool) and basis == own.n_basis):
        raise InvalidInputError("basis", f"None or the basis of init ({describe_basis(own)}; "
                                f"or its size {own.n_basis})", repr(basis))
    if duration is not None:
        given = check_range("duration", duration, low=0.0, low_open=True)
        if given != init.duration:
            raise InvalidInputError("duration", f"None or the duration of init "
                                    f"({init.duration:.6g} s)", f"{given:.6g} s")
    return own, init.duration


def fit_reduced_promp(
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
    update_omega: bool = True,
    cov_floor: float = COV_FLOOR,
    noise_floor: float = NOISE_FLOOR,
    deadline: Deadline | None = None,
) -> ReducedFit:
    """Fit a parameter-space reduced ProMP by the weighted EM (math.md, ProMPs DR).

    Parameters
    ----------
    demos : sequence of (n_j, d) arrays
        Demonstrations [DoF units], lengths may differ; each on ``linspace(0, 1, n_j)``
        unless ``phases`` is given.
    n_latent : int
        M_f, 1 <= M_f <= d N_f.
    basis : GaussianBasis or int, optional
        The basis (or its number of functions N_f, default widths and no margin).
        Default: 20 functions, or the basis of ``init`` (with ``init`` an explicit
        basis must be that one, or its N_f).
    weights : (N_d,) array_like, optional
        Trajectory weights d_j >= 0, positive sum (default all 1). Only ratios matter.
    phases : sequence of (n_j,) arrays in [0, 1], optional
    duration : float, optional
        Movement duration T [s] stored in the ProMP. Default 1 s, or the duration of
        ``init`` (with ``init`` an explicit duration must equal it).
    max_iter, tol : int, float
        At most ``max_iter`` M-steps; stop when ``|dL| <= tol * d sum_j d_j n_j``, a
        change of the log-likelihood per weighted observed value of at most ``tol``
        nats (invariant to scaling the weights or the data).
    ridge : float
        Ridge of the per-demo weight fits used by the initialisation.
    omega_init : (d N_f, M_f) array, optional
        Initial Omega (default: PCA, module docstring); mu_v, Sigma_v, Sigma_y are
        then initialised from the least-squares latents of the ridge weights.
    init : ProMP, optional
        Warm start from all the parameters of this ProMP (projection Omega, or I for a
        full ProMP, mean, cov, noise_cov; its offset must be None) on its own basis and
        duration, e.g. the current policy of a policy-search loop: the first entry of
        ``log_likelihood`` is ``init``'s weighted log-likelihood of the data
        (:func:`~promplan.solvers.reduction.latent_size.compute_log_likelihood`).
        Exclusive with ``omega_init``.
    update_omega : bool
        False keeps Omega fixed (with ``omega_init = I`` this is the full-space ProMP EM).
    cov_floor, noise_floor : float
        Eigenvalue floors: ``cov_floor`` of Sigma_v and Sigma_y relative to their mean
        eigenvalue (and of Sigma_v relative to the data's mean square per DoF),
        ``noise_floor`` (> 0) of Sigma_y relative to the data's mean square per DoF
        (see :mod:`promplan.solvers.reduction.mstep`).
    deadline : Deadline, optional
        Wall-clock budget (:class:`promplan.deadline.Deadline`, absolute ``time.time()``
        [s]), checked before every EM iteration (one clock read each); None: no budget.

    Returns
    -------
    ReducedFit
        ``promp`` is ``ProMP(projection=Omega, mean=mu_v, cov=Sigma_v, noise_cov=Sigma_y)``.

    Raises
    ------
    InvalidInputError
        Bad demos (shape, NaN), weights (negative, all zero) or options (e.g.
        ``noise_floor <= 0``).
    LatentSizeError
        ``n_latent`` outside [1, d N_f].
    SolverError
        A factorisation failed (numerically degenerate data; never a raw
        ``LinAlgError``).
    DeadlineReached
        ``deadline`` passed before an iteration (stage ``"EM iteration k"``).
    """
    basis, duration = setup_from_init(init, basis, duration)
    b, stats, options = prepare_stats(demos, basis, weights, phases,
                                      EMOptions(max_iter, tol, cov_floor, noise_floor))
    n_w = stats.n_dofs * stats.n_basis
    m = check_latent_size(n_latent, *latent_size_limit("parameter", stats.n_dofs,
                                                        stats.n_basis))
    ridge = check_range("ridge", ridge, low=0.0)
    if init is not None:
        model = model_from_promp(init, stats, m, omega_init)
    else:
        omega0 = (None if omega_init is None
                  else as_array("omega_init", omega_init, (n_w, m), copy=True))
    with linalg_errors("fit_reduced_promp"):
        if init is None:
            model = initial_model(stats, m, ridge=ridge, omega=omega0,
                                  noise_floor=options.noise_floor)
        gram_pinv = (np.linalg.pinv(stats.grams[0], hermitian=True)
                     if len(stats.groups) == 1 else None)

        def omega_step(s: DemoStats, mom: PosteriorMoments) -> FloatArray:
            return update_omega_parameter(s, mom, gram_pinv)

        result = run_em(stats, model, omega_step if update_omega else None, options,
                        deadline)
    fitted = result.model
    omega = np.array(fitted.omega)
    promp = ProMP(b, stats.n_dofs, fitted.mean, fitted.cov, fitted.noise_cov,
                  projection=omega, duration=duration)
    freeze(omega)
    return ReducedFit(promp, omega, result.log_likelihood, result.n_iter, result.converged,
                      result.latents)
