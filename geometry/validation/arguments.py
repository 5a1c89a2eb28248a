"""Boundary checks of the validation API's arguments: numbers like :mod:`promplan.validation`,
but a bool is no number; the scene a Scene (or its dict) or None.

``promplan.validation.check_range`` reads ``True`` as 1.0 and ``as_array`` turns a bool
array into ones and zeros, so ``validate_trajectory(robot, None, Q, True)`` would run a
1 s simulation. These wrappers refuse bools (Python's and numpy's) first, then delegate.
"""

from __future__ import annotations

from collections.abc import Mapping
from os import PathLike
from typing import Any

import numpy as np

from promplan.errors import InvalidInputError
from promplan.geometry.scene import Scene
from promplan.validation import FloatArray, ShapeSpec, as_array, check_range, describe

__all__ = ["check_real", "check_real_array", "check_scene"]


def check_real(name: str, value: Any, low: float | None = None, high: float | None = None,
               *, low_open: bool = False, high_open: bool = False) -> float:
    """:func:`promplan.validation.check_range` that refuses a bool."""
    if isinstance(value, (bool, np.bool_)):
        raise InvalidInputError(name, "a real number (not a bool)", repr(value))
    return check_range(name, value, low, high, low_open=low_open, high_open=high_open)


def check_real_array(name: str, value: Any, shape: ShapeSpec | None = None, *,
                     sizes: dict[str, int] | None = None, finite: bool = True) -> FloatArray:
    """:func:`promplan.validation.as_array` (float64, finite unless told) that refuses
    bool entries."""
    try:
        is_bool = np.asarray(value).dtype.kind == "b"
    except (TypeError, ValueError):
        is_bool = False  # ragged or not numeric: as_array says why
    if is_bool:
        raise InvalidInputError(name, "real numbers (not bools)", describe(value))
    return as_array(name, value, shape, sizes=sizes, finite=finite)


def check_scene(scene: Any, *, allow_dict: bool = False) -> Scene | None:
    """``scene`` as a :class:`~promplan.geometry.scene.Scene` or None.

    Parameters
    ----------
    scene : Scene, dict or None
        A dict (the JSON scene format, read by ``Scene.from_dict``) only with
        ``allow_dict``.

    Raises
    ------
    InvalidInputError
        ``scene`` is of another type (a list of obstacles, a file name, a number): the
        message names the accepted types and the type that came.
    SceneError
        A dict that is not a valid scene.
    """
    if scene is None or isinstance(scene, Scene):
        return scene
    if allow_dict and isinstance(scene, Mapping):
        return Scene.from_dict(scene)
    accepted = ("a promplan.geometry.scene.Scene, a dict of the scene format "
                "(Scene.from_dict) or None" if allow_dict
                else "a promplan.geometry.scene.Scene or None")
    shown = repr(scene)
    if len(shown) > 60:
        shown = shown[:57] + "..."
    hint = " (a scene file: read it with Scene.load)" if isinstance(scene, (str, PathLike)) else ""
    raise InvalidInputError("scene", accepted, f"{type(scene).__name__} {shown}{hint}")
