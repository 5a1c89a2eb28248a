"""Whole-trajectory collision and distance checks: the public entry points.

:class:`CollisionChecker` binds a robot, a scene, a backend and the pair table once; the
functions :func:`check_trajectory`, :func:`trajectory_in_collision` and
:func:`distance_jacobians` reuse a small cache of checkers keyed by the (immutable) robot
and scene objects, so calling them in a loop does not rebuild the geometry.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from promplan.deadline import Deadline
from promplan.errors import InvalidInputError
from promplan.geometry.collision.backend import CollisionBackend, make_backend
from promplan.geometry.collision.batching import (
    chunks,
    join_arrays,
    join_distances,
    map_chunks,
)
from promplan.geometry.collision.jacobians import (
    SELECTIONS,
    point_distance_gradients,
    select_pairs,
)
from promplan.geometry.collision.pairs import PairTable, build_pairs
from promplan.geometry.collision.results import (
    DistanceJacobians,
    SweptReport,
    TrajectoryCollisionReport,
)
from promplan.geometry.collision.swept import (
    MotionBound,
    SweptResolution,
    advance_conservatively,
    check_swept,
    interior_configurations,
    motion_bounds,
)
from promplan.geometry.scene import Scene
from promplan.validation import FloatArray, as_array, check_choice, freeze

if TYPE_CHECKING:
    from promplan.geometry.robot import Robot

__all__ = [
    "CollisionChecker",
    "check_trajectory",
    "distance_jacobians",
    "get_checker",
    "trajectory_in_collision",
]

_CACHE_SIZE = 8
_LOCAL = threading.local()  # one checker cache per thread (checkers hold work data)


class CollisionChecker:
    """Collision and distance queries of one robot in one scene with one backend.

    Parameters
    ----------
    robot : promplan.geometry.robot.Robot
    scene : Scene
    backend : str
        One of :func:`~promplan.geometry.collision.available_backends` (``"coal"``
        default, ``"fcl"``).
    self_collision : bool
        Also check robot self pairs (``Robot.adjacent_pairs`` excluded).

    Notes
    -----
    A checker owns mutable Pinocchio/coal work data: use one per thread (the service runs
    one process per worker). Results are immutable and safe to share.
    """

    def __init__(self, robot: Robot, scene: Scene, *, backend: str = "coal",
                 self_collision: bool = False) -> None:
        if not hasattr(robot, "collision_model") or not hasattr(robot, "model"):
            raise InvalidInputError("robot", "a promplan.geometry.robot.Robot",
                                    type(robot).__name__)
        if not isinstance(scene, Scene):
            raise InvalidInputError("scene", "a promplan.geometry.scene.Scene",
                                    type(scene).__name__)
        self.robot = robot
        self.scene = scene
        self.self_collision = bool(self_collision)
        self.pairs: PairTable = build_pairs(robot, scene, self_collision=self.self_collision)
        self.backend: CollisionBackend = make_backend(backend, robot, scene, self.pairs)
        self._bound: MotionBound | None = None

    @property
    def backend_name(self) -> str:
        """Name of the backend in use."""
        return self.backend.name

    def _configurations(self, Q: Any) -> FloatArray:
        arr = as_array("Q", Q)  # numeric and finite (NaN -> InvalidInputError)
        if arr.ndim == 1:
            arr = arr[None, :]
        out: FloatArray = np.ascontiguousarray(
            as_array("Q", arr, (None, int(self.robot.n_dofs))))
        return out

    def _motion_bound(self, resolution: SweptResolution) -> MotionBound | None:
        if resolution.mode == "joint" and not self.robot.mimic_joints:
            return None  # (with mimic joints: their joint_scale)
        if self._bound is None:
            self._bound = motion_bounds(self.robot)
        return self._bound

    # -- queries ------------------------------------------------------------------

    def waypoint_collisions(self, Q: Any, *, deadline: Deadline | None = None
                            ) -> npt.NDArray[np.bool_]:
        """(N,) True where any checked pair collides at waypoint ``Q[i]`` (Q: (N, n) [rad]).

        ``deadline`` (optional :class:`~promplan.deadline.Deadline`) is checked before
        every chunk of :data:`~promplan.geometry.collision.batching.CHUNK` waypoints.
        """
        out = join_arrays(map_chunks(self.backend.waypoint_collisions,
                                     self._configurations(Q), deadline, "collision check"))
        freeze(out)
        return out

    def in_collision(self, Q: Any, *, swept_resolution: Any = None,
                     deadline: Deadline | None = None) -> bool:
        """Yes/no: does the trajectory ``Q (N, n)`` collide (at or between waypoints)?

        ``swept_resolution``: None (waypoints only), a max joint step [rad], or a
        :class:`SweptResolution` (joint step, Cartesian step or conservative advancement).
        ``deadline``: see :meth:`check`.
        """
        Qc = self._configurations(Q)
        if any(self.backend.any_collision(part)
               for part in chunks(Qc, deadline, "collision check")):
            return True
        if swept_resolution is None:
            return False
        res = SweptResolution.coerce(swept_resolution)
        bound = self._motion_bound(res)
        if res.mode == "conservative" and bound is not None:
            _, first, _ = advance_conservatively(self.backend, Qc, res.step, bound,
                                                 stop_at_first=True, deadline=deadline)
            return bool(np.any(~np.isnan(first)))
        Qs, _, _, _ = interior_configurations(Qc, res, bound)
        return bool(len(Qs)) and any(
            self.backend.any_collision(part)
            for part in chunks(Qs, deadline, "swept collision check"))

    def check(self, Q: Any, *, distances: bool = True, witnesses: bool = True,
              swept_resolution: Any = None,
              deadline: Deadline | None = None) -> TrajectoryCollisionReport:
        """Flags (and signed distances, witness points, normals) of every pair per waypoint.

        Parameters
        ----------
        Q : (N, n) [rad]
            Joint trajectory (a single (n,) configuration is accepted as N = 1).
        distances : bool
            Compute signed distances; flags are then ``distance <= 0``. Without, flags come
            from the backend's collision test and distance fields are None.
        witnesses : bool
            With distances: also witness points and normals.
        swept_resolution : None | float | SweptResolution
            Check between waypoints too (a float is a max joint step [rad]).
        deadline : Deadline, optional
            Wall-clock budget (:class:`promplan.deadline.Deadline`, absolute
            ``time.time()`` [s]): the waypoints (and swept interior configurations) go to
            the backend in chunks of
            :data:`~promplan.geometry.collision.batching.CHUNK`, the deadline checked
            before each (stage ``"collision check waypoint i"``, ``"swept collision check
            waypoint i"``, ``"conservative advancement step k"``). None: one batch, no
            budget. Flags and distances are identical either way (coal's witness points
            and normals depend at round-off on the query before, split or not).

        Returns
        -------
        TrajectoryCollisionReport

        Raises
        ------
        DeadlineReached
            ``deadline`` passed before a chunk.
        """
        Qc = self._configurations(Q)
        stage = "collision check"
        if distances:
            arrays = join_distances(map_chunks(
                lambda part: self.backend.distances(part, witnesses=witnesses), Qc,
                deadline, stage))
            pair_collision = arrays.distance <= 0.0
            fields = arrays
        else:
            pair_collision = join_arrays(map_chunks(self.backend.pair_collisions, Qc,
                                                    deadline, stage))
            fields = None
        swept: SweptReport | None = None
        if swept_resolution is not None:
            res = SweptResolution.coerce(swept_resolution)
            swept = check_swept(self.backend, Qc, res, pair_collision, self._motion_bound(res),
                                deadline=deadline)
        in_collision: npt.NDArray[np.bool_] = np.any(pair_collision, axis=1)
        out = TrajectoryCollisionReport(
            backend=self.backend.name, pairs=self.pairs, in_collision=in_collision,
            pair_collision=pair_collision,
            distance=None if fields is None else fields.distance,
            point_robot=None if fields is None else fields.point_robot,
            point_other=None if fields is None else fields.point_other,
            normal=None if fields is None else fields.normal, swept=swept)
        freeze(*(a for a in (out.in_collision, out.pair_collision, out.distance,
                             out.point_robot, out.point_other, out.normal) if a is not None))
        return out

    def distance_jacobians(self, Q: Any, *, select: str | Any = "closest",
                           deadline: Deadline | None = None) -> DistanceJacobians:
        """Signed distances and ``d distance / dq`` of selected pairs at every waypoint.

        Parameters
        ----------
        Q : (N, n) [rad]
        select : str or (N, P) bool array
            ``"closest"`` (K = 1 pair per waypoint), ``"per_geometry"`` (for each moving
            robot geometry ``pairs.per_geometry[c]``, the closest of all the pairs it
            belongs to, obstacle or self, either side; geometries fixed to the world get
            no entry), ``"all"`` (K = P), or a boolean mask
            ``(N, P)`` over (waypoint, pair) (``(P,)`` for a single configuration):
            K = P, the distances of every pair, the Jacobians of the True entries only
            and exactly 0 at the False ones. An entry's distance and Jacobian are
            bitwise those of ``"all"`` (the same backend query, the same per-entry
            arithmetic) after the same preceding query: coal warm-starts GJK from a
            pair's previous query, so its witness points and normals (and Jacobians)
            depend on that at round-off, masked or not.
        deadline : Deadline, optional
            Checked before every chunk of waypoints (see :meth:`check`).

        Returns
        -------
        DistanceJacobians
            ``distance (N, K)`` [m], ``jacobian (N, K, n)`` [m/rad] = n^T (J_p(p_robot) -
            J_p(p_other)), ``pair_index (N, K)``.

        Raises
        ------
        InvalidInputError
            ``select`` neither one of the names nor a boolean array of shape (N, P).
        """
        Qc = self._configurations(Q)
        mask = self._selection_mask(select, Qc.shape[0])
        start = 0

        def one(part: FloatArray) -> DistanceJacobians:
            nonlocal start
            arrays = self.backend.distances(part, witnesses=True)
            if mask is None:
                cols = select_pairs(arrays.distance, self.pairs, str(select))
                computed = None
            else:
                cols = select_pairs(arrays.distance, self.pairs, "all")
                computed = mask[start:start + part.shape[0]]
            start += part.shape[0]
            jac = point_distance_gradients(self.robot, part, self.pairs, arrays, cols,
                                           computed)
            return DistanceJacobians(np.take_along_axis(arrays.distance, cols, axis=1), jac,
                                     cols, self.pairs)

        parts = map_chunks(one, Qc, deadline, "distance Jacobians")
        dist = join_arrays([p.distance for p in parts])
        jac = join_arrays([p.jacobian for p in parts])
        cols = join_arrays([p.pair_index for p in parts])
        freeze(dist, jac, cols)
        return DistanceJacobians(dist, jac, cols, self.pairs)

    def _selection_mask(self, select: Any, n_waypoints: int) -> npt.NDArray[np.bool_] | None:
        """The (N, P) mask of a boolean ``select``; None for a selection name."""
        if isinstance(select, str):
            check_choice("select", select, SELECTIONS)
            return None
        P = len(self.pairs)
        expected = (f"one of {', '.join(map(repr, SELECTIONS))} or a boolean mask of shape "
                    f"({n_waypoints}, {P}) (waypoints, pairs)")
        arr = np.asarray(select) if isinstance(select, (np.ndarray, list, tuple)) else None
        if arr is None or arr.dtype != np.bool_:
            got = type(select).__name__ if arr is None else f"an array of dtype {arr.dtype}"
            raise InvalidInputError("select", expected, got)
        if n_waypoints == 1 and arr.shape == (P,):
            arr = arr[None, :]
        if arr.shape != (n_waypoints, P):
            raise InvalidInputError("select", expected, f"shape {arr.shape}")
        return arr


def get_checker(robot: Robot, scene: Scene, *, backend: str = "coal",
                self_collision: bool = False) -> CollisionChecker:
    """A cached :class:`CollisionChecker` (the last few robot/scene/backend combinations,
    per thread)."""
    cache: OrderedDict[tuple[int, int, str, bool], CollisionChecker] | None = getattr(
        _LOCAL, "cache", None)
    if cache is None:
        cache = _LOCAL.cache = OrderedDict()
    key = (id(robot), id(scene), str(backend), bool(self_collision))
    checker = cache.get(key)
    if checker is None or checker.robot is not robot or checker.scene is not scene:
        checker = CollisionChecker(robot, scene, backend=backend, self_collision=self_collision)
        cache[key] = checker
        while len(cache) > _CACHE_SIZE:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return checker


def check_trajectory(robot: Robot, scene: Scene, Q: Any, *, backend: str = "coal",
                     distances: bool = True, witnesses: bool = True,
                     swept_resolution: Any = None, self_collision: bool = False,
                     deadline: Deadline | None = None) -> TrajectoryCollisionReport:
    """Collision flags, signed distances, witness points and normals along ``Q (N, n)``.

    See :meth:`CollisionChecker.check` (``deadline``: checked per chunk of waypoints);
    the checker is cached per (robot, scene, backend, self_collision).
    """
    return get_checker(robot, scene, backend=backend, self_collision=self_collision).check(
        Q, distances=distances, witnesses=witnesses, swept_resolution=swept_resolution,
        deadline=deadline)


def trajectory_in_collision(robot: Robot, scene: Scene, Q: Any, *, backend: str = "coal",
                            swept_resolution: Any = None, self_collision: bool = False,
                            deadline: Deadline | None = None) -> bool:
    """Yes/no fast path: does ``Q (N, n)`` collide (see :meth:`CollisionChecker.in_collision`)."""
    return get_checker(robot, scene, backend=backend, self_collision=self_collision
                       ).in_collision(Q, swept_resolution=swept_resolution, deadline=deadline)


def distance_jacobians(robot: Robot, scene: Scene, Q: Any, *, backend: str = "coal",
                       select: str | Any = "closest", self_collision: bool = False,
                       deadline: Deadline | None = None) -> DistanceJacobians:
    """Distances and their joint Jacobians (see :meth:`CollisionChecker.distance_jacobians`;
    ``select`` a name or an (N, P) boolean mask of the entries that need Jacobians)."""
    return get_checker(robot, scene, backend=backend, self_collision=self_collision
                       ).distance_jacobians(Q, select=select, deadline=deadline)
