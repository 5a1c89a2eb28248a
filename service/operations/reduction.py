"""Dimensionality-reduction operations: ``fit_reduced_promp`` and ``fit_joint_space_promp``.

Both fit by the weighted EM of math.md ("Dimensionality reduction"): the parameter-space
form ``y_t = Phi_t^T Omega v`` (Omega (d N_f, M_f)) and the joint-space form
``y_t = Omega Phi_t^T v`` (Omega (d, r)). The reply's ProMP carries the projection, so
every ProMP operation (conditioning, trajectories, constrained conditioning) takes it.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from promplan.service.operations import Context, Operation
from promplan.service.operations.promp import ProMPModel, model_from_promp
from promplan.service.schemas import Flag, Integer, Matrix, Model, Real, Vector
from promplan.solvers.reduction import fit_joint_space_promp, fit_reduced_promp

__all__ = ["ReducedFitReply", "ReducedFitRequest"]


class ReducedFitRequest(Model):
    """Demonstrations ``demos`` (each (n_j, d)), ``n_latent`` (M_f, or r for the joint-space
    form), ``n_basis`` per DoF, optional per-demo ``weights (N,)`` d_j >= 0, ``duration``
    [s], EM ``max_iter`` and relative tolerance ``tol``."""

    demos: list[Matrix] = Field(min_length=1, max_length=100_000)
    n_latent: Integer = Field(ge=1, le=10_000)
    n_basis: Integer = Field(default=20, ge=1, le=1_000)
    weights: Vector | None = None
    duration: Real = Field(default=1.0, gt=0)
    max_iter: Integer = Field(default=500, ge=1, le=100_000)
    tol: Real = Field(default=1e-7, gt=0, lt=1)


class ReducedFitReply(Model):
    """The reduced ProMP (``projection`` = Omega), ``omega`` as fitted ((d N_f, M_f) or
    (d, r)), the weighted log-likelihood trace, iterations and convergence."""

    promp: ProMPModel
    omega: Matrix
    kind: Literal["parameter", "joint"]
    log_likelihood: list[float]
    n_iter: Integer
    converged: Flag


def _reply(result: Any, kind: Literal["parameter", "joint"]) -> ReducedFitReply:
    return ReducedFitReply(promp=model_from_promp(result.promp), omega=result.omega, kind=kind,
                           log_likelihood=[float(v) for v in result.log_likelihood],
                           n_iter=int(result.n_iter), converged=bool(result.converged))


def fit_parameter_space(request: ReducedFitRequest, context: Context) -> ReducedFitReply:
    """Weighted EM in the weight space (seed A.4 to A.11, corrected)."""
    context.check_deadline("fit_reduced_promp")
    result = fit_reduced_promp(list(request.demos), request.n_latent, basis=request.n_basis,
                               weights=request.weights, duration=request.duration,
                               max_iter=request.max_iter, tol=request.tol,
                               deadline=context.solver_deadline)
    return _reply(result, "parameter")


def fit_joint_space(request: ReducedFitRequest, context: Context) -> ReducedFitReply:
    """Weighted EM of the joint-space (synergy) form."""
    context.check_deadline("fit_joint_space_promp")
    result = fit_joint_space_promp(list(request.demos), request.n_latent,
                                   basis=request.n_basis, weights=request.weights,
                                   duration=request.duration, max_iter=request.max_iter,
                                   tol=request.tol, deadline=context.solver_deadline)
    return _reply(result, "joint")


OPERATIONS = (
    Operation("fit_reduced_promp", "fit a latent (parameter-space) ProMP by the weighted EM",
              ReducedFitRequest, ReducedFitReply, fit_parameter_space),
    Operation("fit_joint_space_promp", "fit a joint-space (synergy) ProMP by the weighted EM",
              ReducedFitRequest, ReducedFitReply, fit_joint_space),
)
