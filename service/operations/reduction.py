"""Dimensionality-reduction operations: ``fit_reduced_promp`` and ``fit_joint_space_promp``.

Both fit by the weighted EM of math.md ("Dimensionality reduction"): the parameter-space
form ``y_t = Phi_t^T Omega v`` (Omega (d N_f, M_f)) and the joint-space form
``y_t = Omega Phi_t^T v`` (Omega (d, r)). The reply's ProMP carries the projection, so
every ProMP operation (conditioning, trajectories, constrained conditioning) takes it.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from promplan.service.errors import InvalidRequest
from promplan.service.operations import Context, Operation
from promplan.service.operations.promp import ProMPModel, model_from_promp
from promplan.service.schemas import (
    MAX_ARRAY_ELEMENTS,
    Flag,
    Integer,
    Matrix,
    Model,
    Real,
    Vector,
)
from promplan.solvers.reduction import fit_joint_space_promp, fit_reduced_promp

__all__ = ["ReducedFitReply", "ReducedFitRequest", "check_reply_size", "check_work_size",
           "reply_sizes"]


class ReducedFitRequest(Model):
    """Demonstrations ``demos`` (each (n_j, d)), ``n_latent`` (M_f, or r for the joint-space
    form), ``n_basis`` per DoF, optional per-demo ``weights (N,)`` d_j >= 0, ``duration``
    [s], EM ``max_iter`` and ``tol``: the EM stops when the weighted log-likelihood changes
    by at most ``tol`` nats per weighted observed value (``|dL| <= tol d sum_j d_j n_j``,
    invariant to scaling the weights or the data; 0 runs ``max_iter`` iterations)."""

    demos: list[Matrix] = Field(min_length=1, max_length=100_000)
    n_latent: Integer = Field(ge=1, le=10_000)
    n_basis: Integer = Field(default=20, ge=1, le=1_000)
    weights: Vector | None = None
    duration: Real = Field(default=1.0, gt=0)
    max_iter: Integer = Field(default=500, ge=1, le=100_000)
    tol: Real = Field(default=1e-7, ge=0, allow_inf_nan=False,
                      description="nats per weighted observed value (not relative)")


def reply_sizes(kind: Literal["parameter", "joint"], n_dofs: int, n_basis: int,
                n_latent: int) -> tuple[tuple[str, int], ...]:
    """The element count of every matrix of the reply, by its reply field.

    Parameter space (``M = n_latent``): ``promp.cov`` M^2, ``promp.projection`` and
    ``omega`` d N_f x M. Joint space (``q = r N_f``): ``promp.cov`` q^2,
    ``promp.projection`` d N_f x q, ``omega`` d x r. (Plus ``promp.noise_cov`` d^2, which
    the request's own demos already bound.)
    """
    n_w = n_dofs * n_basis
    if kind == "parameter":
        return (("promp.cov", n_latent * n_latent), ("promp.projection", n_w * n_latent),
                ("omega", n_w * n_latent))
    q = n_latent * n_basis
    return (("promp.cov", q * q), ("promp.projection", n_w * q), ("omega", n_dofs * n_latent))


def check_reply_size(kind: Literal["parameter", "joint"], request: ReducedFitRequest) -> None:
    """Refuse, before any work, a fit whose reply would hold an array over the limit.

    The error names the request field to lower: ``params.n_latent`` when the latent
    size is above 1 and a latent size of 1 would fit that array, else ``params.n_basis``.
    """
    d = int(request.demos[0].shape[1])
    sizes = reply_sizes(kind, d, request.n_basis, request.n_latent)
    at_one = dict(reply_sizes(kind, d, request.n_basis, 1))
    for name, n in sizes:
        if n > MAX_ARRAY_ELEMENTS:
            field = ("n_latent" if request.n_latent > 1 and at_one[name] <= MAX_ARRAY_ELEMENTS
                     else "n_basis")
            raise InvalidRequest(
                f"the reply's {name} would hold {n} elements (d = {d}, n_basis = "
                f"{request.n_basis}, n_latent = {request.n_latent}), over the limit "
                f"{MAX_ARRAY_ELEMENTS}: lower {field}", field=f"params.{field}")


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


def check_work_size(request: ReducedFitRequest) -> None:
    """Refuse, before any work, a parameter-space fit whose start would form a weight
    covariance ``(d N_f)^2`` over the array limit (its PCA start fits the full ProMP
    first), naming ``params.n_basis``."""
    n_w = int(request.demos[0].shape[1]) * request.n_basis
    if n_w * n_w > MAX_ARRAY_ELEMENTS:
        raise InvalidRequest(
            f"the fit's start forms the (d N_f)^2 weight covariance of {n_w * n_w} "
            f"elements (d N_f = {n_w}), over the limit {MAX_ARRAY_ELEMENTS}: lower n_basis",
            field="params.n_basis")


def fit_parameter_space(request: ReducedFitRequest, context: Context) -> ReducedFitReply:
    """Weighted EM in the weight space (seed A.4 to A.11, corrected)."""
    check_reply_size("parameter", request)
    check_work_size(request)
    context.check_deadline("fit_reduced_promp")
    result = fit_reduced_promp(list(request.demos), request.n_latent, basis=request.n_basis,
                               weights=request.weights, duration=request.duration,
                               max_iter=request.max_iter, tol=request.tol,
                               deadline=context.solver_deadline)
    return _reply(result, "parameter")


def fit_joint_space(request: ReducedFitRequest, context: Context) -> ReducedFitReply:
    """Weighted EM of the joint-space (synergy) form."""
    check_reply_size("joint", request)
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
