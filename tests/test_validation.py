from __future__ import annotations

import numpy as np
import pytest

from promplan import InvalidInputError
from promplan.validation import as_array, check_choice, check_int, check_range


def test_as_array_shapes_and_named_sizes() -> None:
    sizes: dict[str, int] = {}
    a = as_array("Y", np.zeros((5, 3)), ("n", "d"), sizes=sizes)
    assert a.shape == (5, 3) and sizes == {"n": 5, "d": 3}
    with pytest.raises(InvalidInputError, match=r"invalid b: expected shape \(n, d\)"):
        as_array("b", np.zeros((5, 4)), ("n", "d"), sizes=sizes)
    with pytest.raises(InvalidInputError, match="shape"):
        as_array("c", np.zeros(3), (None, 3))


def test_as_array_rejects_nan_and_text() -> None:
    with pytest.raises(InvalidInputError, match="NaN"):
        as_array("x", [1.0, float("nan")])
    with pytest.raises(InvalidInputError, match="numeric"):
        as_array("x", ["a", "b"])


def test_scalar_checks() -> None:
    assert check_range("alpha", 0.5, 0, 1, low_open=True, high_open=True) == 0.5
    with pytest.raises(InvalidInputError, match=r"alpha.*\(0, 1\)"):
        check_range("alpha", 1.0, 0, 1, low_open=True, high_open=True)
    with pytest.raises(InvalidInputError):
        check_int("n", 2.5)
    with pytest.raises(InvalidInputError, match="'a', 'b'"):
        check_choice("mode", "c", ["a", "b"])


def test_as_array_refuses_none_instead_of_making_it_nan() -> None:
    with pytest.raises(InvalidInputError, match="x: expected a numeric array, got None"):
        as_array("x", None)
    with pytest.raises(InvalidInputError, match="got None"):
        as_array("x", None, finite=False)


def test_check_range_message_gives_infinite_ends_open() -> None:
    with pytest.raises(InvalidInputError, match=r"a finite number in \(0.0, inf\), got inf"):
        check_range("epsilon", float("inf"), low=0.0, low_open=True)
    with pytest.raises(InvalidInputError, match=r"in \(-inf, 1.0\], got 2.0"):
        check_range("x", 2.0, high=1.0)


def test_check_int_message_gives_infinite_ends_open() -> None:
    with pytest.raises(InvalidInputError, match=r"an integer in \[1, inf\), got 0"):
        check_int("max_iter", 0, low=1)
    with pytest.raises(InvalidInputError, match=r"an integer in \(-inf, 5\], got 6"):
        check_int("k", 6, high=5)


def test_check_range_refuses_booleans() -> None:
    for flag in (True, np.bool_(False)):
        with pytest.raises(InvalidInputError, match="x: expected a real number"):
            check_range("x", flag)


@pytest.mark.parametrize("value", [np.array([[0.1 + 1j, 0.2]]), np.array([[True, False]]),
                                   True, np.bool_(False), 2j])
def test_as_array_refuses_booleans_and_complex_values(value: object) -> None:
    # numpy reads True as 1.0 and drops an imaginary part with only a warning
    with pytest.raises(InvalidInputError, match="real numeric array") as info:
        as_array("Q", value)
    assert info.value.argument == "Q"
    assert ("booleans" if np.asarray(value).dtype.kind == "b" else "complex") in str(info.value)


def test_as_array_keeps_integers_and_a_requested_boolean_dtype() -> None:
    assert as_array("x", np.arange(3)).dtype == np.float64
    assert as_array("mask", np.array([True, False]), dtype=bool).tolist() == [True, False]
