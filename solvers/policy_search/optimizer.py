"""Ask/tell policy-search optimiser over a Gaussian search distribution.

One object drives any of the re-weighting methods of this package on full ProMP/DMP
weights or on latent parameters v of a reduced model (``w = Omega v + offset``):

    opt = PolicySearchOptimizer(mean, cov, method="reps", epsilon=0.5, seed=0)
    for _ in range(50):
        theta = opt.ask()                 # (n_samples, M)
        record = opt.tell(theta, returns_of(opt.to_weights(theta)))

Methods: ``"reps"`` (episodic REPS, :func:`solve_reps`), ``"dual_reps"``
(:func:`solve_dual_reps` with bad/good Gaussians fitted per batch), ``"pi2"`` (PI-BB:
PI2 weights, weighted mean, fixed exploration) and ``"pi2_cma"`` (PI2 weights and the
PI2-CMA covariance). REPS-family updates are ``"ml"`` (weighted ML) or
``"kl_bounded"`` (Gaussian KL held at ``kl_bound``). ``reuse=K`` pools the last K
batches with importance weights. Every ``tell`` appends an immutable
:class:`UpdateRecord` (returns, sample and Gaussian KL, entropy, ESS) to ``history``.

Entropy collapse is detected and reported: when the geometric-mean standard deviation
``exp(H / M) / sqrt(2 pi e)`` falls below ``collapse_ratio`` times its initial value
the record has ``collapsed=True``, ``opt.collapsed`` is set and, depending on
``on_collapse``, a :class:`EntropyCollapseWarning` is issued (``"warn"``, default),
:class:`EntropyCollapseError` raised (``"raise"``) or nothing (``"ignore"``).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from promplan.deadline import Deadline, check_deadline
from promplan.errors import ConvergenceError, NoSolutionFound
from promplan.solvers.policy_search._common import check_returns
from promplan.solvers.policy_search.dual_reps import dual_reps_log_ratios, solve_dual_reps
from promplan.solvers.policy_search.importance import RolloutBuffer
from promplan.solvers.policy_search.pi2 import pi2_cma_update, pi2_weights
from promplan.solvers.policy_search.reps import solve_reps
from promplan.solvers.policy_search.updates import (
    GaussianUpdate,
    gaussian_entropy,
    kl_bounded_update,
    two_way_gaussian_kl,
    weighted_ml_update,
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

__all__ = ["EntropyCollapseError", "EntropyCollapseWarning", "PolicySearchOptimizer",
           "UpdateRecord"]

METHODS = ("reps", "dual_reps", "pi2", "pi2_cma")
UPDATES = ("ml", "kl_bounded")


class EntropyCollapseWarning(RuntimeWarning):
    """The search distribution's entropy collapsed (exploration has died out)."""


class EntropyCollapseError(ConvergenceError):
    """Raised on entropy collapse with ``on_collapse="raise"``."""


class UpdateRecord(NamedTuple):
    """What one ``tell`` did.

    Attributes
    ----------
    iteration : int
        1-based update index.
    n_rollouts : int
        Rollouts used (pooled ones included).
    mean_return, max_return : float
        Over this batch.
    best_return : float
        Best return seen so far.
    eta : float
        REPS temperature (nan for PI2).
    sample_kl : float
        KL of the weights to the (importance) base [nats].
    gaussian_kl : float
        ``KL(new || old)`` of the search distribution [nats].
    gaussian_kl_reverse : float
        ``KL(old || new)`` [nats].
    entropy : float
        Entropy of the new search distribution [nats].
    effective_sample_size : float
    status : str
        The dual's status (or "fallback_reps" when Dual REPS had no KKT point).
    collapsed : bool
        Entropy collapse detected at this update.
    """

    iteration: int
    n_rollouts: int
    mean_return: float
    max_return: float
    best_return: float
    eta: float
    sample_kl: float
    gaussian_kl: float
    gaussian_kl_reverse: float
    entropy: float
    effective_sample_size: float
    status: str
    collapsed: bool


class PolicySearchOptimizer:
    """Ask/tell re-weighting optimiser (see the module docstring).

    Parameters
    ----------
    mean : (M,) array
        Initial mean of the search distribution (weights w, or latent v).
    cov : (M, M) array
        Initial covariance (symmetric positive definite).
    method : {"reps", "dual_reps", "pi2", "pi2_cma"}
    epsilon : float
        Sample-KL bound of the REPS duals [nats].
    update : {"ml", "kl_bounded"}
        M-step of the REPS family.
    kl_bound : float, optional
        Gaussian-KL bound of ``"kl_bounded"`` (default ``epsilon``) [nats].
    n_samples : int, optional
        Rollouts per ``ask`` (default ``max(10, 2 floor(4 + 3 ln M))``: twice CMA-ES' rule).
    seed : int or numpy.random.Generator, optional
        Seed of the sampling generator.
    h : float
        PI2 temperature.
    xi, bad_fraction, good_fraction, epsilon_good : float
        Dual REPS: KL(pi||p_bad,k) >= xi for ``n_clusters`` k-means clusters of the
        ``bad_fraction`` worst rollouts and (if ``good_fraction``)
        KL(pi||p_good) <= epsilon_good over the best.
    n_clusters : int
        Number of bad clusters of Dual REPS.
    reuse : int
        Number of batches pooled with importance weights (1: no reuse).
    projection : (W, M) array, optional
        Omega of a reduced model; ``to_weights`` maps v to ``Omega v + offset``.
    offset : (W,) array, optional
    collapse_ratio : float
        Entropy-collapse threshold on the geometric-mean std (relative to the start).
    on_collapse : {"warn", "raise", "ignore"}
    """

    def __init__(
        self,
        mean: Any,
        cov: Any,
        *,
        method: str = "reps",
        epsilon: float = 0.5,
        update: str = "ml",
        kl_bound: float | None = None,
        n_samples: int | None = None,
        seed: int | np.random.Generator | None = None,
        h: float = 10.0,
        xi: float = 1.0,
        bad_fraction: float = 0.2,
        good_fraction: float | None = None,
        epsilon_good: float | None = None,
        n_clusters: int = 1,
        reuse: int = 1,
        projection: Any = None,
        offset: Any = None,
        collapse_ratio: float = 1e-3,
        on_collapse: str = "warn",
    ) -> None:
        sizes: dict[str, int] = {}
        self._mean = as_array("mean", mean, ("M",), sizes=sizes, copy=True)
        self._cov = as_array("cov", cov, ("M", "M"), sizes=sizes, copy=True)
        check_positive_definite("cov", self._cov)
        m = self._mean.shape[0]
        self.method = check_choice("method", method, METHODS)
        self.update = check_choice("update", update, UPDATES)
        self.epsilon = check_range("epsilon", epsilon, 0.0, None, low_open=True)
        self.kl_bound = self.epsilon if kl_bound is None else check_range(
            "kl_bound", kl_bound, 0.0, None, low_open=True)
        default_n = max(10, 2 * int(4 + 3 * np.log(m)))
        self.n_samples = default_n if n_samples is None else check_int("n_samples", n_samples,
                                                                        2)
        self.h = check_range("h", h, 0.0, None, low_open=True)
        self.xi = check_range("xi", xi, 0.0, None)
        self.bad_fraction = bad_fraction
        self.good_fraction = good_fraction
        self.epsilon_good = epsilon_good
        self.n_clusters = check_int("n_clusters", n_clusters, 1)
        self.reuse = check_int("reuse", reuse, 1)
        self.projection = None if projection is None else as_array(
            "projection", projection, (None, m), copy=True)
        w_dim = m if self.projection is None else self.projection.shape[0]
        self.offset = None if offset is None else as_array("offset", offset, (w_dim,),
                                                           copy=True)
        self.collapse_ratio = check_range("collapse_ratio", collapse_ratio, 0.0, 1.0,
                                          low_open=True, high_open=True)
        self.on_collapse = check_choice("on_collapse", on_collapse, ("warn", "raise", "ignore"))
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(
            seed)
        self._entropy0 = gaussian_entropy(self._cov)
        self._buffer = RolloutBuffer(self.reuse)
        self._history: list[UpdateRecord] = []
        self._best = -np.inf
        self._best_params: FloatArray | None = None
        self.collapsed = False

    # -- state -------------------------------------------------------------------
    @property
    def mean(self) -> FloatArray:
        """Current mean ``(M,)`` (a read-only copy)."""
        out = self._mean.copy()
        freeze(out)
        return out

    @property
    def cov(self) -> FloatArray:
        """Current covariance ``(M, M)`` (a read-only copy)."""
        out = self._cov.copy()
        freeze(out)
        return out

    @property
    def history(self) -> tuple[UpdateRecord, ...]:
        """All update records, oldest first."""
        return tuple(self._history)

    @property
    def best_params(self) -> FloatArray | None:
        """Parameters of the best rollout seen so far (None before the first tell)."""
        return self._best_params

    def to_weights(self, params: Any) -> FloatArray:
        """Map parameters ``(n, M)`` to full weights ``(n, W)``: ``Omega v + offset``."""
        v = np.asarray(params, dtype=float)
        w = v if self.projection is None else v @ self.projection.T
        return w if self.offset is None else w + self.offset

    # -- ask / tell --------------------------------------------------------------
    def ask(self, n: int | None = None) -> FloatArray:
        """Draw ``n`` (default ``n_samples``) parameters ``(n, M)`` from the current Gaussian."""
        k = self.n_samples if n is None else check_int("n", n, 1)
        return self.rng.multivariate_normal(self._mean, self._cov, size=k, method="cholesky")

    def tell(self, params: Any, returns: Any) -> UpdateRecord:
        """Update the search distribution from rollouts; returns the new record.

        Parameters
        ----------
        params : (n, M) array
            Parameters that were evaluated (normally from :meth:`ask`).
        returns : (n,) array
            Their returns (higher is better), finite.
        """
        m = self._mean.shape[0]
        theta = as_array("params", params, (None, m))
        r = check_returns("returns", returns, theta.shape[0])
        i_best = int(np.argmax(r))
        if r[i_best] > self._best:
            self._best = float(r[i_best])
            self._best_params = theta[i_best].copy()
            freeze(self._best_params)
        old_mean, old_cov = self._mean, self._cov
        self._buffer = self._buffer.add(theta, r, old_mean, old_cov)
        if self.reuse > 1 and len(self._buffer.batches) > 1:
            pool_t, pool_r = self._buffer.params, self._buffer.returns
            iw: FloatArray | None = self._buffer.importance_weights(old_mean, old_cov).weights
        else:
            pool_t, pool_r, iw = theta, r, None
        eta = float("nan")
        status = "pi2"
        if self.method in ("pi2", "pi2_cma"):
            res = pi2_weights(-pool_r, self.h)
            p = res.weights if iw is None else res.weights * iw / np.sum(res.weights * iw)
            skl = res.sample_kl
            if self.method == "pi2_cma":
                new_mean, new_cov = pi2_cma_update(pool_t, p, old_mean)
            else:
                new_mean, new_cov = p @ pool_t, old_cov
            upd = self._report(new_mean, new_cov, old_mean, old_cov, p)
        else:
            p, eta, skl, status = self._reps_weights(pool_t, pool_r, iw, old_mean, old_cov)
            if self.update == "kl_bounded":
                upd = kl_bounded_update(pool_t, p, old_mean, old_cov, self.kl_bound)
            else:
                upd = weighted_ml_update(pool_t, p, old_mean, old_cov)
        self._mean = np.array(upd.mean)
        self._cov = np.array(upd.cov)
        collapsed = self._check_collapse(upd.entropy)
        rec = UpdateRecord(
            iteration=len(self._history) + 1, n_rollouts=pool_t.shape[0],
            mean_return=float(np.mean(r)), max_return=float(np.max(r)),
            best_return=self._best, eta=eta, sample_kl=skl, gaussian_kl=upd.kl,
            gaussian_kl_reverse=upd.kl_reverse, entropy=upd.entropy,
            effective_sample_size=upd.effective_sample_size, status=status,
            collapsed=collapsed,
        )
        self._history.append(rec)
        return rec

    def run(self, objective: Callable[[FloatArray], Any], n_iterations: int, *,
            deadline: Deadline | None = None) -> tuple[UpdateRecord, ...]:
        """``n_iterations`` of ask / evaluate / tell; ``objective`` maps (n, M) to (n,).

        ``deadline`` (optional :class:`~promplan.deadline.Deadline`) is checked before
        every iteration (stage ``"policy search iteration k"``); when it raises
        :class:`~promplan.errors.DeadlineReached`, the optimizer keeps the updates told
        so far (``history``, ``mean``, ``cov``).
        """
        for it in range(1, check_int("n_iterations", n_iterations, 0) + 1):
            check_deadline(deadline, f"policy search iteration {it}")
            theta = self.ask()
            self.tell(theta, objective(theta))
        return self.history

    # -- internals ---------------------------------------------------------------
    def _reps_weights(self, theta: FloatArray, r: FloatArray, iw: FloatArray | None,
                      mean: FloatArray, cov: FloatArray) -> tuple[FloatArray, float, float,
                                                                  str]:
        if self.method == "dual_reps":
            l_bad, l_good = dual_reps_log_ratios(
                theta, r, mean, cov, bad_fraction=self.bad_fraction,
                good_fraction=self.good_fraction, n_clusters=self.n_clusters)
            try:
                d = solve_dual_reps(r, self.epsilon, l_bad, self.xi, log_ratio_good=l_good,
                                    epsilon_good=self.epsilon_good, importance_weights=iw)
                return np.array(d.weights), d.eta, d.sample_kl, d.status
            except NoSolutionFound:
                res = solve_reps(r, self.epsilon, importance_weights=iw)
                return np.array(res.weights), res.eta, res.sample_kl, "fallback_reps"
        res = solve_reps(r, self.epsilon, importance_weights=iw)
        return np.array(res.weights), res.eta, res.sample_kl, res.status

    @staticmethod
    def _report(mean: FloatArray, cov: FloatArray, old_mean: FloatArray, old_cov: FloatArray,
                p: FloatArray) -> GaussianUpdate:
        kl, kl_rev, logdet = two_way_gaussian_kl(mean, cov, old_mean, old_cov)
        n = mean.shape[0]
        return GaussianUpdate(mean, cov, kl, kl_rev,
                              0.5 * (n * np.log(2.0 * np.pi * np.e) + logdet), 0.0, False,
                              float(1.0 / np.sum(p * p)))

    def _check_collapse(self, entropy: float) -> bool:
        collapsed = detect_collapse(entropy, self._entropy0, self._mean.shape[0],
                                    self.collapse_ratio, self.on_collapse,
                                    len(self._history) + 1, already=self.collapsed)
        self.collapsed = self.collapsed or collapsed
        return collapsed


def detect_collapse(entropy: float, entropy0: float, m: int, ratio: float, mode: str,
                    iteration: int, *, already: bool = False) -> bool:
    """Whether the geometric-mean std ``exp((H - H0) / M)`` fell below ``ratio``.

    On the first detection (``already`` False) warns, raises or stays silent per
    ``mode`` ("warn", "raise", "ignore").
    """
    collapsed = (entropy - entropy0) / m < float(np.log(ratio))
    if collapsed and not already:
        msg = (f"entropy collapse: geometric-mean std is {np.exp((entropy - entropy0) / m):.2e}"
               f" of its initial value (threshold {ratio:g}) after {iteration} updates")
        if mode == "raise":
            raise EntropyCollapseError(msg, iteration)
        if mode == "warn":
            warnings.warn(msg, EntropyCollapseWarning, stacklevel=4)
    return collapsed
