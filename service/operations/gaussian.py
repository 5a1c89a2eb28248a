"""``condition_gaussian``: condition a Gaussian on a linear observation (math.md, Gaussian
conditioning), the primitive under every ProMP conditioning."""

from __future__ import annotations

import numpy as np

from promplan.service.operations import Context, Operation
from promplan.service.schemas import Matrix, Model, Vector
from promplan.solvers.gaussian import condition_gaussian
from promplan.validation import as_array, check_covariance

__all__ = ["ConditionGaussianReply", "ConditionGaussianRequest", "condition"]


class ConditionGaussianRequest(Model):
    """Prior ``N(mean, cov)`` observed through ``y = H x + e``, ``e ~ N(0, noise_cov)``.

    Shapes: ``mean (n,)``, ``cov (n, n)``, ``H (m, n)``, ``y (m,)``, ``noise_cov (m, m)``
    (omitted: exact conditioning).
    """

    mean: Vector
    cov: Matrix
    H: Matrix
    y: Vector
    noise_cov: Matrix | None = None


class ConditionGaussianReply(Model):
    """Posterior ``N(mean, cov)``, the residual ``y - H mean_post`` and the jitter used."""

    mean: Vector
    cov: Matrix
    residual: Vector
    jitter: float


def condition(request: ConditionGaussianRequest, context: Context) -> ConditionGaussianReply:
    """Condition the prior on the observation (validated shapes, Cholesky solve)."""
    sizes: dict[str, int] = {}
    mean = as_array("mean", request.mean, ("n",), sizes=sizes)
    cov = as_array("cov", request.cov, ("n", "n"), sizes=sizes)
    H = as_array("H", request.H, ("m", "n"), sizes=sizes)
    y = as_array("y", request.y, ("m",), sizes=sizes)
    noise = (np.zeros((sizes["m"], sizes["m"])) if request.noise_cov is None
             else as_array("noise_cov", request.noise_cov, ("m", "m"), sizes=sizes))
    check_covariance("cov", cov)
    check_covariance("noise_cov", noise)
    context.check_deadline("condition_gaussian")
    post = condition_gaussian(mean, cov, H, y, noise)
    return ConditionGaussianReply(mean=post.mean, cov=post.cov, residual=post.residual,
                                  jitter=float(post.jitter))


OPERATIONS = (
    Operation("condition_gaussian",
              "condition N(mean, cov) on y = H x + e (posterior mean, cov, residual)",
              ConditionGaussianRequest, ConditionGaussianReply, condition, light=True),
)
