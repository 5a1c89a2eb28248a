"""``condition_gaussian``: condition a Gaussian on a linear observation (math.md, Gaussian
conditioning), the primitive under every ProMP conditioning."""

from __future__ import annotations

import numpy as np

from promplan.service.operations import Context, Operation
from promplan.service.operations.promp import REPLY_ELEMENT_COST
from promplan.service.schemas import Matrix, Model, Real, Vector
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
    jitter: Real


def condition(request: ConditionGaussianRequest, context: Context) -> ConditionGaussianReply:
    """Condition the prior on the observation (validated shapes, Cholesky solve)."""
    sizes: dict[str, int] = {}
    mean = as_array("mean", request.mean, ("n",), sizes=sizes)
    cov = as_array("cov", request.cov, ("n", "n"), sizes=sizes)
    H = as_array("H", request.H, ("m", "n"), sizes=sizes)
    y = as_array("y", request.y, ("m",), sizes=sizes)
    noise = (np.zeros((sizes["m"], sizes["m"])) if request.noise_cov is None
             else as_array("noise_cov", request.noise_cov, ("m", "m"), sizes=sizes))
    context.check_deadline("condition_gaussian")
    # round-off is judged on the scale of the mean and of x = y / H too: a posterior
    # whose every direction was observed exactly is round-off throughout
    h_max = float(np.max(np.abs(H), initial=0.0))
    y_max = float(np.max(np.abs(y), initial=0.0))
    m_max = float(np.max(np.abs(mean), initial=0.0))
    x_max = y_max / h_max if h_max > 0 else 0.0  # (products: a float ** 2 overflow raises)
    scale = m_max * m_max + x_max * x_max
    check_covariance("cov", cov, atol=1e-10 * scale)
    check_covariance("noise_cov", noise)
    post = condition_gaussian(mean, cov, H, y, noise)
    return ConditionGaussianReply(mean=post.mean, cov=post.cov, residual=post.residual,
                                  jitter=float(post.jitter))


def _cost(request: ConditionGaussianRequest) -> float:
    """Multiply-adds: the covariance checks (``n^3 / 3 + m^3 / 3``), ``H Sigma`` and the
    innovation ``S`` (``m n^2 + m^2 n``), its Cholesky and solves (``m^3 + m^2 n``), the
    posterior (``m n^2``), and the reply's ``n^2 + n + m`` elements."""
    n = int(request.mean.shape[0])
    m = int(request.y.shape[0])
    work = n**3 + 2 * m**3 + 2 * m * n * n + 2 * m * m * n
    return float(work + REPLY_ELEMENT_COST * (n * n + n + m))


OPERATIONS = (
    Operation("condition_gaussian",
              "condition N(mean, cov) on y = H x + e (posterior mean, cov, residual)",
              ConditionGaussianRequest, ConditionGaussianReply, condition, light=True,
              cost=_cost),
)
