"""Collision and distance of a robot against a scene, along whole joint trajectories.

One backend interface (:class:`CollisionBackend`), two backends: ``"coal"`` (default;
Pinocchio's GeometryModel, exact signed distance, pair loops in C++) and ``"fcl"``
(python-fcl). Entry points: :func:`check_trajectory` (flags, signed distances, witness
points and normals per pair per waypoint, optional swept check between waypoints),
:func:`trajectory_in_collision` (yes/no fast path) and :func:`distance_jacobians`
(``d distance / dq``), or a :class:`CollisionChecker` bound once.
"""

from promplan.geometry.collision.backend import (
    CollisionBackend,
    available_backends,
    make_backend,
    register_backend,
)
from promplan.geometry.collision.checker import (
    CollisionChecker,
    check_trajectory,
    distance_jacobians,
    get_checker,
    trajectory_in_collision,
)
from promplan.geometry.collision.pairs import PairTable, build_pairs
from promplan.geometry.collision.results import (
    DistanceArrays,
    DistanceJacobians,
    SweptReport,
    TrajectoryCollisionReport,
)
from promplan.geometry.collision.swept import (
    MotionBound,
    SweptResolution,
    motion_bound_matrix,
    motion_bounds,
)

__all__ = [
    "CollisionBackend",
    "CollisionChecker",
    "DistanceArrays",
    "DistanceJacobians",
    "MotionBound",
    "PairTable",
    "SweptReport",
    "SweptResolution",
    "TrajectoryCollisionReport",
    "available_backends",
    "build_pairs",
    "check_trajectory",
    "distance_jacobians",
    "get_checker",
    "make_backend",
    "motion_bound_matrix",
    "motion_bounds",
    "register_backend",
    "trajectory_in_collision",
]
