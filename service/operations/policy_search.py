"""Policy-search operations: ``reps``, ``contextual_reps``, ``dual_reps``, ``pi2``.

Each solves a dual (math.md policy search): returns in, normalised rollout weights,
temperature and realised KL out. An infinite temperature (flat returns) is sent as
``null``: JSON has no infinity.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from promplan.service.operations import Context, Operation
from promplan.service.schemas import Integer, Matrix, Model, Real, Vector
from promplan.solvers.policy_search import (
    pi2_weights,
    solve_contextual_reps,
    solve_dual_reps,
    solve_reps,
)

__all__ = [
    "ContextualRepsRequest",
    "DualRepsRequest",
    "Pi2Reply",
    "Pi2Request",
    "RepsReply",
    "RepsRequest",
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


OPERATIONS = (
    Operation("reps", "episodic REPS dual: returns -> weights, eta, KL",
              RepsRequest, RepsReply, reps, light=True),
    Operation("contextual_reps", "contextual REPS dual: returns, contexts -> weights, eta, KL",
              ContextualRepsRequest, ContextualRepsReply, contextual_reps, light=True),
    Operation("dual_reps", "Dual REPS: REPS that also keeps away from a bad distribution",
              DualRepsRequest, DualRepsReply, dual_reps, light=True),
    Operation("pi2", "PI2 weights: costs -> weights, KL", Pi2Request, Pi2Reply, pi2, light=True),
)
