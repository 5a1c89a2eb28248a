"""Contextual ProMP: a ProMP whose parameters depend on a context vector s.

Model (math.md, "Contextual ProMP"): the parameters and the context are jointly
Gaussian,

    [v; s] ~ N([mu_v; mu_s], [[S_vv, S_vs], [S_sv, S_ss]]),

so ``p(v | s) = N(mu_v + K (s - mu_s), S_vv - K S_sv)`` with ``K = S_vs S_ss^-1``:
the linear-Gaussian model ``mu_v(s) = mu_v + K (s - mu_s)`` with a context-independent
covariance. :meth:`ContextualProMP.condition_context` evaluates it through
:func:`promplan.solvers.gaussian.condition_gaussian` (exact observation of the
context block) and returns an ordinary :class:`~promplan.solvers.promp.ProMP`.

Fit (:func:`fit_contextual_promp`): per-demo ridge weights w_j (as
:func:`~promplan.solvers.promp.fit_promp`), then the weighted ML mean and covariance
of ``[w_j; s_j]``, regularised so that a rank-deficient sample (fewer demos than
weights + contexts) stays usable: the weight block is eigenvalue-floored like
``fit_promp`` (``cov_floor``), and the per-dimension ridge
``diag(context_reg * diag(S_ss) + context_reg_abs * u)`` is added to the context block
(a ridge on the regression of w on s), then its eigenvalues are lifted to
``context_reg_abs`` in coordinates normalised by ``u``. ``u_i`` is the weighted
variance of context dimension i (``diag(S_ss)_i``), or, only for a constant dimension
(variance at most ``ROUNDOFF_VARIANCE`` of its mean square), its weighted mean square
``m_i`` (1 for an all-zero one): the rule of ``fit_promp``'s floors. So every term is
relative to the dimension's spread, not its offset: shifting the contexts
(``s -> s + c``) changes nothing but ``mu_s`` (the ridge ``context_reg_abs * m_i`` it
replaces grew with the offset: at 1e6 on contexts spread +-1 the gain fell to 0.28
and the conditioned mean moved by 0.52), and ``p(v | s)`` is equivariant under
context units (``s -> diag(k) s`` gives ``K -> K diag(k)^-1``, the same prediction;
the isotropic ridge ``context_reg * trace(S_ss) / c * I`` before that shrank the gain
of the dimensions with the smaller spread: a context in km, next to one in m, to 0.68
of the m fit). Adding PSD blocks to the diagonal keeps the joint PSD.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.gaussian import condition_gaussian
from promplan.solvers.linalg import COVARIANCE_FLOOR, cholesky, symmetrize
from promplan.solvers.promp import ProMP, fit_promp
from promplan.solvers.promp.floors import ROUNDOFF_VARIANCE, floor_cov_scaled
from promplan.solvers.records import check_record
from promplan.validation import FloatArray, as_array, check_range, describe, freeze

__all__ = ["FORMAT", "ContextualFitResult", "ContextualProMP", "check_joint_covariance",
           "fit_contextual_promp"]

#: ``type`` tag of :meth:`ContextualProMP.to_dict`.
FORMAT = "promplan.contextual_promp"


#: Relative round-off allowance of the joint covariance check (check_covariance's rtol).
JOINT_RTOL = 1e-6
#: Absolute allowance of the parameter block, times ``max|mu_v|^2 + max|Sigma_y|`` (the
#: scale the service judges a ProMP's covariance on: an exactly conditioned one is
#: round-off throughout, its own scale says nothing).
JOINT_ATOL = 1e-10


def check_joint_covariance(promp: ProMP, context_cov: FloatArray,
                           cross_cov: FloatArray) -> None:
    """Raise :class:`InvalidInputError` unless ``[[S_vv, S_vs], [S_sv, S_ss]]`` is a
    covariance up to round-off.

    The rule of :func:`promplan.validation.check_covariance`, per block: a Cholesky
    factor of the joint plus ``diag(a I_M, JOINT_RTOL diag(S_ss))`` must exist, with
    ``a = JOINT_RTOL trace(S_vv) / M + JOINT_ATOL (max|mu_v|^2 + max|Sigma_y|)`` (the
    allowance the service grants a ProMP's ``cov``) and each context dimension judged
    on its own variance (so the check does not depend on the context units). A fitted
    model (PSD by construction) and one whose joint was conditioned exactly (round-off
    eigenvalues) pass; a ``cross_cov`` whose conditioned covariance
    ``S_vv - S_vs S_ss^-1 S_sv`` has an eigenvalue of the order of S_vv with the wrong
    sign does not. O((M + c)^3 / 3).

    Parameters
    ----------
    promp : ProMP
        Carries S_vv = ``promp.cov`` (M, M).
    context_cov : (c, c) array
        S_ss, symmetric positive definite (checked before).
    cross_cov : (M, c) array
        S_vs.
    """
    s_vv = promp.cov
    m = s_vv.shape[0]
    diag_v = np.diag(s_vv)
    m_max = float(np.max(np.abs(promp.mean), initial=0.0))  # (m_max ** 2 may raise)
    atol = JOINT_ATOL * (m_max * m_max + float(np.max(np.abs(promp.noise_cov), initial=0.0)))
    allow_v = JOINT_RTOL * max(float(diag_v.sum()) / m, 0.0) + max(atol, 1e-300)
    joint = np.block([[s_vv, cross_cov], [cross_cov.T, context_cov]])
    allow = np.concatenate([np.full(m, allow_v), JOINT_RTOL * np.diag(context_cov)])
    try:
        np.linalg.cholesky(symmetrize(joint) + np.diag(allow))
    except np.linalg.LinAlgError:
        try:  # (only to name the culprit: no cross_cov makes an indefinite S_vv valid)
            np.linalg.cholesky(s_vv + allow_v * np.eye(m))
        except np.linalg.LinAlgError:
            low = float(np.linalg.eigvalsh(s_vv)[0])
            raise InvalidInputError("promp.cov", "a positive semi-definite parameter "
                                    "covariance (the S_vv block of the joint)",
                                    f"an indefinite matrix (eigenvalue {low:.3g})") from None
        gain = cholesky(context_cov).solve(cross_cov.T).T
        low = float(np.linalg.eigvalsh(symmetrize(s_vv - gain @ cross_cov.T))[0])
        raise InvalidInputError(
            "cross_cov", "a cross covariance S_vs that keeps the joint covariance "
            "[[cov, cross_cov], [cross_cov^T, context_cov]] positive semi-definite "
            "(S_vv - S_vs S_ss^-1 S_sv >= 0 up to round-off)",
            f"a conditioned covariance with eigenvalue {low:.3g} (S_vv's largest "
            f"{float(np.linalg.eigvalsh(s_vv)[-1]):.3g})") from None


@dataclass(frozen=True, eq=False)
class ContextualProMP:
    """Joint Gaussian over ProMP parameters v and a context s.

    Parameters
    ----------
    promp : ProMP
        The marginal ProMP ``v ~ N(mu_v, S_vv)`` (it also carries basis, noise,
        projection, offset and duration).
    context_mean : (c,) array
        mu_s [context units].
    context_cov : (c, c) array
        S_ss (symmetric positive definite).
    cross_cov : (M, c) array
        S_vs = Cov(v, s); with ``promp.cov`` and ``context_cov`` it must form a
        positive semi-definite joint covariance up to round-off
        (:func:`check_joint_covariance`): every ``condition_context`` result has the
        covariance ``S_vv - S_vs S_ss^-1 S_sv``, which an inconsistent ``cross_cov``
        makes indefinite.
    """

    promp: ProMP
    context_mean: FloatArray
    context_cov: FloatArray
    cross_cov: FloatArray

    def __post_init__(self) -> None:
        if not isinstance(self.promp, ProMP):
            raise InvalidInputError("promp", "a ProMP", describe(self.promp))
        mu_s = as_array("context_mean", np.atleast_1d(self.context_mean), (None,), copy=True)
        c = mu_s.shape[0]
        if c < 1:
            raise InvalidInputError("context_mean", "at least one context dimension", "0")
        s_ss = as_array("context_cov", self.context_cov, (c, c), copy=True)
        if float(np.abs(s_ss - s_ss.T).max()) > 1e-8 * (float(np.abs(s_ss).max()) + 1e-300):
            raise InvalidInputError("context_cov", "a symmetric matrix", "asymmetric")
        try:
            np.linalg.cholesky(s_ss)
        except np.linalg.LinAlgError as exc:
            raise InvalidInputError("context_cov", "a positive definite matrix",
                                    "a matrix that is not positive definite") from exc
        s_vs = as_array("cross_cov", self.cross_cov, (self.promp.n_params, c), copy=True)
        check_joint_covariance(self.promp, s_ss, s_vs)
        freeze(mu_s, s_ss, s_vs)
        object.__setattr__(self, "context_mean", mu_s)
        object.__setattr__(self, "context_cov", s_ss)
        object.__setattr__(self, "cross_cov", s_vs)

    @property
    def n_context(self) -> int:
        """c, the context dimension."""
        return int(self.context_mean.shape[0])

    def gain(self) -> FloatArray:
        """K = S_vs S_ss^-1, shape (M, c): d mu_v / d s."""
        return cholesky(self.context_cov).solve(self.cross_cov.T).T

    def _joint(self) -> tuple[FloatArray, FloatArray]:
        p = self.promp
        mean = np.concatenate([p.mean, self.context_mean])
        cov = np.block([[p.cov, self.cross_cov], [self.cross_cov.T, self.context_cov]])
        return mean, symmetrize(cov)

    def condition_context(self, context: Any) -> ProMP:
        """The ProMP ``p(v | s = context)``.

        Parameters
        ----------
        context : (c,) array_like (a float when c = 1)

        Returns
        -------
        ProMP
            Same basis, noise, projection, offset and duration as :attr:`promp`.
        """
        s = as_array("context", np.atleast_1d(np.asarray(context, dtype=float)),
                     (self.n_context,))
        m = self.promp.n_params
        mean, cov = self._joint()
        h = np.zeros((self.n_context, m + self.n_context))
        h[:, m:] = np.eye(self.n_context)
        post = condition_gaussian(mean, cov, h, s, np.zeros((self.n_context, self.n_context)))
        v_mean = np.array(post.mean[:m])
        v_cov = symmetrize(post.cov[:m, :m])
        return self.promp.with_params(v_mean, v_cov)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-safe dict: ``type``, ``version``, ``promp`` (ProMP.to_dict form),
        ``context_mean`` (c), ``context_cov`` (c x c), ``cross_cov`` (M x c)."""
        return {
            "type": FORMAT,
            "version": 1,
            "promp": self.promp.to_dict(),
            "context_mean": self.context_mean.tolist(),
            "context_cov": self.context_cov.tolist(),
            "cross_cov": self.cross_cov.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ContextualProMP:
        """Inverse of :meth:`to_dict`."""
        check_record(data, FORMAT, ("promp", "context_mean", "context_cov", "cross_cov"),
                     "ContextualProMP")
        return cls(ProMP.from_dict(data["promp"]), data["context_mean"], data["context_cov"],
                   data["cross_cov"])


class ContextualFitResult(NamedTuple):
    """Result of :func:`fit_contextual_promp`.

    Attributes
    ----------
    model : ContextualProMP
    demo_weights : (N, d N_f) array
        Per-demo ridge weights w_j.
    contexts : (N, c) array
        The validated contexts.
    """

    model: ContextualProMP
    demo_weights: FloatArray
    contexts: FloatArray


def fit_contextual_promp(
    demos: Sequence[Any] | FloatArray,
    contexts: Any,
    n_basis: int = 20,
    *,
    weights: Any = None,
    phases: Sequence[Any] | None = None,
    basis: GaussianBasis | None = None,
    duration: float = 1.0,
    ridge: float = 1e-8,
    cov_floor: float = 1e-6,
    cov_floor_abs: float = 1e-10,
    context_reg: float = 1e-6,
    context_reg_abs: float = 1e-12,
) -> ContextualFitResult:
    """Fit ``p(w, s)`` from demonstrations paired with contexts.

    Parameters
    ----------
    demos : sequence of (n_j, d) arrays or (N, n, d) array
        As for :func:`~promplan.solvers.promp.fit_promp`.
    contexts : (N, c) array_like, or (N,) for a scalar context
    n_basis, weights, phases, basis, duration, ridge, cov_floor, cov_floor_abs
        As for :func:`~promplan.solvers.promp.fit_promp` (weights are the d_j).
    context_reg, context_reg_abs : float
        Per-dimension ridges added to S_ss, both relative to each dimension's variance
        (its mean square only for a constant dimension; module docstring): the fit of
        contexts in other units (``s -> diag(k) s``) is the same model in those units,
        and shifted contexts (``s -> s + c``) give the same model with ``mu_s + c``.

    Returns
    -------
    ContextualFitResult

    Raises
    ------
    InvalidInputError
        Bad demos (see fit_promp), contexts of the wrong shape or non-finite,
        negative regularisers.
    """
    if isinstance(demos, (str, bytes)) or not isinstance(demos, (Sequence, np.ndarray)):
        raise InvalidInputError("demos", "a sequence of (n_j, d) arrays or an (N, n, d) "
                                "array", describe(demos))
    n_demos = len(demos)
    raw = as_array("contexts", contexts)
    if raw.ndim == 1:
        raw = raw[:, None]
    s = as_array("contexts", raw, (n_demos, None))
    if s.shape[1] < 1:
        raise InvalidInputError("contexts", f"shape ({n_demos}, c) with c >= 1", f"{s.shape}")
    context_reg = check_range("context_reg", context_reg, low=0.0)
    context_reg_abs = check_range("context_reg_abs", context_reg_abs, low=0.0)
    fit = fit_promp(demos, n_basis, method="ridge", weights=weights, phases=phases,
                    basis=basis, duration=duration, ridge=ridge, cov_floor=cov_floor,
                    cov_floor_abs=cov_floor_abs)
    w = fit.demo_weights
    dj = np.ones(n_demos) if weights is None else np.asarray(weights, dtype=float)
    total = float(dj.sum())
    mu_s = dj @ s / total
    cs = s - mu_s
    cw = w - fit.promp.mean
    s_ss = symmetrize((cs * dj[:, None]).T @ cs / total)
    # per dimension: its variance, the scale of the ridge and the floor, or for a constant
    # dimension its weighted mean square (1 for an all-zero one)
    mean_sq = dj @ (s * s) / total
    mean_sq = np.where(mean_sq > 0.0, mean_sq, 1.0)
    var = np.diag(s_ss).copy()
    norm = np.where(var > ROUNDOFF_VARIANCE * mean_sq, var, mean_sq)
    level = context_reg * var + context_reg_abs * norm
    s_ss = s_ss + np.diag(np.maximum(level, 1e-300 * norm))
    s_ss = floor_cov_scaled(s_ss, norm, COVARIANCE_FLOOR, context_reg_abs)
    s_ws = (cw * dj[:, None]).T @ cs / total
    model = ContextualProMP(fit.promp, mu_s, s_ss, s_ws)
    contexts = np.array(s, dtype=float)  # (never the caller's array)
    freeze(contexts)
    return ContextualFitResult(model, w, contexts)
