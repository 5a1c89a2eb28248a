"""Ask/tell contextual policy search: contextual REPS with a linear-Gaussian policy.

The upper-level policy is ``theta ~ N(W^T phi(s), Sigma)`` over parameters theta
(ProMP/DMP weights or latent v) given a context s (a goal, an object pose). Each
``tell`` solves the contextual REPS dual (math.md; :func:`solve_contextual_reps`)
over the batch and refits the policy by weighted ridge regression
(:func:`fit_linear_gaussian_policy`):

    opt = ContextualPolicySearchOptimizer(np.zeros(M), np.eye(M), n_contexts=2, seed=0)
    s = contexts_from_the_task(n)              # (n, n_s)
    theta = opt.ask(s)                         # (n, M)
    record = opt.tell(s, theta, returns_of(s, theta))

Records report the temperature, the sample KL, the *context-averaged* Gaussian KL
``mean_i KL(N(W'^T phi_i, Sigma') || N(W^T phi_i, Sigma))`` over the batch, the
entropy of Sigma, the ESS, and entropy collapse (as :class:`PolicySearchOptimizer`).
When the dual puts all weight on one rollout (a greedy dual without varying features,
epsilon too large for the batch) no policy can be fitted: the policy is kept and the
record's status is ``"skipped_single_weight"``. ``tell`` is atomic: a raised
:class:`~promplan.solvers.policy_search.optimizer.EntropyCollapseError` leaves the
policy and history unchanged and carries the rejected policy (``update``) and record.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import scipy.linalg as sla

from promplan.errors import InvalidInputError
from promplan.solvers.linalg import cholesky
from promplan.solvers.policy_search._common import carries_one_rollout, check_returns
from promplan.solvers.policy_search.contextual_reps import (
    Features,
    linear_features,
    quadratic_features,
    solve_contextual_reps,
)
from promplan.solvers.policy_search.optimizer import announce_collapse, collapse_message
from promplan.solvers.policy_search.updates import (
    LinearGaussianPolicy,
    fit_linear_gaussian_policy,
    gaussian_entropy,
)
from promplan.validation import (
    FloatArray,
    as_array,
    check_choice,
    check_int,
    check_positive_definite,
    check_range,
    freeze,
)

__all__ = ["ContextualPolicySearchOptimizer", "ContextualUpdateRecord"]


class ContextualUpdateRecord(NamedTuple):
    """What one contextual ``tell`` did (see the module docstring).

    Attributes
    ----------
    iteration : int
    mean_return, max_return : float
    eta : float
    sample_kl : float
        [nats]
    gaussian_kl : float
        Context-averaged KL(new || old) of the policy over the batch [nats].
    entropy : float
        Entropy of the new policy covariance [nats].
    effective_sample_size : float
    status : str
    collapsed : bool
    """

    iteration: int
    mean_return: float
    max_return: float
    eta: float
    sample_kl: float
    gaussian_kl: float
    entropy: float
    effective_sample_size: float
    status: str
    collapsed: bool


def _average_kl(phi: FloatArray, new: LinearGaussianPolicy, old: LinearGaussianPolicy
                ) -> float:
    """``mean_i KL(N(new mean_i, new cov) || N(old mean_i, old cov))`` [nats]."""
    l0 = cholesky(old.cov).L
    l1 = cholesky(new.cov).L
    m = l0.shape[0]
    a = sla.solve_triangular(l0, l1, lower=True, check_finite=False)
    diff = sla.solve_triangular(l0, (phi @ (new.gain - old.gain)).T, lower=True,
                                check_finite=False)
    logdet = 2.0 * float(np.sum(np.log(np.diag(l0))) - np.sum(np.log(np.diag(l1))))
    return 0.5 * (float(np.sum(a * a)) + float(np.mean(np.sum(diff * diff, axis=0))) - m
                  + logdet)


class ContextualPolicySearchOptimizer:
    """Contextual REPS with a linear-Gaussian upper-level policy, ask/tell.

    Parameters
    ----------
    mean : (M,) array
        Initial mean parameters (the same for every context).
    cov : (M, M) array
        Initial covariance Sigma.
    n_contexts : int
        Context dimension n_s.
    features : {"linear", "quadratic"} or callable
        phi(s); a callable maps (n, n_s) to (n, k) and then ``gain`` is required.
    gain : (k, M) array, optional
        Initial W (default: ``mean`` on the constant feature, 0 elsewhere).
    epsilon : float
        Sample-KL bound of the dual [nats].
    ridge : float
        Relative ridge of the policy fit.
    seed : int or numpy.random.Generator, optional
    collapse_ratio : float
    on_collapse : {"warn", "raise", "ignore"}
    """

    def __init__(self, mean: Any, cov: Any, *, n_contexts: int,
                 features: Features = "linear", gain: Any = None, epsilon: float = 0.5,
                 ridge: float = 1e-6, seed: int | np.random.Generator | None = None,
                 collapse_ratio: float = 1e-3, on_collapse: str = "warn") -> None:
        sizes: dict[str, int] = {}
        mu = as_array("mean", mean, ("M",), sizes=sizes)
        sig = as_array("cov", cov, ("M", "M"), sizes=sizes, copy=True)
        check_positive_definite("cov", sig)
        self.n_contexts = check_int("n_contexts", n_contexts, 1)
        if callable(features):
            self._phi = features
            if gain is None:
                raise InvalidInputError("gain", "an initial (k, M) gain with callable features",
                                        "None")
        else:
            kind = check_choice("features", features, ("linear", "quadratic"))
            self._phi = linear_features if kind == "linear" else quadratic_features
        k = self.features(np.zeros((1, self.n_contexts))).shape[1]
        if gain is None:
            g: FloatArray = np.zeros((k, mu.shape[0]))
            g[0] = mu                                    # the constant feature comes first
        else:
            g = as_array("gain", gain, (k, mu.shape[0]), copy=True)
        freeze(g, sig)
        self.policy = LinearGaussianPolicy(g, sig)
        self.epsilon = check_range("epsilon", epsilon, 0.0, None, low_open=True)
        self.ridge = check_range("ridge", ridge, 0.0, None)
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(
            seed)
        self.collapse_ratio = check_range("collapse_ratio", collapse_ratio, 0.0, 1.0,
                                          low_open=True, high_open=True)
        self.on_collapse = check_choice("on_collapse", on_collapse, ("warn", "raise", "ignore"))
        self._entropy0 = gaussian_entropy(sig)
        self._history: list[ContextualUpdateRecord] = []
        self.collapsed = False

    @property
    def history(self) -> tuple[ContextualUpdateRecord, ...]:
        """All update records, oldest first."""
        return tuple(self._history)

    def features(self, contexts: Any) -> FloatArray:
        """phi(s) ``(n, k)`` of contexts ``(n, n_s)``."""
        s = as_array("contexts", contexts, (None, self.n_contexts))
        return as_array("features(contexts)", self._phi(s), (s.shape[0], None))

    def mean(self, contexts: Any) -> FloatArray:
        """Policy mean ``(n, M)`` at contexts ``(n, n_s)``."""
        return self.policy.mean(self.features(contexts))

    def ask(self, contexts: Any) -> FloatArray:
        """One parameter sample per context: ``(n, M)``."""
        mu = self.mean(contexts)
        lower = cholesky(self.policy.cov).L
        return mu + self.rng.standard_normal(mu.shape) @ lower.T

    def tell(self, contexts: Any, params: Any, returns: Any) -> ContextualUpdateRecord:
        """Contextual REPS step on the batch; returns the new record."""
        phi = self.features(contexts)
        n = phi.shape[0]
        theta = as_array("params", params, (n, self.policy.cov.shape[0]))
        r = check_returns("returns", returns, n)
        res = solve_contextual_reps(r, phi, self.epsilon, features="precomputed")
        status = res.status
        if carries_one_rollout(res.weights):
            # all weight on one rollout: no policy can be fitted, keep the current one
            new, status = self.policy, "skipped_single_weight"
        else:
            new = fit_linear_gaussian_policy(phi, theta, res.weights, ridge=self.ridge)
        kl = _average_kl(phi, new, self.policy)
        entropy = gaussian_entropy(new.cov)
        iteration = len(self._history) + 1
        msg = collapse_message(entropy, self._entropy0, new.cov.shape[0], self.collapse_ratio,
                               iteration)
        rec = ContextualUpdateRecord(
            iteration=iteration, mean_return=float(np.mean(r)),
            max_return=float(np.max(r)), eta=res.eta, sample_kl=res.sample_kl,
            gaussian_kl=kl, entropy=entropy,
            effective_sample_size=res.effective_sample_size, status=status,
            collapsed=msg is not None)
        if msg is not None and not self.collapsed:
            announce_collapse(msg, self.on_collapse, iteration, new, rec)   # may raise
        self.policy = new                      # commit: nothing above changed the state
        self.collapsed = self.collapsed or msg is not None
        self._history.append(rec)
        return rec
