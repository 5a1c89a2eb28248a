"""Policy search by re-weighting: REPS, contextual REPS, Dual REPS, PI2 (math.md).

Public API (see docs/policy_search.md):

- duals and weights: :func:`solve_reps`, :func:`solve_contextual_reps`,
  :func:`solve_dual_reps`, :func:`pi2_weights` (+ the dual functions themselves and
  the CasADi formulations in :mod:`.casadi_duals`);
- updates: :func:`weighted_ml_update`, :func:`kl_bounded_update`,
  :func:`fit_linear_gaussian_policy`, :func:`pi2_cma_update`, :func:`latent_em_update`;
- reuse: :class:`RolloutBuffer`, :func:`mixture_importance_weights`;
- the ask/tell :class:`PolicySearchOptimizer` and
  :class:`ContextualPolicySearchOptimizer` (contextual REPS, linear-Gaussian policy).
"""

from promplan.solvers.policy_search._common import gaussian_logpdf
from promplan.solvers.policy_search.contextual_optimizer import (
    ContextualPolicySearchOptimizer,
    ContextualUpdateRecord,
)
from promplan.solvers.policy_search.contextual_reps import (
    ContextualRepsResult,
    contextual_reps_dual,
    linear_features,
    quadratic_features,
    solve_contextual_reps,
)
from promplan.solvers.policy_search.dual_reps import (
    DualRepsResult,
    dual_reps_dual,
    dual_reps_log_ratios,
    solve_dual_reps,
)
from promplan.solvers.policy_search.importance import (
    ImportanceWeights,
    RolloutBatch,
    RolloutBuffer,
    mixture_importance_weights,
)
from promplan.solvers.policy_search.optimizer import (
    EntropyCollapseError,
    EntropyCollapseWarning,
    PolicySearchOptimizer,
    UpdateRecord,
)
from promplan.solvers.policy_search.pi2 import Pi2Result, pi2_cma_update, pi2_weights
from promplan.solvers.policy_search.reps import RepsResult, reps_dual, reps_weights, solve_reps
from promplan.solvers.policy_search.updates import (
    GaussianUpdate,
    LinearGaussianPolicy,
    fit_linear_gaussian_policy,
    gaussian_entropy,
    kl_bounded_update,
    latent_em_update,
    two_way_gaussian_kl,
    weighted_ml_update,
)

__all__ = [
    "ContextualPolicySearchOptimizer",
    "ContextualRepsResult",
    "ContextualUpdateRecord",
    "DualRepsResult",
    "EntropyCollapseError",
    "EntropyCollapseWarning",
    "GaussianUpdate",
    "ImportanceWeights",
    "LinearGaussianPolicy",
    "Pi2Result",
    "PolicySearchOptimizer",
    "RepsResult",
    "RolloutBatch",
    "RolloutBuffer",
    "UpdateRecord",
    "contextual_reps_dual",
    "dual_reps_dual",
    "dual_reps_log_ratios",
    "fit_linear_gaussian_policy",
    "gaussian_entropy",
    "gaussian_logpdf",
    "kl_bounded_update",
    "latent_em_update",
    "linear_features",
    "mixture_importance_weights",
    "pi2_cma_update",
    "pi2_weights",
    "quadratic_features",
    "reps_dual",
    "reps_weights",
    "solve_contextual_reps",
    "solve_dual_reps",
    "solve_reps",
    "two_way_gaussian_kl",
    "weighted_ml_update",
]
