"""Shared request pieces of the geometry operations: robots by name, scenes, trajectories.

Not an operation module (it is not in :data:`~promplan.service.operations.MODULES`).
Scenes come in the documented scene JSON format with inline meshes only: a service must
not read files named by its clients.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

from promplan.errors import SceneError
from promplan.geometry.robot import Robot, available_robots, load_robot
from promplan.geometry.scene import Scene
from promplan.service.errors import InvalidRequest
from promplan.validation import FloatArray, as_array

__all__ = ["robot_by_name", "scene_from_params", "trajectory_for"]


@functools.lru_cache(maxsize=8)
def _robot(name: str) -> Robot:
    return load_robot(name)


def robot_by_name(name: str) -> Robot:
    """A shipped robot (cached per worker); unknown names list the valid ones."""
    valid = available_robots()
    if name not in valid:
        raise InvalidRequest(f"unknown robot {name!r}; valid: {', '.join(valid)}",
                             field="params.robot")
    return _robot(name)


def scene_from_params(scene: Mapping[str, Any] | None) -> Scene:
    """The request's scene (None: empty); mesh obstacles must carry inline vertices/faces."""
    if scene is None:
        return Scene(())
    obstacles = scene.get("obstacles", ()) if isinstance(scene, Mapping) else ()
    for i, obstacle in enumerate(obstacles if isinstance(obstacles, (list, tuple)) else ()):
        if isinstance(obstacle, Mapping) and any(
                obstacle.get(key) is not None for key in _FILE_KEYS):
            key = next(k for k in _FILE_KEYS if obstacle.get(k) is not None)
            raise SceneError(f"obstacles[{i}].{key}", "inline 'vertices' and 'faces': the "
                             "service never reads files named by its clients (the scene "
                             "format's 'file' is for local use)")
    return Scene.from_dict(dict(scene))


#: Keys of the scene format that name a file on the reader's disk.
_FILE_KEYS = ("file", "source")


def trajectory_for(robot: Robot, Q: Any, name: str = "Q") -> FloatArray:
    """``Q (N, n_dofs)`` [rad] checked against the robot's DoF count."""
    return as_array(name, Q, (None, robot.n_dofs))
