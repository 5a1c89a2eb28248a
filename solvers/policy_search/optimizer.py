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
``tell`` is atomic: it computes the whole step first, so when it raises (bad input, a
solver failure, the collapse error) the optimizer is as before the call; the collapse
error carries the rejected step (``update``, ``record``).

When the weights of any method put all mass on one rollout (a single rollout told,
with every method; or a greedy REPS dual: ``epsilon >= -log q`` of the unique best,
i.e. ``epsilon >= log n`` without reuse) no Gaussian can be fitted (PI2-CMA's
covariance around the old mean would be rank one: it collapsed to eigenvalues 1.5e-11
in one step): the distribution is kept and the record says
``status="skipped_single_weight"`` (Gaussian KLs 0, ESS 1), as
:class:`~promplan.solvers.policy_search.contextual_optimizer.ContextualPolicySearchOptimizer`
does. Choose ``epsilon < log n_samples`` for a step every time.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from promplan.deadline import Deadline, check_deadline
from promplan.errors import ConvergenceError, InvalidInputError, NoSolutionFound
from promplan.solvers.policy_search._common import (
    carries_one_rollout,
    check_log_base,
    check_returns,
    sample_kl,
)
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
    """Raised on entropy collapse with ``on_collapse="raise"``.

    The optimizer is left as it was before the ``tell`` (mean, covariance, history,
    rollout buffer, best return); the rejected step is kept here.

    Attributes
    ----------
    update : GaussianUpdate or LinearGaussianPolicy or None
        The proposed new search distribution (policy, for the contextual optimizer).
    record : NamedTuple or None
        The record ``tell`` would have appended (``collapsed=True``).
    """

    def __init__(self, message: str, iterations: int = 0, residual: float = float("nan"),
                 *, update: Any = None, record: Any = None) -> None:
        super().__init__(message, iterations, residual)
        self.update = update
        self.record = record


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
        ``KL(p || q)`` [nats] of the weights p the update used to the base
        ``q_i = W_i / sum W`` (importance weights W of the pooled rollouts; uniform
        without reuse), for every method (PI2: p ~ PI2 weight x W).
    gaussian_kl : float
        ``KL(new || old)`` of the search distribution [nats].
    gaussian_kl_reverse : float
        ``KL(old || new)`` [nats].
    entropy : float
        Entropy of the new search distribution [nats].
    effective_sample_size : float
    status : str
        The dual's status (Dual REPS: also ``"locally_optimal"``), ``"fallback_reps"``
        when Dual REPS found no feasible weights (``NoSolutionFound``: episodic REPS used),
        ``"skipped_single_weight"`` when all weight fell on one rollout (no update; every
        method), or ``"pi2"``.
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
        M-step of the REPS family (``"reps"``, ``"dual_reps"``). The PI2 methods have
        their own M-steps (PI-BB: the mean only; PI2-CMA: the covariance around the old
        mean), so ``"kl_bounded"`` with them raises :class:`InvalidInputError`.
    kl_bound : float, optional
        Gaussian-KL bound of ``"kl_bounded"`` (default ``epsilon``) [nats]; refused
        with ``update="ml"`` (it would be ignored).
    n_samples : int, optional
        Rollouts per ``ask`` (default ``max(10, 2 floor(4 + 3 ln M))``: twice CMA-ES' rule).
    seed : int or numpy.random.Generator, optional
        Seed of the sampling generator.
    h : float
        PI2 temperature.
    xi, bad_fraction, good_fraction, epsilon_good : float
        Dual REPS: KL(pi||p_bad,k) >= xi (>= 0) for ``n_clusters`` k-means clusters of
        the ``bad_fraction`` (in (0, 1)) worst rollouts and (if ``good_fraction`` in
        (0, 1) is given, then with ``epsilon_good`` > 0; without it epsilon_good is
        unused) KL(pi||p_good) <= epsilon_good over the best. Validated here; whether a
        fraction selects enough rollouts depends on the batch and is checked at ``tell``.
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
        if self.update == "kl_bounded" and self.method in ("pi2", "pi2_cma"):
            raise InvalidInputError(
                "update", "'ml' with method 'pi2' or 'pi2_cma' (their own M-steps: PI-BB "
                "moves the mean only, PI2-CMA takes the covariance around the old mean; "
                "update='kl_bounded' is the REPS family's M-step, for methods 'reps' and "
                "'dual_reps'); choices: 'ml', 'kl_bounded'", repr(update))
        if kl_bound is not None and self.update != "kl_bounded":
            raise InvalidInputError("kl_bound", "None unless update='kl_bounded' (it bounds "
                                    "that M-step only)", f"{kl_bound!r} with update="
                                    f"{self.update!r}")
        self.kl_bound = self.epsilon if kl_bound is None else check_range(
            "kl_bound", kl_bound, 0.0, None, low_open=True)
        default_n = max(10, 2 * int(4 + 3 * np.log(m)))
        self.n_samples = default_n if n_samples is None else check_int("n_samples", n_samples,
                                                                        2)
        self.xi = check_range("xi", xi, 0.0, None)
        self.h = check_range("h", h, 0.0, None, low_open=True)
        self.n_clusters = check_int("n_clusters", n_clusters, 1)
        self.bad_fraction = check_range("bad_fraction", bad_fraction, 0.0, 1.0,
                                        low_open=True, high_open=True)
        self.good_fraction = None if good_fraction is None else check_range(
            "good_fraction", good_fraction, 0.0, 1.0, low_open=True, high_open=True)
        self.epsilon_good = None if epsilon_good is None else check_range(
            "epsilon_good", epsilon_good, 0.0, None, low_open=True)
        if self.good_fraction is not None and self.epsilon_good is None:
            raise InvalidInputError("epsilon_good", "a bound > 0 with good_fraction (the "
                                    "attractive constraint needs both)", "None")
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
        old_mean, old_cov = self._mean, self._cov
        buffer = self._buffer.add(theta, r, old_mean, old_cov)
        if self.reuse > 1 and len(buffer.batches) > 1:
            pool_t, pool_r = buffer.params, buffer.returns
            iw: FloatArray | None = buffer.importance_weights(old_mean, old_cov).weights
        else:
            pool_t, pool_r, iw = theta, r, None
        eta = float("nan")
        status = "pi2"
        pi2 = self.method in ("pi2", "pi2_cma")
        if pi2:
            res = pi2_weights(-pool_r, self.h)
            p = res.weights if iw is None else res.weights * iw / np.sum(res.weights * iw)
            # KL of the weights used to the base q = W / sum W (uniform without reuse),
            # as the REPS records define it
            skl = sample_kl(p, check_log_base(iw, pool_r.shape[0]))
        else:
            p, eta, skl, status = self._reps_weights(pool_t, pool_r, iw, old_mean, old_cov)
        if carries_one_rollout(p):
            # all weight on one rollout (a single rollout told, or a greedy REPS dual):
            # no Gaussian can be fitted (PI2-CMA's covariance around the old mean would
            # be rank one); keep the distribution, as the contextual optimizer does
            upd = GaussianUpdate(self.mean, self.cov, 0.0, 0.0,
                                 gaussian_entropy(old_cov), 0.0, False, 1.0)
            status = "skipped_single_weight"
        elif pi2:
            if self.method == "pi2_cma":
                new_mean, new_cov = pi2_cma_update(pool_t, p, old_mean)
            else:
                new_mean, new_cov = p @ pool_t, old_cov
            upd = self._report(new_mean, new_cov, old_mean, old_cov, p)
        else:
            if self.update == "kl_bounded":
                upd = kl_bounded_update(pool_t, p, old_mean, old_cov, self.kl_bound)
            else:
                upd = weighted_ml_update(pool_t, p, old_mean, old_cov)
        iteration = len(self._history) + 1
        msg = collapse_message(upd.entropy, self._entropy0, m, self.collapse_ratio, iteration)
        i_best = int(np.argmax(r))
        best = max(self._best, float(r[i_best]))
        rec = UpdateRecord(
            iteration=iteration, n_rollouts=pool_t.shape[0],
            mean_return=float(np.mean(r)), max_return=float(np.max(r)),
            best_return=best, eta=eta, sample_kl=skl, gaussian_kl=upd.kl,
            gaussian_kl_reverse=upd.kl_reverse, entropy=upd.entropy,
            effective_sample_size=upd.effective_sample_size, status=status,
            collapsed=msg is not None,
        )
        if msg is not None and not self.collapsed:
            announce_collapse(msg, self.on_collapse, iteration, upd, rec)  # may raise
        # commit: nothing above changed the optimizer
        if r[i_best] > self._best:
            self._best = float(r[i_best])
            self._best_params = theta[i_best].copy()
            freeze(self._best_params)
        self._buffer = buffer
        self._mean = np.array(upd.mean)
        self._cov = np.array(upd.cov)
        self.collapsed = self.collapsed or msg is not None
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


def collapse_message(entropy: float, entropy0: float, m: int, ratio: float,
                     iteration: int) -> str | None:
    """A message if the geometric-mean std ``exp((H - H0) / M)`` fell below ``ratio``
    (entropy collapse), else None. No side effects."""
    if (entropy - entropy0) / m >= float(np.log(ratio)):
        return None
    return (f"entropy collapse: geometric-mean std is {np.exp((entropy - entropy0) / m):.2e}"
            f" of its initial value (threshold {ratio:g}) after {iteration} updates")


def announce_collapse(message: str, mode: str, iteration: int, update: Any,
                      record: Any) -> None:
    """Warn, raise :class:`EntropyCollapseError` (keeping the proposed ``update`` and
    ``record``) or stay silent per ``mode`` ("warn", "raise", "ignore")."""
    if mode == "raise":
        raise EntropyCollapseError(message, iteration, update=update, record=record)
    if mode == "warn":
        warnings.warn(message, EntropyCollapseWarning, stacklevel=3)
