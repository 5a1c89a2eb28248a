"""Updates of a Gaussian search distribution from re-weighted rollouts.

math.md, "Policy search by re-weighting":

- :func:`weighted_ml_update`: ``mu = sum d_i theta_i / sum d``,
  ``Sigma = sum d_i (theta_i - mu)(theta_i - mu)^T / Z`` with the unbiased normaliser
  ``Z = ((sum d)^2 - sum d^2) / sum d``, floored to stay positive definite;
- :func:`kl_bounded_update`: the weighted-ML step pulled back towards the old
  distribution until the *Gaussian* KL equals epsilon (see its docstring for the
  closed-form family and which KL is held);
- :func:`fit_linear_gaussian_policy`: the contextual linear-Gaussian policy
  ``theta ~ N(W^T phi(s), Sigma)``, ``W^T = (Phi^T D Phi + lambda I)^{-1} Phi^T D Theta``;
- :func:`latent_em_update`: the bridge to the weighted latent EM of
  ``promplan.solvers.reduction`` (re-weighting feeds the latent-space EM, d_j = p_j).

Every update reports the Gaussian KL both ways, the entropy and the effective sample
size, so a caller can see what a sample-KL bound let through.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import scipy.linalg as sla
from scipy.optimize import brentq

from promplan.errors import InvalidInputError, NoSolutionFound
from promplan.solvers.linalg import cholesky, floor_covariance, symmetrize
from promplan.solvers.policy_search._common import (
    carries_one_rollout,
    check_epsilon,
    check_floor,
    effective_sample_size,
)
from promplan.validation import (
    FloatArray,
    as_array,
    check_choice,
    check_positive_definite,
    check_range,
    describe,
    freeze,
)

__all__ = [
    "GaussianUpdate",
    "LinearGaussianPolicy",
    "fit_linear_gaussian_policy",
    "gaussian_entropy",
    "kl_bounded_update",
    "latent_em_update",
    "two_way_gaussian_kl",
    "weighted_ml_update",
]

DIVERGENCES = ("forward", "reverse")
RTOL_MIN = 4.0 * float(np.finfo(float).eps)   # Brent's method cannot resolve less


class GaussianUpdate(NamedTuple):
    """A new Gaussian search distribution and what the update did.

    Attributes
    ----------
    mean : (M,) array
    cov : (M, M) array
        Symmetric positive definite.
    kl : float
        ``KL(new || old)`` [nats] (nan without an old distribution).
    kl_reverse : float
        ``KL(old || new)`` [nats] (nan without an old distribution).
    entropy : float
        Differential entropy of the new Gaussian [nats].
    nu : float
        Multiplier of the Gaussian-KL bound (0: the plain weighted-ML step).
    floored : bool
        Whether the covariance floor lifted an eigenvalue (e.g. fewer samples than M).
    effective_sample_size : float
        ``(sum d)^2 / sum d^2`` of the weights used.
    """

    mean: FloatArray
    cov: FloatArray
    kl: float
    kl_reverse: float
    entropy: float
    nu: float
    floored: bool
    effective_sample_size: float


class LinearGaussianPolicy(NamedTuple):
    """Contextual policy ``theta ~ N(gain^T phi(s), cov)``.

    Attributes
    ----------
    gain : (k, M) array
        W: maps features ``phi(s) (k,)`` to the mean parameters ``(M,)``.
    cov : (M, M) array
    """

    gain: FloatArray
    cov: FloatArray

    def mean(self, features: Any) -> FloatArray:
        """Mean parameters ``(n, M)`` for features ``(n, k)`` (or ``(M,)`` for ``(k,)``)."""
        phi = np.asarray(features, dtype=float)
        return phi @ self.gain


def gaussian_entropy(cov: FloatArray) -> float:
    """Differential entropy ``0.5 log det(2 pi e Sigma)`` [nats] of a Gaussian."""
    n = cov.shape[0]
    return 0.5 * (n * np.log(2.0 * np.pi * np.e) + cholesky(cov).logdet())


def _check_params_weights(params: Any, weights: Any) -> tuple[FloatArray, FloatArray]:
    sizes: dict[str, int] = {}
    theta = as_array("params", params, ("N", None), sizes=sizes)
    d = as_array("weights", weights, ("N",), sizes=sizes)
    if np.any(d < 0) or not np.any(d > 0):
        raise InvalidInputError("weights", "non-negative weights, at least one positive",
                                f"min {d.min():.3g}, max {d.max():.3g}")
    return theta, d / d.sum()


def _check_two_rollouts(p: FloatArray, hint: str = "") -> None:
    """The unbiased normaliser ``Z = 1 - sum p^2`` needs two rollouts of non-zero weight."""
    if carries_one_rollout(p):
        raise InvalidInputError(
            "weights", "at least two rollouts with non-zero weight (unbiased normaliser "
            f"Z = 1 - sum p^2 > 0){hint}",
            f"Z = {1.0 - float(p @ p):.3g} (all weight on one rollout)")


def _weighted_moments(theta: FloatArray, p: FloatArray, *, unbiased: bool = True,
                      hint: str = "") -> tuple[FloatArray, FloatArray]:
    """Weighted mean and weighted covariance (normalised weights p): unbiased (normaliser
    ``Z = 1 - sum p^2``, two rollouts needed) or the plain scatter ``sum p c c^T``."""
    z = 1.0
    if unbiased:
        _check_two_rollouts(p, hint)
        z = 1.0 - float(p @ p)
    mu = p @ theta
    x = (theta - mu) * np.sqrt(p / z)[:, None]
    return mu, x.T @ x          # X^T X is evaluated as a symmetric rank-k product


def _check_old(mean: Any, cov: Any, m: int) -> tuple[FloatArray, FloatArray]:
    mu0 = as_array("mean", mean, (m,))
    s0 = as_array("cov", cov, (m, m))
    check_positive_definite("cov", s0)
    return mu0, s0


def _factor_with_floor(cov: FloatArray, floor: float) -> tuple[FloatArray, FloatArray, bool]:
    """``(cov', L, floored)``: cov' = cov unless its Cholesky fails or shows a pivot
    ``L_ii^2`` below ``floor * trace / M`` (then ``floor_covariance``); L = chol(cov')."""
    level = floor * float(np.trace(cov)) / cov.shape[0]
    try:
        factor = np.linalg.cholesky(cov)
        if float(np.min(np.diag(factor))) >= np.sqrt(level):
            return cov, factor, False
    except np.linalg.LinAlgError:
        pass
    floored = floor_covariance(cov, floor)
    return floored, cholesky(floored).L, True


def two_way_gaussian_kl(
    mu: FloatArray, cov: FloatArray, mu0: FloatArray, cov0: FloatArray
) -> tuple[float, float, float]:
    """``(KL(new || old), KL(old || new), log det cov)`` from one Cholesky of each.

    With ``cov = L L^T``, ``cov0 = L0 L0^T`` and ``A = L0^-1 L`` (triangular):
    ``tr(cov0^-1 cov) = |A|_F^2``, ``tr(cov^-1 cov0) = |A^-1|_F^2``.
    """
    return _two_way_kl(mu, cholesky(cov).L, mu0, cholesky(cov0).L)


def _two_way_kl(mu: FloatArray, l1: FloatArray, mu0: FloatArray, l0: FloatArray
                ) -> tuple[float, float, float]:
    n = mu.shape[0]
    a = sla.solve_triangular(l0, l1, lower=True, check_finite=False)
    a_inv = sla.solve_triangular(a, np.eye(n), lower=True, check_finite=False)
    diff = mu - mu0
    m0 = sla.solve_triangular(l0, diff, lower=True, check_finite=False)
    m1 = sla.solve_triangular(l1, diff, lower=True, check_finite=False)
    ld1 = 2.0 * float(np.sum(np.log(np.diag(l1))))
    ld0 = 2.0 * float(np.sum(np.log(np.diag(l0))))
    kl = 0.5 * (float(np.sum(a * a)) + float(m0 @ m0) - n + ld0 - ld1)
    kl_rev = 0.5 * (float(np.sum(a_inv * a_inv)) + float(m1 @ m1) - n + ld1 - ld0)
    return kl, kl_rev, ld1


def _entropy_from_logdet(n: int, logdet: float) -> float:
    return 0.5 * (n * np.log(2.0 * np.pi * np.e) + logdet)


def _finish(mu: FloatArray, cov: FloatArray, factor: FloatArray, mu0: FloatArray | None,
            s0: FloatArray | None, nu: float, floored: bool, p: FloatArray) -> GaussianUpdate:
    if mu0 is not None and s0 is not None:
        kl, kl_rev, logdet = _two_way_kl(mu, factor, mu0, cholesky(s0).L)
    else:
        kl = kl_rev = float("nan")
        logdet = 2.0 * float(np.sum(np.log(np.diag(factor))))
    freeze(mu, cov)
    return GaussianUpdate(mu, cov, kl, kl_rev, _entropy_from_logdet(mu.shape[0], logdet),
                          nu, floored, effective_sample_size(p))


def weighted_ml_update(
    params: Any, weights: Any, mean: Any = None, cov: Any = None, *,
    floor: float = 1e-8,
) -> GaussianUpdate:
    """Weighted maximum-likelihood Gaussian from weighted rollouts.

    Parameters
    ----------
    params : (N, M) array
        Rollout parameters theta_i.
    weights : (N,) array
        d_i >= 0 (any scale; e.g. ``RepsResult.weights``). At least two non-zero.
    mean, cov : (M,), (M, M) arrays, optional
        The old distribution, only to report the Gaussian KLs.
    floor : float
        Relative eigenvalue floor in (0, 1] (0 is rejected: the result must be positive
        definite; the same rule holds for every update of this package): when the
        Cholesky factor of the ML covariance fails or has a pivot
        ``L_ii^2 < floor * trace / M``, eigenvalues below that level are lifted
        (``floored=True``). With fewer effective samples than M the ML covariance is
        singular, so this floor is what keeps it positive definite: the resulting
        Gaussian KL is then large and honest; prefer :func:`kl_bounded_update`.

    Returns
    -------
    GaussianUpdate
    """
    theta, p = _check_params_weights(params, weights)
    floor = check_floor(floor)
    mu, s = _weighted_moments(theta, p, hint="; kl_bounded_update(..., "
                              "divergence='reverse') accepts a single rollout")
    s_f, factor, floored = _factor_with_floor(s, floor)
    old = (None, None) if mean is None else _check_old(mean, cov, theta.shape[1])
    return _finish(mu, s_f, factor, old[0], old[1], 0.0, floored, p)


class _WhitenedFamily:
    """KL of ``N(mu(nu), Sigma(nu))`` to the old Gaussian in O(M) per nu.

    ``mu(nu) = (m + nu mu0) / (1 + nu)``,
    ``Sigma(nu) = [S + nu Sigma0 + nu/(1+nu) delta delta^T] / (1 + nu)``, delta = m - mu0.
    Whitened by ``Sigma0 = L L^T`` and diagonalised once (``L^-1 S L^-T = U diag(s) U^T``).
    """

    def __init__(self, centred: FloatArray, p: FloatArray, delta: FloatArray,
                 l0: FloatArray, z: float) -> None:
        # whitened scaled samples X = sqrt(p / z) C L0^-T: S' = X^T X (one solve, N RHS)
        x = sla.solve_triangular(l0, (centred * np.sqrt(p / z)[:, None]).T, lower=True,
                                 check_finite=False)
        vals, vecs = np.linalg.eigh(x @ x.T)
        self.s = np.maximum(vals, 0.0)
        self.dv = vecs.T @ sla.solve_triangular(l0, delta, lower=True, check_finite=False)
        self.d2 = float(self.dv @ self.dv)
        self.m = delta.shape[0]
        self.logdet0 = 2.0 * float(np.sum(np.log(np.diag(l0))))

    def logdet_whitened(self, nu: float) -> float:
        """log det of the whitened Sigma(nu) (-inf when singular)."""
        c = nu / (1.0 + nu)
        lam = self.s + nu
        with np.errstate(divide="ignore"):
            inv = 1.0 / lam
            q = float(self.dv @ (inv * self.dv)) if np.all(lam > 0) else np.inf
            return float(np.sum(np.log(lam))) + float(np.log1p(c * q)) - self.m * np.log1p(nu)

    def kl(self, nu: float, direction: str) -> float:
        m, s, dv, d2 = self.m, self.s, self.dv, self.d2
        c = nu / (1.0 + nu)
        lam = s + nu                                   # eigenvalues of (1+nu) Sigma' - c dd^T
        if not np.all(lam > 0):
            return np.inf
        inv = 1.0 / lam
        q = float(dv @ (inv * dv))
        logdet = float(np.sum(np.log(lam))) + float(np.log1p(c * q)) - m * np.log1p(nu)
        if direction == "forward":                     # KL(new || old)
            tr = (float(np.sum(s)) + nu * m + c * d2) / (1.0 + nu)
            return 0.5 * (tr + d2 / (1.0 + nu) ** 2 - m - logdet)
        # KL(old || new): Sigma'^-1 = (1+nu) [diag(inv) - c inv d d^T inv / (1 + c q)]
        v = inv * dv
        tr_inv = (1.0 + nu) * (float(np.sum(inv)) - c * float(v @ v) / (1.0 + c * q))
        e = dv / (1.0 + nu)                            # whitened mu - mu0 (rotated)
        ve = float(v @ e)  # (a float ** 2 overflow raises; a product gives inf)
        quad = (1.0 + nu) * (float(e @ (inv * e)) - c * ve * ve / (1.0 + c * q))
        return 0.5 * (tr_inv + quad - m + logdet)


def kl_bounded_update(
    params: Any, weights: Any, mean: Any, cov: Any, epsilon: float, *,
    divergence: str = "forward", floor: float = 1e-8, rtol: float = 1e-10,
) -> GaussianUpdate:
    """Weighted-ML update whose Gaussian KL to the old distribution equals epsilon.

    The update is the maximiser of ``sum_i p_i log N(theta_i | mu, Sigma) -
    nu KL(N(mu0, Sigma0) || N(mu, Sigma))``, in closed form for every ``nu >= 0``:

        mu(nu)    = (m + nu mu0) / (1 + nu)
        Sigma(nu) = [S + nu Sigma0 + nu / (1 + nu) (m - mu0)(m - mu0)^T] / (1 + nu)

    (m the weighted mean, S a weighted covariance), and ``nu`` is found by Brent's
    method in ``log nu`` so that the chosen Gaussian KL equals epsilon.

    - ``divergence="reverse"``: the held KL is ``KL(old || new)`` and S the weighted
      scatter ``sum_i p_i (theta_i - m)(theta_i - m)^T`` (normaliser ``sum d``): the
      result is the exact maximiser of the objective above (the problem mushroom-rl's
      ConstrainedREPS solves); with the bound inactive it is the biased weighted ML.
    - ``"forward"`` (default): the held KL is ``KL(new || old)``, the direction REPS
      bounds on the samples, and S the unbiased weighted covariance of
      :func:`weighted_ml_update` (math.md's normaliser Z), so an inactive bound gives
      exactly that update. The forward-KL-constrained optimum has no closed form: this
      is its closed-form surrogate along the family, with the KL held exactly.

    If the unconstrained step (``nu = 0``) is already within epsilon it is returned.
    Works with fewer samples than dimensions (``nu > 0`` keeps Sigma positive definite),
    and with ``divergence="reverse"`` with all weight on one rollout theta*: S = 0, the
    family ``mu = (theta* + nu mu0) / (1 + nu)``,
    ``Sigma = (nu Sigma0 + nu / (1 + nu) delta delta^T) / (1 + nu)`` is positive definite
    for every nu > 0 and ``KL(old || new)`` falls from infinity (nu -> 0) to 0, so the
    bound is always active (the forward surrogate needs two rollouts: its unbiased S is
    undefined for one).
    Cost: one eigendecomposition of an (M, M) matrix and O(M) per root-finding step.

    Parameters
    ----------
    params : (N, M) array
    weights : (N,) array
        d_i >= 0, at least two non-zero for ``"forward"``, one for ``"reverse"``.
    mean, cov : (M,), (M, M) arrays
        The old search distribution N(mu0, Sigma0).
    epsilon : float
        Bound on the Gaussian KL > 0 [nats].
    divergence : {"forward", "reverse"}
    floor : float
        Relative eigenvalue floor in (0, 1] of the result (see
        :func:`weighted_ml_update`; only used when the bound is inactive, nu = 0).
    rtol : float
        Relative tolerance on nu, in ``[4 machine eps, 1)`` (Brent's method's limit).

    Returns
    -------
    GaussianUpdate
        ``kl`` / ``kl_reverse`` report both directions; the chosen one equals epsilon
        to about 1e-9 relative when the bound is active.
    """
    theta, p = _check_params_weights(params, weights)
    mu0, s0 = _check_old(mean, cov, theta.shape[1])
    eps = check_epsilon("epsilon", epsilon)
    direction = check_choice("divergence", divergence, DIVERGENCES)
    floor = check_floor(floor)
    rtol = check_range("rtol", rtol, RTOL_MIN, 1.0, high_open=True)
    # the exact reverse maximiser uses the plain weighted scatter (defined for one
    # rollout); the forward surrogate the unbiased covariance S = scatter / z
    m, s = _weighted_moments(theta, p, unbiased=direction == "forward",
                             hint="; divergence='reverse' accepts a single rollout")
    z = 1.0 - float(p @ p) if direction == "forward" else 1.0
    delta = m - mu0
    fam = _WhitenedFamily(theta - m, p, delta, cholesky(s0).L, z)
    nu = 0.0
    if not fam.kl(0.0, direction) <= eps:   # also true for an infinite (singular) KL
        hi = 1.0
        while fam.kl(hi, direction) > eps:
            hi *= 16.0
            if hi > 1e30:
                raise NoSolutionFound("kl_bounded_update", hi, "KL does not fall below "
                                      "epsilon as the update shrinks to the old Gaussian")
        lo = hi / 16.0
        while lo > 1e-30 and fam.kl(lo, direction) <= eps:
            lo /= 16.0
        t = brentq(lambda t: fam.kl(float(np.exp(t)), direction) - eps,
                   np.log(lo), np.log(hi), xtol=rtol, rtol=rtol, maxiter=200)
        nu = float(np.exp(t))
    mu = (m + nu * mu0) / (1.0 + nu)
    sig = symmetrize((s + nu * s0 + (nu / (1.0 + nu)) * np.outer(delta, delta)) / (1.0 + nu))
    if nu == 0.0:
        sig_f, factor, floored = _factor_with_floor(sig, floor)
        return _finish(mu, sig_f, factor, mu0, s0, nu, floored, p)
    # nu > 0: Sigma >= nu/(1+nu) Sigma0 is positive definite; KLs and entropy in O(M)
    freeze(mu, sig)
    logdet = fam.logdet_whitened(nu) + fam.logdet0
    return GaussianUpdate(mu, sig, fam.kl(nu, "forward"), fam.kl(nu, "reverse"),
                          _entropy_from_logdet(fam.m, logdet), nu, False,
                          effective_sample_size(p))


def fit_linear_gaussian_policy(
    features: Any, params: Any, weights: Any, *, ridge: float = 1e-6, floor: float = 1e-8,
) -> LinearGaussianPolicy:
    """Weighted ridge fit of ``theta ~ N(W^T phi(s), Sigma)`` (contextual REPS' M-step).

    ``W = (Phi^T D Phi + lambda' I)^{-1} Phi^T D Theta`` (Cholesky solve, never an
    inverse); ``Sigma`` the weighted residual covariance with the unbiased normaliser.
    math.md's lambda is absolute; here it is relative, ``lambda' = ridge *
    trace(Phi^T D Phi) / k``, so that scaling the features or the weights changes
    nothing (``ridge=0`` is math.md's fit exactly; math.md's absolute lambda is
    ``ridge = lambda k / trace(Phi^T D Phi)``).

    Parameters
    ----------
    features : (N, k) array
        phi(s_i) (include a constant feature for an offset, see
        :func:`~promplan.solvers.policy_search.contextual_reps.linear_features`).
    params : (N, M) array
    weights : (N,) array
        d_i >= 0 (e.g. ``ContextualRepsResult.weights``).
    ridge : float
        >= 0, relative to ``trace(Phi^T D Phi) / k`` (see above).
    floor : float
        Relative eigenvalue floor of Sigma, in (0, 1].

    Raises
    ------
    InvalidInputError
        Fewer than two rollouts of non-zero weight (the residual covariance needs the
        unbiased normaliser), a bad ridge or floor.
    """
    theta, p = _check_params_weights(params, weights)
    phi = as_array("features", features, (theta.shape[0], None))
    ridge = check_range("ridge", ridge, 0.0, None)
    floor = check_floor(floor)
    _check_two_rollouts(p)
    gram = (phi * p[:, None]).T @ phi
    k = gram.shape[0]
    gram[np.diag_indices(k)] += ridge * max(float(np.trace(gram)) / k, 1e-300)
    gain = cholesky(gram).solve((phi * p[:, None]).T @ theta)
    res = theta - phi @ gain
    z = 1.0 - float(p @ p)
    cov = floor_covariance((res * p[:, None]).T @ res / z, floor)
    freeze(gain, cov)
    return LinearGaussianPolicy(gain, cov)


def latent_em_update(trajectories: Any, weights: Any, model: Any, **kwargs: Any) -> Any:
    """Re-fit a reduced ProMP by the weighted latent EM with ``d_j = weights[j]``.

    The bridge of math.md ("Dimensionality reduction", weighted M-step, A.10
    corrected): the re-weighting of a policy-search step becomes the per-trajectory
    weights d_j of the weighted EM, which then updates ``(mu_v, Sigma_v)``, Omega and
    Sigma_y together (only the weight ratios matter, so REPS/PI2 weights can be passed
    as they are). The EM keeps the model's structure:

    - a joint-space (synergy) ProMP, whose projection is ``kron(Omega, I_{N_f})`` with
      Omega (d, r) (:func:`promplan.solvers.reduction.joint_omega`), is updated by the
      joint-space EM :func:`promplan.solvers.reduction.fit_joint_space_promp` started
      from its Omega:
      the result is again joint-space, ``ReducedFit.omega`` (d, r) (the parameter-space
      EM turned it into a general (d N_f, r N_f) projection);
    - any other ProMP (parameter-space projection, or none: a full ProMP) by
      :func:`promplan.solvers.reduction.fit_reduced_promp` started from its projection;
    - a model with an offset b (``w = Omega v + b``) keeps b, held fixed: the EM runs
      on ``y_t^j - Phi_t^T b``, which under ``y_t = Phi_t^T (Omega v + b) + eps`` is
      exactly the offset-free model of math.md (a translation of every Y^j leaves each
      E- and M-step and L unchanged), and the result carries ``offset = b``. b is not
      re-estimated: its component in span(Omega) is not identifiable (it trades with
      mu_v), and a moved mean inside the span is taken up by mu_v, outside it by Omega.

    Parameters
    ----------
    trajectories : sequence of (n_j, d) arrays
        The rollouts' trajectories [DoF units].
    weights : (N_d,) array
        d_j >= 0, e.g. ``RepsResult.weights``.
    model : ProMP or int
        The current reduced ProMP (its basis, latent size, duration and Omega start the
        EM; mu_v, Sigma_v and Sigma_y are re-initialised from the weighted trajectories)
        or the parameter-space latent size M_f.
    **kwargs
        Passed on to the fit (``basis``, ``max_iter``, ``tol``, ``deadline``, ...;
        ``update_omega`` only for parameter-space models).

    Returns
    -------
    promplan.solvers.reduction.results.ReducedFit
        ``log_likelihood`` is L of the data under the model with the offset.

    Raises
    ------
    InvalidInputError
        ``model`` neither a ProMP nor an int; ``update_omega`` for a joint-space model
        (the joint-space fit has no such option).
    """
    from promplan.solvers.promp import ProMP
    from promplan.solvers.reduction.joint_space_em import fit_joint_space_promp, joint_omega
    from promplan.solvers.reduction.weighted_em import fit_reduced_promp

    d = as_array("weights", weights, (None,))
    if isinstance(model, (int, np.integer)) and not isinstance(model, bool):
        return fit_reduced_promp(trajectories, int(model), weights=d, **kwargs)
    if not isinstance(model, ProMP):
        raise InvalidInputError("model", "a reduced ProMP or the latent size (int)",
                                describe(model))
    opts: dict[str, Any] = {"basis": model.basis, "duration": model.duration}
    if model.offset is not None:
        trajectories = _remove_offset(trajectories, kwargs.get("phases"), model)
    joint = joint_omega(model)
    if joint is not None:
        if "update_omega" in kwargs:
            raise InvalidInputError("update_omega", "not given for a joint-space model (the "
                                    "joint-space EM always updates Omega (d, r))",
                                    repr(kwargs["update_omega"]))
        opts["omega_init"] = joint
        opts.update(kwargs)
        fit = fit_joint_space_promp(trajectories, joint.shape[1], weights=d, **opts)
    else:
        if model.projection is not None:
            opts["omega_init"] = model.projection
        opts.update(kwargs)
        fit = fit_reduced_promp(trajectories, model.n_params, weights=d, **opts)
    if model.offset is None:
        return fit
    new = fit.promp
    return fit._replace(promp=ProMP(new.basis, new.n_dofs, new.mean, new.cov, new.noise_cov,
                                    projection=new.projection, offset=model.offset,
                                    duration=new.duration))


def _remove_offset(trajectories: Any, phases: Any, model: Any) -> list[FloatArray]:
    """``y_t^j - Phi_t^T b`` for every rollout: the data of the offset-free model.

    ``y_t = Phi_t^T (Omega v + b) + eps`` is ``y_t - Phi_t^T b = Phi_t^T Omega v + eps``,
    a translation of each Y^j by a fixed vector, so every term of the weighted marginal
    log-likelihood (and every E- and M-step of math.md's EM) is the same on the shifted
    data with the offset-free model: the EM with b held fixed is exact.
    """
    if isinstance(trajectories, np.ndarray) and trajectories.ndim == 3:
        trajectories = list(trajectories)
    if not isinstance(trajectories, (list, tuple)) or len(trajectories) == 0:
        raise InvalidInputError("trajectories", "a non-empty sequence of (n_j, d) arrays",
                                describe(trajectories))
    ys = [as_array(f"trajectories[{j}]", y, (None, model.n_dofs))
          for j, y in enumerate(trajectories)]
    if phases is not None and (not isinstance(phases, (list, tuple, np.ndarray))
                               or len(phases) != len(ys)):
        raise InvalidInputError("phases", f"a sequence of {len(ys)} phase arrays",
                                describe(phases))
    b = np.asarray(model.offset).reshape(model.n_dofs, -1)
    out = []
    for j, y in enumerate(ys):
        x = (np.linspace(0.0, 1.0, y.shape[0]) if phases is None
             else as_array(f"phases[{j}]", phases[j], (y.shape[0],)))
        if x.size and (x.min() < 0.0 or x.max() > 1.0):
            raise InvalidInputError(f"phases[{j}]", "values in [0, 1]",
                                    f"range [{x.min():.6g}, {x.max():.6g}]")
        out.append(y - model.basis(x, check=False) @ b.T)
    return out
