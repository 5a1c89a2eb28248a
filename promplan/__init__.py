"""promplan: an optimization-centric planning service for movement primitives.

Subpackages
-----------
promplan.solvers
    The math: basis functions, ProMP, DMP, dimensionality reduction, policy search,
    constrained conditioning. Pure numpy/scipy/casadi/qpsolvers; no Zenoh.
promplan.geometry
    The robot's world: models, kinematics, CLIK, scenes, collision, MuJoCo validation.
promplan.service
    The Zenoh-exposed planning service (schemas, operations, workers, router).
promplan.clients
    The Python client, the batch runner and the ``promplan`` command line.
"""

from promplan.errors import (
    ConvergenceError,
    DeadlineReached,
    InvalidInputError,
    ModelError,
    NoSolutionFound,
    NotFittedError,
    PromplanError,
    SceneError,
    SolverError,
)

__version__ = "0.1.0"

__all__ = [
    "ConvergenceError",
    "DeadlineReached",
    "InvalidInputError",
    "ModelError",
    "NoSolutionFound",
    "NotFittedError",
    "PromplanError",
    "SceneError",
    "SolverError",
    "__version__",
]
