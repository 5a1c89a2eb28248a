"""Contextual ProMP operations: ``fit_contextual_promp`` and ``condition_contextual_promp``.

A contextual ProMP is the joint Gaussian of the ProMP parameters v and a context s
(math.md, "Contextual ProMP"; :mod:`promplan.solvers.contextual_promp`). Its wire form
(:class:`ContextualProMPModel`) is ``ContextualProMP.to_dict`` with array fields, so a
fitted model comes back in one call and can be conditioned on new contexts (a goal, an
obstacle position) in later ones. Conditioning on a context gives an ordinary ProMP,
optionally conditioned further on via-points in the same request; for limits and
clearance, pass that ProMP to ``condition_constrained``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from promplan.service.operations import Context, Operation
from promplan.service.operations.promp import (
    ConditionPrompReply,
    ObservationModel,
    ProMPModel,
    check_fit_size,
    check_output_size,
    condition_reply,
    conditioning_cost,
    model_from_promp,
    observations_from_models,
    promp_from_model,
    under_field,
)
from promplan.service.schemas import Integer, Matrix, Model, Real, RecordVersion, Vector
from promplan.solvers.contextual_promp import ContextualProMP, fit_contextual_promp

__all__ = [
    "ConditionContextualRequest",
    "ContextualFitReply",
    "ContextualFitRequest",
    "ContextualProMPModel",
    "contextual_from_model",
    "model_from_contextual",
]


class ContextualProMPModel(Model):
    """A contextual ProMP on the wire (``ContextualProMP.to_dict`` with arrays).

    Shapes: ``context_mean (c,)``, ``context_cov (c, c)``, ``cross_cov (M, c)`` with M
    the parameters of ``promp``.
    """

    type: Literal["promplan.contextual_promp"] = Field(
        default="promplan.contextual_promp", description="record tag (optional)")
    version: RecordVersion = Field(default=1, description="record version (optional)")
    promp: ProMPModel
    context_mean: Vector
    context_cov: Matrix
    cross_cov: Matrix


def contextual_from_model(m: ContextualProMPModel, field: str = "model") -> ContextualProMP:
    """The library contextual ProMP of a wire model (validated by its constructor; its
    errors name the argument under ``field``)."""
    promp = promp_from_model(m.promp, field=f"{field}.promp")
    with under_field(field):
        return ContextualProMP(promp, m.context_mean, m.context_cov, m.cross_cov)


def model_from_contextual(c: ContextualProMP) -> ContextualProMPModel:
    """The wire model of a library contextual ProMP."""
    return ContextualProMPModel(promp=model_from_promp(c.promp), context_mean=c.context_mean,
                                context_cov=c.context_cov, cross_cov=c.cross_cov)


class ContextualFitRequest(Model):
    """Demonstrations ``demos`` (each (n_j, d)) paired with ``contexts`` ((N, c), or
    (N,) for a scalar context); ``n_basis`` per DoF, optional per-demo ``weights (N,)``,
    ``duration`` [s], the weight ridge and covariance floor as for ``fit_promp``, and
    ``context_reg`` the relative ridge on the context covariance."""

    demos: list[Matrix] = Field(min_length=1, max_length=100_000)
    contexts: Matrix | Vector
    n_basis: Integer = Field(default=20, ge=1, le=1_000)
    weights: Vector | None = None
    duration: Real = Field(default=1.0, gt=0)
    ridge: Real = Field(default=1e-8, ge=0)
    cov_floor: Real = Field(default=1e-6, gt=0, lt=1)
    context_reg: Real = Field(default=1e-6, ge=0)


class ContextualFitReply(Model):
    """The fitted contextual ProMP and its gain ``K (M, c)`` = d mu_v / d s."""

    model: ContextualProMPModel
    gain: Matrix


def fit(request: ContextualFitRequest, context: Context) -> ContextualFitReply:
    """Fit p(v, s) by per-demo ridge and weighted ML (math.md, contextual ProMP)."""
    check_fit_size(request.demos, request.n_basis)
    context.check_deadline("fit_contextual_promp")
    result = fit_contextual_promp(list(request.demos), request.contexts, request.n_basis,
                                  weights=request.weights, duration=request.duration,
                                  ridge=request.ridge, cov_floor=request.cov_floor,
                                  context_reg=request.context_reg)
    return ContextualFitReply(model=model_from_contextual(result.model),
                              gain=result.model.gain())


class ConditionContextualRequest(Model):
    """Condition ``model`` on the context ``context (c,)``, then on ``observations``
    (optional via-points, as in ``condition_promp``); with ``n_steps`` > 0 the reply also
    holds the mean and standard deviation on ``linspace(0, 1, n_steps)``."""

    model: ContextualProMPModel
    context: Vector
    observations: list[ObservationModel] = Field(default_factory=list, max_length=10_000)
    n_steps: Integer = Field(default=0, ge=0, le=100_000)


def _condition_cost(request: ConditionContextualRequest) -> float:
    k = sum(int(o.value.shape[0]) for o in request.observations)
    n_context = int(request.context.shape[0])
    n_params = int(request.model.promp.mean.shape[0])
    return conditioning_cost(request.model.promp, k + n_context, request.n_steps) + float(
        n_context**3 + n_context * n_params**2)


def condition(request: ConditionContextualRequest,
              context: Context) -> ConditionPrompReply:
    """p(v | s) of a contextual ProMP, then exact or noisy via-points (math.md)."""
    check_output_size("n_steps", request.n_steps * request.model.promp.n_dofs)
    model = contextual_from_model(request.model)
    context.check_deadline("condition_contextual_promp")
    promp = model.condition_context(request.context)
    if not request.observations:
        return condition_reply(promp, [], 0.0, request.n_steps)
    result = promp.condition(observations_from_models(request.observations,
                                                      "observations"))
    return condition_reply(result.promp, result.residuals, result.jitter, request.n_steps)


OPERATIONS = (
    Operation("fit_contextual_promp",
              "fit a contextual ProMP p(w, s) to demonstrations paired with contexts",
              ContextualFitRequest, ContextualFitReply, fit),
    Operation("condition_contextual_promp",
              "the ProMP of a new context (then optional via-points)",
              ConditionContextualRequest, ConditionPrompReply, condition, light=True,
              cost=_condition_cost),
)
