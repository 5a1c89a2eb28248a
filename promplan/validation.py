"""Boundary validation: turn user input into checked numpy arrays, once.

Every public entry point validates its arguments with these helpers, so that a bad
input raises :class:`~promplan.errors.InvalidInputError` naming the argument, the
expected shape or range, and what came. Internal code then trusts its arrays.

Shapes are given as tuples whose entries are ints (fixed size), ``None`` (any size) or
strings (a named size that must agree across calls sharing a ``sizes`` dict).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from promplan.errors import InvalidInputError

__all__ = [
    "FloatArray",
    "as_array",
    "check_choice",
    "check_covariance",
    "check_int",
    "check_positive_definite",
    "check_range",
    "describe",
    "freeze",
]

FloatArray = npt.NDArray[np.floating[Any]]

ShapeSpec = Sequence[int | str | None]


def describe(value: Any) -> str:
    """Short description of a value for error messages (shape and dtype for arrays)."""
    if isinstance(value, np.ndarray):
        return f"array of shape {value.shape} and dtype {value.dtype}"
    if isinstance(value, (list, tuple)):
        try:
            arr = np.asarray(value, dtype=float)
            return f"{type(value).__name__} of shape {arr.shape}"
        except (ValueError, TypeError):
            return f"{type(value).__name__} of length {len(value)}"
    text = repr(value)
    return text if len(text) < 80 else text[:77] + "..."


def _shape_text(shape: ShapeSpec) -> str:
    parts = ["*" if s is None else str(s) for s in shape]
    return "(" + ", ".join(parts) + ("," if len(parts) == 1 else "") + ")"


def as_array(
    name: str,
    value: Any,
    shape: ShapeSpec | None = None,
    *,
    sizes: dict[str, int] | None = None,
    finite: bool = True,
    dtype: type = np.float64,
    copy: bool = False,
) -> FloatArray:
    """Validate ``value`` and return it as a float64 array.

    Parameters
    ----------
    name : str
        Argument name used in the error message.
    value : array_like
        The input.
    shape : sequence of int | str | None, optional
        Expected shape. ``None`` entries accept any size; string entries are named
        sizes checked against (and recorded into) ``sizes``.
    sizes : dict, optional
        Named sizes shared between several arguments of one call.
    finite : bool
        Reject NaN and inf.
    dtype : type
        Target dtype (float64 by default).
    copy : bool
        Always return a fresh array.

    Raises
    ------
    InvalidInputError
        If the value is not numeric (booleans and complex values, which numpy would
        convert, included), has the wrong shape, or holds NaN/inf.
    """
    kind = value.dtype.kind if isinstance(value, (np.ndarray, np.generic)) else (
        "b" if isinstance(value, bool) else "c" if isinstance(value, complex) else "")
    if kind in ("b", "c") and np.dtype(dtype).kind == "f":  # (numpy: True -> 1.0, a
        # complex array's imaginary part dropped with a warning)
        of_shape = "" if shape is None else " of shape " + _shape_text(shape)
        raise InvalidInputError(
            name, f"a real numeric array{of_shape}",
            f"{'booleans' if kind == 'b' else 'complex values'} ({describe(value)})")
    try:
        if value is None:  # numpy would make it a NaN
            raise TypeError("None")
        arr: FloatArray = (
            np.array(value, dtype=dtype, copy=True) if copy else np.asarray(value, dtype=dtype)
        )
    except (ValueError, TypeError) as exc:
        raise InvalidInputError(
            name, f"a numeric array{'' if shape is None else ' of shape ' + _shape_text(shape)}",
            describe(value),
        ) from exc
    if shape is not None:
        if arr.ndim != len(shape):
            raise InvalidInputError(name, f"shape {_shape_text(shape)}", f"shape {arr.shape}")
        for axis, (want, have) in enumerate(zip(shape, arr.shape, strict=True)):
            if want is None or want == have:
                continue
            if isinstance(want, str):
                if sizes is None:
                    continue
                if want in sizes and sizes[want] != have:
                    raise InvalidInputError(
                        name,
                        f"shape {_shape_text(shape)} with {want}={sizes[want]} (axis {axis})",
                        f"shape {arr.shape}",
                    )
                sizes.setdefault(want, have)
            else:
                raise InvalidInputError(name, f"shape {_shape_text(shape)}",
                                        f"shape {arr.shape}")
    if finite and arr.dtype.kind == "f" and not np.isfinite(arr).all():
        n_bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise InvalidInputError(name, "finite values", f"{n_bad} NaN or inf entries")
    return arr


def check_range(
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Validate a finite scalar in ``[low, high]`` (ends open on request) and return it
    (a bool is refused: ``True`` is no number here)."""
    if isinstance(value, (bool, np.bool_)):
        raise InvalidInputError(name, "a real number", describe(value))
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(name, "a real number", describe(value)) from exc
    ok = math.isfinite(x)
    if ok and low is not None:
        ok = x > low if low_open else x >= low
    if ok and high is not None:
        ok = x < high if high_open else x <= high
    if not ok:
        lo_b = "(" if low_open or low is None else "["  # (an infinite end is open:
        hi_b = ")" if high_open or high is None else "]"  # the number must be finite)
        interval = (f"{lo_b}{'-inf' if low is None else low}, "
                    f"{'inf' if high is None else high}{hi_b}")
        raise InvalidInputError(name, f"a finite number in {interval}", repr(value))
    return x


def check_int(name: str, value: Any, low: int | None = None, high: int | None = None) -> int:
    """Validate an integer in ``[low, high]`` and return it."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InvalidInputError(name, "an integer", describe(value))
    v = int(value)
    if (low is not None and v < low) or (high is not None and v > high):
        lo = "(-inf" if low is None else f"[{low}"
        hi = "inf)" if high is None else f"{high}]"
        raise InvalidInputError(name, f"an integer in {lo}, {hi}", repr(value))
    return v


def check_choice(name: str, value: Any, choices: Sequence[str]) -> str:
    """Validate that ``value`` is one of ``choices``; the message lists the valid ones."""
    if value not in choices:
        raise InvalidInputError(name, "one of " + ", ".join(repr(c) for c in choices), repr(value))
    return str(value)


def freeze(*arrays: npt.NDArray[Any]) -> None:
    """Make arrays read-only (results and shared model arrays are immutable)."""
    for a in arrays:
        a.setflags(write=False)


#: Largest magnitude of data values whose second moments are formed (demonstrations):
#: squares summed over a million samples stay finite in float64 (1.8e308).
MAX_DATA_MAGNITUDE = 1e150


def check_magnitude(name: str, value: FloatArray, limit: float = MAX_DATA_MAGNITUDE) -> None:
    """Raise :class:`InvalidInputError` if a value of ``value`` exceeds ``limit`` in
    magnitude (their squares and sums of squares would overflow float64)."""
    top = float(np.max(np.abs(value), initial=0.0))
    if top > limit:
        raise InvalidInputError(name, f"values of magnitude at most {limit:.3g} (their "
                                "second moments must stay finite in float64)",
                                f"a value of magnitude {top:.3g}")


def check_covariance(name: str, value: FloatArray, rtol: float = 1e-6,
                     atol: float = 0.0) -> None:
    """Raise :class:`InvalidInputError` unless ``value (n, n)`` is a covariance: symmetric
    (to ``1e-8`` of its largest entry) and positive semi-definite up to round-off (no
    variance below ``-(rtol * largest + atol)``, and a Cholesky factor of ``value +
    (rtol * trace / n + atol) I`` exists; O(n^3 / 3), cheaper than an eigendecomposition).
    ``atol`` [variance units] covers matrices that are round-off throughout (a posterior
    whose every direction was observed exactly), whose own scale says nothing. Singular
    covariances (a posterior after exact conditioning, with eigenvalues of -1e-18 from
    round-off) pass; an indefinite matrix (an eigenvalue of the order of the others, with
    the wrong sign) does not.
    """
    if value.ndim != 2 or value.shape[0] != value.shape[1]:
        raise InvalidInputError(name, "a square matrix", f"shape {value.shape}")
    n = value.shape[0]
    if n == 0:
        return
    scale = float(np.abs(value).max())
    if float(np.abs(value - value.T).max()) > 1e-8 * (scale + 1e-300):
        raise InvalidInputError(name, "a symmetric matrix", "an asymmetric matrix")
    diag = np.diag(value)
    if float(diag.min()) < -(rtol * max(float(diag.max()), 0.0) + atol):
        raise InvalidInputError(name, "a positive semi-definite covariance",
                                f"a negative variance {float(diag.min()):.3g}")
    # (added to the diagonal: inf * eye would put NaN off it; a tolerance beyond float64,
    # from the scale of huge values, is the largest float)
    shift = min(rtol * max(float(diag.sum()) / n, 1e-300) + atol, float(np.finfo(float).max))
    shifted = value.copy()
    shifted[np.diag_indices(n)] += shift
    try:
        np.linalg.cholesky(shifted)
    except np.linalg.LinAlgError:
        low = float(np.linalg.eigvalsh(value)[0])  # (only to report it)
        raise InvalidInputError(name, "a positive semi-definite covariance",
                                f"an indefinite matrix (eigenvalue {low:.3g})") from None


def check_positive_definite(name: str, value: FloatArray) -> None:
    """:func:`check_covariance`, and a Cholesky factor of ``value`` itself exists (a
    search distribution or prior that must be sampled from or factored as given)."""
    check_covariance(name, value)
    try:
        np.linalg.cholesky(value)
    except np.linalg.LinAlgError:
        raise InvalidInputError(name, "a symmetric positive definite covariance",
                                "a singular matrix (no Cholesky factor)") from None
