"""The one small backend interface of the collision module, and the backend registry.

A backend is built once for a (robot, scene, pair table) and then answers, for a batch of
configurations ``Q (N, n)``:

- :meth:`CollisionBackend.waypoint_collisions`: yes/no per configuration (fast path),
- :meth:`CollisionBackend.pair_collisions`: flags per pair ``(N, P)``,
- :meth:`CollisionBackend.distances`: signed distances ``(N, P)`` with witness points and
  normals (:class:`~promplan.geometry.collision.results.DistanceArrays`).

Backends: ``"coal"`` (default; Pinocchio's GeometryModel, exact signed distance, pair
loops in C++) and ``"fcl"`` (python-fcl, the design card's binding; GJK, errors up to
about 2e-3 m, see architecture.md).

A backend implements the raw queries (``_waypoint_collisions``, ``_pair_collisions``,
``_distances``, optionally ``_any_collision``); the public methods add, for scenes with
closed non-convex meshes, the robot geometries wholly inside them
(:mod:`promplan.geometry.collision.containment`), so every path gives the same answer.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import numpy.typing as npt

from promplan.errors import ModelError
from promplan.geometry.collision.containment import MeshInteriors
from promplan.geometry.collision.pairs import PairTable
from promplan.geometry.collision.results import DistanceArrays
from promplan.geometry.scene import Scene
from promplan.validation import FloatArray, check_choice

if TYPE_CHECKING:
    from promplan.geometry.robot import Robot

__all__ = ["CollisionBackend", "available_backends", "make_backend", "register_backend"]

_REGISTRY: dict[str, type[CollisionBackend]] = {}


class CollisionBackend(ABC):
    """Collision and distance queries for one robot, scene and pair table.

    Parameters
    ----------
    robot : promplan.geometry.robot.Robot
    scene : Scene
    pairs : PairTable
    """

    name: ClassVar[str] = ""

    def __init__(self, robot: Robot, scene: Scene, pairs: PairTable) -> None:
        if int(robot.model.nq) != int(robot.model.nv):
            raise ModelError(
                f"robot {robot.name!r} has nq={robot.model.nq} != nv={robot.model.nv}; the "
                "collision module needs one coordinate per joint (revolute/prismatic)"
            )
        self.robot = robot
        self.scene = scene
        self.pairs = pairs
        self.interiors: MeshInteriors | None = MeshInteriors.build(robot, scene, pairs)
        """Inside tests of the scene's closed non-convex meshes (None: there is none)."""

    def waypoint_collisions(self, Q: FloatArray) -> npt.NDArray[np.bool_]:
        """(N,) True where any pair collides at configuration ``Q[i]`` (Q: (N, n) [rad])."""
        flags = self._waypoint_collisions(Q)
        if self.interiors is not None and not flags.all():
            free = np.flatnonzero(~flags)
            flags[free] = self.interiors.contained(Q[free]).any(axis=1)
        return flags

    def any_collision(self, Q: FloatArray) -> bool:
        """Whether any configuration of ``Q (N, n)`` collides (may stop at the first)."""
        if self._any_collision(Q):
            return True
        return self.interiors is not None and bool(self.interiors.contained(Q).any())

    def pair_collisions(self, Q: FloatArray) -> npt.NDArray[np.bool_]:
        """(N, P) collision flag of every pair at every configuration."""
        flags = self._pair_collisions(Q)
        if self.interiors is not None:
            self.interiors.mark_collisions(Q, flags)
        return flags

    def distances(self, Q: FloatArray, *, witnesses: bool = True) -> DistanceArrays:
        """Signed distances (N, P) [m]; witness points and normals when ``witnesses``."""
        arrays = self._distances(Q, witnesses=witnesses)
        if self.interiors is not None:
            arrays = self.interiors.correct(Q, arrays)
        return arrays

    @abstractmethod
    def _waypoint_collisions(self, Q: FloatArray) -> npt.NDArray[np.bool_]:
        """The backend's (N,) any-pair flags (a new writable array)."""

    def _any_collision(self, Q: FloatArray) -> bool:
        """The backend's yes/no for the batch (may stop at the first collision)."""
        return bool(np.any(self._waypoint_collisions(Q)))

    @abstractmethod
    def _pair_collisions(self, Q: FloatArray) -> npt.NDArray[np.bool_]:
        """The backend's (N, P) pair flags (a new writable array)."""

    @abstractmethod
    def _distances(self, Q: FloatArray, *, witnesses: bool = True) -> DistanceArrays:
        """The backend's signed distances (N, P) [m] (and witnesses, normals)."""


def register_backend(cls: type[CollisionBackend]) -> type[CollisionBackend]:
    """Class decorator adding a backend under ``cls.name``."""
    _REGISTRY[cls.name] = cls
    return cls


def available_backends() -> tuple[str, ...]:
    """Names of the registered backends, the built-in ones first (the default first):
    ``("coal", "fcl", ...)``."""
    _load_builtin()
    return (*_BUILTIN, *(name for name in _REGISTRY if name not in _BUILTIN))


def make_backend(name: str, robot: Robot, scene: Scene, pairs: PairTable) -> CollisionBackend:
    """Build backend ``name`` (InvalidInputError listing the valid names if unknown)."""
    check_choice("backend", name, available_backends())
    return _REGISTRY[name](robot, scene, pairs)


#: The built-in backends, the default first.
_BUILTIN = ("coal", "fcl")


def _load_builtin() -> None:
    """Register the built-in backends (both, whichever module was imported first: with
    ``if not _REGISTRY`` an import of ``coal_backend`` alone left "fcl" unknown)."""
    from promplan.geometry.collision import coal_backend, fcl_backend  # noqa: F401


def witness_arrays(distance: FloatArray, p_robot: FloatArray,
                   n_robot_to_other: FloatArray) -> DistanceArrays:
    """DistanceArrays from coal's convention (``p_other = p_robot + d n``, n robot->other)."""
    p_other = p_robot + distance[..., None] * n_robot_to_other
    return DistanceArrays(distance, p_robot, p_other, -n_robot_to_other)
