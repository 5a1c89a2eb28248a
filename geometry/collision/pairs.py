"""Which geometry pairs are checked: robot links against obstacles, and robot self pairs.

Layout (the column order of every ``(N, n_pairs)`` array of a report): obstacle pairs
first, robot-geometry-major (for each moving robot geometry, every obstacle in scene
order), then the self-collision pairs (robot geometry i < j) when requested. In the
combined geometry model the robot geometries keep their indices ``0..G-1`` and obstacle
``k`` is geometry ``G + k``.

Robot geometries that never move (attached to the world, ``Robot.base_links``) are not
paired with obstacles: their status does not depend on the configuration (a floor under
the base would otherwise always collide). Self pairs exclude ``Robot.adjacent_pairs`` and
pairs of two fixed geometries.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from promplan.geometry.scene import Scene
from promplan.validation import freeze

if TYPE_CHECKING:
    from promplan.geometry.robot import Robot

__all__ = ["PairTable", "build_pairs"]


@dataclass(frozen=True)
class PairTable:
    """The checked pairs.

    Attributes
    ----------
    names : tuple of (str, str)
        ``(robot geometry, obstacle or second robot geometry)`` per pair.
    first, second : (P,) int
        Indices in the combined geometry model (robot first).
    is_self : (P,) bool
        Self-collision pair (both robot geometries).
    n_robot_geoms : int
        G, number of robot geometries.
    n_obstacle_pairs : int
        Number of leading obstacle pairs.
    moving : (M,) int
        The robot geometries that move (not fixed to the world nor a base link), in
        index order (None: every robot geometry of a pair).
    """

    names: tuple[tuple[str, str], ...]
    first: npt.NDArray[np.int64]
    second: npt.NDArray[np.int64]
    is_self: npt.NDArray[np.bool_]
    n_robot_geoms: int
    n_obstacle_pairs: int
    moving: npt.NDArray[np.int64] | None = field(default=None)

    def __len__(self) -> int:
        return len(self.names)

    def member_columns(self, geometry: int) -> npt.NDArray[np.int64]:
        """Columns of every pair robot geometry ``geometry`` belongs to (either side)."""
        out: npt.NDArray[np.int64] = np.flatnonzero(
            (self.first == geometry) | (self.is_self & (self.second == geometry)))
        return out

    @property
    def per_geometry(self) -> npt.NDArray[np.int64]:
        """(K,) the moving robot geometries that belong to at least one pair, in index
        order: the entries of ``select="per_geometry"`` (geometries fixed to the world get
        none; their pairs count for the moving geometry on the other side)."""
        used = np.union1d(self.first, self.second[self.is_self])
        if self.moving is not None:
            used = np.intersect1d(used, self.moving)
        out: npt.NDArray[np.int64] = used.astype(np.int64)
        return out

    def index(self, first: str, second: str) -> int:
        """Column of the pair ``(first, second)`` (either order); KeyError if not checked."""
        for k, (a, b) in enumerate(self.names):
            if (a, b) == (first, second) or (a, b) == (second, first):
                return k
        raise KeyError(f"pair ({first!r}, {second!r}) is not checked")


def build_pairs(robot: Robot, scene: Scene, *, self_collision: bool) -> PairTable:
    """Pairs for ``robot`` (a :class:`promplan.geometry.robot.Robot`) against ``scene``."""
    objs = list(robot.collision_model.geometryObjects)
    G = len(objs)
    fixed = {o.name for o in objs if int(o.parentJoint) == 0} | set(robot.base_links)
    moving = [i for i, o in enumerate(objs) if o.name not in fixed]
    names: list[tuple[str, str]] = []
    first: list[int] = []
    second: list[int] = []
    for i in moving:
        for k, ob in enumerate(scene.obstacles):
            names.append((objs[i].name, ob.name))
            first.append(i)
            second.append(G + k)
    n_obs = len(names)
    if self_collision:
        excluded = {frozenset(p) for p in robot.adjacent_pairs}
        for i in range(G):
            for j in range(i + 1, G):
                a, b = objs[i].name, objs[j].name
                if frozenset((a, b)) in excluded or (a in fixed and b in fixed):
                    continue
                if int(objs[i].parentJoint) == int(objs[j].parentJoint):
                    continue
                names.append((a, b))
                first.append(i)
                second.append(j)
    f = np.asarray(first, dtype=np.int64)
    s = np.asarray(second, dtype=np.int64)
    is_self = np.arange(len(names)) >= n_obs
    moving_index = np.asarray(moving, dtype=np.int64)
    freeze(f, s, is_self, moving_index)
    return PairTable(tuple(names), f, s, is_self, G, n_obs, moving_index)
