"""The deadline value type and its mapping to the service's error code."""

from __future__ import annotations

import time

import pytest

from promplan import DeadlineReached, InvalidInputError, PromplanError
from promplan.deadline import Deadline, check_deadline
from promplan.service.dispatch import service_error_from
from promplan.service.errors import DeadlineExceeded


def test_future_deadline_passes_and_counts_down() -> None:
    d = Deadline.after(10.0)
    assert not d.expired()
    assert 9.0 < d.remaining() <= 10.0
    d.check("stage")
    check_deadline(None, "no budget")


def test_passed_deadline_raises_with_stage_and_lateness() -> None:
    d = Deadline(time.time() - 0.25)
    assert d.expired()
    with pytest.raises(DeadlineReached) as info:
        check_deadline(d, "EM iteration 3")
    assert isinstance(info.value, PromplanError)
    assert info.value.stage == "EM iteration 3"
    assert info.value.late >= 0.25
    assert "EM iteration 3" in str(info.value)


@pytest.mark.parametrize("bad", [float("nan"), "soon", None, True])
def test_deadline_must_be_a_time(bad: object) -> None:
    with pytest.raises(InvalidInputError):
        Deadline(bad)  # type: ignore[arg-type]


def test_service_reports_deadline_reached_as_deadline_exceeded() -> None:
    err = service_error_from(DeadlineReached("SQP iteration 2", 0.01))
    assert isinstance(err, DeadlineExceeded)
    assert err.code == "deadline_exceeded"
    assert "SQP iteration 2" in err.message
