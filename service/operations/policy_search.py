"""Policy-search operations: ``reps``, ``contextual_reps``, ``dual_reps``, ``pi2``.

Each solves a dual (math.md policy search): returns in, normalised rollout weights,
temperature and realised KL out. An infinite temperature (flat returns) is sent as
``null``: JSON has no infinity.

They are light operations (answered on the server's dispatch threads when small), each
with a cost estimate (``Operation.cost``, multiply-adds of a validated request): the
payload does not bound the work. Contextual REPS with quadratic features turns ``n_s``
context dimensions into ``n_s^2 / 2`` features (a 56 kB request of 100 contexts x 280
dimensions has 39,621 features: seconds of whitening), and the CasADi solver costs
microseconds per sample where the numeric one costs a fraction of one. A request over
``Limits.inline_cost`` goes to a worker process, where its deadline is enforced.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from promplan.service.operations import Context, Operation
from promplan.service.operations.promp import REPLY_ELEMENT_COST
from promplan.service.schemas import Integer, Matrix, Model, Real, Vector
from promplan.solvers.policy_search import (
    pi2_weights,
    solve_contextual_reps,
    solve_dual_reps,
    solve_reps,
)

__all__ = [
    "CASADI_SAMPLE_COST",
    "FEATURE_PASSES",
    "NEWTON_ITERATIONS",
    "SAMPLE_COST",
    "ContextualRepsRequest",
    "DualRepsRequest",
    "Pi2Reply",
    "Pi2Request",
    "RepsReply",
    "RepsRequest",
    "contextual_reps_cost",
    "feature_count",
]


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


class RepsRequest(Model):
    """Episodic REPS: ``returns (N,)`` (higher is better), KL bound ``epsilon`` [nats],
    optional ``importance_weights (N,)`` of reused rollouts, ``solver``."""

    returns: Vector
    epsilon: Real = Field(gt=0)
    importance_weights: Vector | None = None
    solver: Literal["numeric", "casadi"] = "numeric"


class RepsReply(Model):
    """Weights ``(N,)`` summing to 1, temperature ``eta`` (null = infinite), realised
    ``sample_kl`` [nats], solver status and effective sample size."""

    weights: Vector
    eta: Real | None
    sample_kl: Real
    status: str
    iterations: Integer
    effective_sample_size: Real


def reps(request: RepsRequest, context: Context) -> RepsReply:
    """Solve the episodic REPS dual."""
    context.check_deadline("reps")
    r = solve_reps(request.returns, request.epsilon,
                   importance_weights=request.importance_weights, solver=request.solver)
    return RepsReply(weights=r.weights, eta=_finite(r.eta), sample_kl=float(r.sample_kl),
                     status=r.status, iterations=int(r.iterations),
                     effective_sample_size=float(r.effective_sample_size))


class ContextualRepsRequest(Model):
    """Contextual REPS: ``returns (N,)``, ``contexts (N, n_s)``, ``epsilon`` [nats],
    ``features`` "linear" or "quadratic" (or "precomputed": ``contexts`` are features)."""

    returns: Vector
    contexts: Matrix
    epsilon: Real = Field(gt=0)
    features: Literal["linear", "quadratic", "precomputed"] = "linear"
    importance_weights: Vector | None = None
    solver: Literal["numeric", "casadi"] = "numeric"


class ContextualRepsReply(RepsReply):
    """REPS reply plus the value-function parameters ``theta`` (n_features,)."""

    theta: Vector


def contextual_reps(request: ContextualRepsRequest, context: Context) -> ContextualRepsReply:
    """Solve the contextual REPS dual."""
    context.check_deadline("contextual_reps")
    r = solve_contextual_reps(request.returns, request.contexts, request.epsilon,
                              features=request.features,
                              importance_weights=request.importance_weights,
                              solver=request.solver)
    return ContextualRepsReply(weights=r.weights, eta=_finite(r.eta), theta=r.theta,
                               sample_kl=float(r.sample_kl), status=r.status,
                               iterations=int(r.iterations),
                               effective_sample_size=float(r.effective_sample_size))


class DualRepsRequest(Model):
    """Dual REPS: ``returns (N,)``, ``epsilon``, ``log_ratio_bad (N,)`` with bound ``xi``
    (stay at least xi nats from the bad distribution), optional good-distribution term."""

    returns: Vector
    epsilon: Real = Field(gt=0)
    log_ratio_bad: Vector
    xi: Real
    log_ratio_good: Vector | None = None
    epsilon_good: Real | None = Field(default=None, gt=0)
    importance_weights: Vector | None = None
    solver: Literal["numeric", "casadi"] = "numeric"


class DualRepsReply(RepsReply):
    """REPS reply plus the multipliers ``lam`` and ``kappa`` and the realised KLs
    (``kl_good`` null without a good-distribution term)."""

    lam: Real
    kappa: Real
    kl_bad: Real
    kl_good: Real | None
    active: list[str]


def dual_reps(request: DualRepsRequest, context: Context) -> DualRepsReply:
    """Solve the Dual REPS dual."""
    context.check_deadline("dual_reps")
    r = solve_dual_reps(request.returns, request.epsilon, request.log_ratio_bad, request.xi,
                        log_ratio_good=request.log_ratio_good,
                        epsilon_good=request.epsilon_good,
                        importance_weights=request.importance_weights, solver=request.solver)
    return DualRepsReply(weights=r.weights, eta=_finite(r.eta), lam=float(r.lam),
                         kappa=float(r.kappa), kl_bad=float(r.kl_bad),
                         kl_good=_finite(r.kl_good), active=list(r.active),
                         sample_kl=float(r.sample_kl), status=r.status,
                         iterations=int(r.iterations),
                         effective_sample_size=float(r.effective_sample_size))


class Pi2Request(Model):
    """PI2 / PI-BB: ``costs (N,)`` (lower is better) at temperature ``h`` > 0."""

    costs: Vector
    h: Real = Field(default=10.0, gt=0)


class Pi2Reply(Model):
    """Weights ``(N,)``, the temperature and the realised KL to uniform [nats]."""

    weights: Vector
    h: Real
    sample_kl: Real
    effective_sample_size: Real


def pi2(request: Pi2Request, context: Context) -> Pi2Reply:
    """PI2 weights of the costs."""
    context.check_deadline("pi2")
    r = pi2_weights(request.costs, request.h)
    return Pi2Reply(weights=r.weights, h=float(r.h), sample_kl=float(r.sample_kl),
                    effective_sample_size=float(r.effective_sample_size))


#: Multiply-add equivalents per sample of one numeric dual solve (REPS, Dual REPS, PI2):
#: a few passes over the returns per Newton or bisection step, 5-20 steps (REPS of
#: 16,000 returns: 1.8 ms, Dual REPS with both terms: 8 ms, PI2: 0.6 ms).
SAMPLE_COST = 200.0
#: The same for the CasADi (IPOPT) solver: its expression graph and interior-point
#: iterations cost about 3 us a sample (REPS of 16,000 returns: 50 ms).
CASADI_SAMPLE_COST = 1e4
#: Passes over the ``(N, k)`` feature matrix of contextual REPS outside the BLAS calls
#: (building, power-of-two scaling, centring, spreads, the whitening's copies).
FEATURE_PASSES = 20
#: Newton iterations of the contextual dual the estimate counts (5-10 measured; the
#: rarer robust path is bounded by the worker's deadline guard).
NEWTON_ITERATIONS = 10


def feature_count(n_contexts: int, features: str) -> int:
    """Number of features ``k`` of ``n_contexts`` (n_s) context dimensions: ``1 + n_s``
    (linear), ``1 + n_s + n_s (n_s + 1) / 2`` (quadratic), ``n_s`` (precomputed)."""
    if features == "precomputed":
        return n_contexts
    quadratic = n_contexts * (n_contexts + 1) // 2 if features == "quadratic" else 0
    return 1 + n_contexts + quadratic


def _sample_cost(n: int, solver: str, terms: int = 1) -> float:
    per_sample = CASADI_SAMPLE_COST if solver == "casadi" else SAMPLE_COST
    return float(n * (terms * per_sample + REPLY_ELEMENT_COST))


def _reps_cost(request: RepsRequest) -> float:
    """Multiply-adds of an episodic REPS request: :data:`SAMPLE_COST` (or
    :data:`CASADI_SAMPLE_COST`) and one reply element per return."""
    return _sample_cost(int(request.returns.shape[0]), request.solver)


#: Multiply-add equivalents counted for Dual REPS's primal path (IPOPT on the weights
#: when the dual has no valid KKT point, e.g. a slack KL(p||q) bound beside an active
#: repulsion): 3-60 ms typically, up to 0.5 s on an infeasible problem, whatever N. It
#: cannot be told in advance, so every Dual REPS request is costed with it (above
#: ``Limits.inline_cost``): it runs on a worker, where its deadline is enforced.
DUAL_REPS_PRIMAL_COST = 2.5e8


def _dual_reps_cost(request: DualRepsRequest) -> float:
    """:func:`_reps_cost` per KL term (the REPS bound, the bad and the good distribution),
    plus :data:`DUAL_REPS_PRIMAL_COST`."""
    terms = 2 if request.log_ratio_good is None else 3
    return (_sample_cost(int(request.returns.shape[0]), request.solver, terms)
            + DUAL_REPS_PRIMAL_COST)


def _pi2_cost(request: Pi2Request) -> float:
    """Multiply-adds of PI2 weights: one softmax pass and one reply element per cost."""
    return _sample_cost(int(request.costs.shape[0]), "numeric")


def contextual_reps_cost(n_samples: int, n_contexts: int, features: str,
                         solver: str = "numeric") -> float:
    """Multiply-adds of contextual REPS of ``n_samples`` (N) contexts of ``n_contexts``
    (n_s) dimensions, with ``k`` features (:func:`feature_count`) and ``r = min(N, k)``
    (the most directions the whitening keeps):

    - ``N k (3 r + FEATURE_PASSES)``: build and whiten the ``(N, k)`` features (their
      SVD, ``2 N k r``, and the product mapping them to the whitened basis, ``N k r``);
    - ``NEWTON_ITERATIONS (N r^2 + r^3)``: the Newton steps' Hessians and solves;
    - with CasADi, :data:`CASADI_SAMPLE_COST` per sample for each of the ``r + 1``
      unknowns;
    - the reply's ``N + k`` elements (weights, ``theta``) at ``REPLY_ELEMENT_COST``.

    Quadratic features make ``k`` grow as ``n_s^2 / 2``, so the work of a payload of
    ``N n_s`` numbers grows as ``N^2 n_s^2`` (``N <= k``) or ``N n_s^4``."""
    n = n_samples
    k = feature_count(n_contexts, features)
    r = min(n, k)
    work = float(n * k * (3 * r + FEATURE_PASSES) + NEWTON_ITERATIONS * (n * r * r + r**3))
    if solver == "casadi":
        work += CASADI_SAMPLE_COST * n * (r + 1)
    return float(work + REPLY_ELEMENT_COST * (n + k))


def _contextual_reps_cost(request: ContextualRepsRequest) -> float:
    n, n_contexts = (int(x) for x in request.contexts.shape)
    return contextual_reps_cost(n, n_contexts, request.features, request.solver)


OPERATIONS = (
    Operation("reps", "episodic REPS dual: returns -> weights, eta, KL",
              RepsRequest, RepsReply, reps, light=True, cost=_reps_cost),
    Operation("contextual_reps", "contextual REPS dual: returns, contexts -> weights, eta, KL",
              ContextualRepsRequest, ContextualRepsReply, contextual_reps, light=True,
              cost=_contextual_reps_cost),
    Operation("dual_reps", "Dual REPS: REPS that also keeps away from a bad distribution",
              DualRepsRequest, DualRepsReply, dual_reps, light=True, cost=_dual_reps_cost),
    Operation("pi2", "PI2 weights: costs -> weights, KL", Pi2Request, Pi2Reply, pi2,
              light=True, cost=_pi2_cost),
)
