"""Immutable result types of the collision module.

Array layout: waypoints on axis 0, pairs on axis 1 (the columns of
:class:`~promplan.geometry.collision.pairs.PairTable`), xyz last. Normals point from the
second geometry (obstacle) towards the robot geometry: moving the robot witness point
along the normal increases the distance, so ``d dist / dq = n^T J_p(q)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from promplan.geometry.collision.pairs import PairTable
from promplan.validation import FloatArray

__all__ = ["DistanceArrays", "DistanceJacobians", "SweptReport", "TrajectoryCollisionReport"]

BoolArray = npt.NDArray[np.bool_]


class DistanceArrays(NamedTuple):
    """Raw backend output for N configurations and P pairs.

    distance : (N, P) [m] signed (negative: penetration depth)
    point_robot, point_other : (N, P, 3) [m] world witness points, or None
    normal : (N, P, 3) unit, from the other geometry towards the robot one, or None
    """

    distance: FloatArray
    point_robot: FloatArray | None
    point_other: FloatArray | None
    normal: FloatArray | None


@dataclass(frozen=True)
class SweptReport:
    """Collision between consecutive waypoints (linear joint interpolation).

    Attributes
    ----------
    mode : str
        ``"joint"`` (max joint step [rad]), ``"cartesian"`` (max motion of any robot
        point [m], from the kinematic motion bound) or ``"conservative"`` (conservative
        advancement with a contact tolerance [m]).
    resolution : float
        The step bound (or contact tolerance) used.
    n_samples : (N-1,) int
        Sub-intervals per segment (``n_samples - 1`` interior configurations checked);
        conservative mode: distance evaluations per segment.
    collision : (N-1,) bool
        Any collision on the closed segment ``[q_k, q_{k+1}]`` (endpoints included).
    first_contact : (N-1,) float
        Fraction s in [0, 1] of the first colliding sample, NaN if none.
    pair_collision : (N-1, P) bool
        Per-pair collision on the segment.
    """

    mode: str
    resolution: float
    n_samples: npt.NDArray[np.int64]
    collision: BoolArray
    first_contact: FloatArray
    pair_collision: BoolArray


@dataclass(frozen=True)
class TrajectoryCollisionReport:
    """Collision and distance of every checked pair at every waypoint.

    Attributes
    ----------
    backend : str
    pairs : PairTable
        Column layout; ``pairs.names[k]`` is ``(robot geometry, other)``.
    in_collision : (N,) bool
        Any pair in collision at waypoint i.
    pair_collision : (N, P) bool
    distance : (N, P) [m] | None
        Signed distance (``distances=False``: None).
    point_robot, point_other : (N, P, 3) [m] | None
        Witness points on the robot geometry and on the other geometry (world frame).
    normal : (N, P, 3) | None
        Unit normal from the other geometry to the robot one.
    swept : SweptReport | None
        Between-waypoint check (``swept_resolution`` given).
    """

    backend: str
    pairs: PairTable
    in_collision: BoolArray
    pair_collision: BoolArray
    distance: FloatArray | None
    point_robot: FloatArray | None
    point_other: FloatArray | None
    normal: FloatArray | None
    swept: SweptReport | None

    @property
    def pair_names(self) -> tuple[tuple[str, str], ...]:
        """``(robot geometry, other)`` per column."""
        return self.pairs.names

    @property
    def collision_free(self) -> bool:
        """No collision at any waypoint nor (if checked) between waypoints."""
        if bool(np.any(self.in_collision)):
            return False
        return self.swept is None or not bool(np.any(self.swept.collision))

    @property
    def min_distance(self) -> FloatArray:
        """(N,) smallest signed distance per waypoint [m] (+inf without pairs)."""
        d = self._need_distance()
        out: FloatArray = d.min(axis=1) if d.shape[1] else np.full(d.shape[0], np.inf)
        return out

    @property
    def closest_pair(self) -> npt.NDArray[np.int64]:
        """(N,) column of the closest pair per waypoint.

        Raises
        ------
        InvalidInputError
            On ``pairs``: the report has no pairs (no obstacle and no self pair), so
            there is no closest one (``min_distance`` is +inf then).
        """
        d = self._need_distance()
        if d.shape[1] == 0:
            from promplan.errors import InvalidInputError

            raise InvalidInputError(
                "pairs", "a report with at least one checked pair (a scene obstacle, or "
                "self_collision=True) to have a closest pair", "a report with no pairs")
        out: npt.NDArray[np.int64] = np.argmin(d, axis=1)
        return out

    def _need_distance(self) -> FloatArray:
        if self.distance is None:
            from promplan.errors import InvalidInputError

            raise InvalidInputError("distance", "a report computed with distances=True",
                                    "distances=False")
        return self.distance


class DistanceJacobians(NamedTuple):
    """Distances of selected pairs and their gradients with respect to the joints.

    distance : (N, K) [m]
    jacobian : (N, K, n) [m/rad]: ``d distance / dq = n^T (J_p,robot - J_p,other)``
        (with a boolean ``select`` mask: K = P, exactly 0 where the mask is False)
    pair_index : (N, K) int, the pair column each entry belongs to
    pairs : PairTable
    """

    distance: FloatArray
    jacobian: FloatArray
    pair_index: npt.NDArray[np.int64]
    pairs: PairTable


