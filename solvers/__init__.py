"""promplan.solvers: the math of movement primitives (no Zenoh, no robot).

Modules mirror the math: ``basis`` (phase and Gaussian basis), ``linalg``
(Cholesky-based helpers), ``gaussian`` (Gaussian conditioning), and the primitives,
reduction, policy search and constrained conditioning subpackages.
"""

from promplan.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "basis": ("GaussianBasis",),
    "gaussian": ("GaussianPosterior", "condition_gaussian"),
    "promp": ("ConditionResult", "FitResult", "Observation", "ProMP", "fit_promp"),
    "dmp": ("DMP", "DMPRollout", "Coupling"),
    "contextual_promp": ("ContextualFitResult", "ContextualProMP", "fit_contextual_promp"),
    "reduction": ("DMPPCAResult", "LatentSizeError", "ReducedDMP", "ReducedFit",
                  "compute_log_likelihood", "fit_dmp_pca", "fit_joint_space_promp",
                  "fit_reduced_promp", "select_latent_size_em", "select_latent_size_pca"),
    "policy_search": ("ContextualPolicySearchOptimizer", "ContextualRepsResult",
                      "DualRepsResult", "LinearGaussianPolicy", "Pi2Result",
                      "PolicySearchOptimizer", "RepsResult", "contextual_reps_dual",
                      "dual_reps_dual", "fit_linear_gaussian_policy", "kl_bounded_update",
                      "latent_em_update", "linear_features", "pi2_cma_update",
                      "pi2_weights", "quadratic_features", "reps_dual", "solve_contextual_reps",
                      "solve_dual_reps", "solve_reps", "weighted_ml_update"),
    "constrained": ("ConstrainedResult", "JointLimits", "PointClearance", "QPOptions",
                    "SQPOptions", "TaskViaPoint", "Wall", "condition_constrained",
                    "condition_contextual_constrained", "estimate_violation_rate",
                    "kappa_from_alpha"),
})
