"""Boundary checks of the validation API's numbers: like :mod:`promplan.validation`, but
a bool is no number.

``promplan.validation.check_range`` reads ``True`` as 1.0 and ``as_array`` turns a bool
array into ones and zeros, so ``validate_trajectory(robot, None, Q, True)`` would run a
1 s simulation. These wrappers refuse bools (Python's and numpy's) first, then delegate.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from promplan.errors import InvalidInputError
from promplan.validation import FloatArray, ShapeSpec, as_array, check_range, describe

__all__ = ["check_real", "check_real_array"]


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
