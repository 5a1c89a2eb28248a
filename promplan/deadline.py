"""Time budgets that long computations check while they run.

Iterative solvers (EM fits, the constrained-conditioning SQP, MuJoCo validation, the
``plan`` pipeline) take ``deadline=`` (a :class:`Deadline`, or None for no budget) and
call :meth:`Deadline.check` once per iteration or chunk of work, so a request whose
budget runs out stops within one iteration instead of running to completion. The check
costs one clock read.

Example::

    from promplan.deadline import Deadline
    fit_promp(demos, 20, method="em", deadline=Deadline.after(0.5))  # 500 ms at most
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from promplan.errors import DeadlineReached, InvalidInputError

__all__ = ["Deadline", "check_deadline"]


@dataclass(frozen=True)
class Deadline:
    """An absolute deadline on the wall clock.

    Attributes
    ----------
    at : float
        ``time.time()`` [s] after which the work is useless. Wall-clock time, so a
        deadline received from another process (relative budget plus receipt time) means
        the same instant here.
    """

    at: float

    def __post_init__(self) -> None:
        if isinstance(self.at, bool) or not isinstance(self.at, (int, float)) or (
                math.isnan(self.at)):
            raise InvalidInputError("deadline", "a time.time() value [s]", repr(self.at))

    @classmethod
    def after(cls, seconds: float) -> Deadline:
        """The deadline ``seconds`` [s] from now (<= 0: already passed)."""
        return cls(time.time() + float(seconds))

    def remaining(self) -> float:
        """Seconds left [s] (negative once passed)."""
        return self.at - time.time()

    def expired(self) -> bool:
        """Whether the deadline has passed."""
        return time.time() >= self.at

    def check(self, stage: str) -> None:
        """Raise :class:`~promplan.errors.DeadlineReached` naming ``stage`` if passed."""
        now = time.time()
        if now >= self.at:
            raise DeadlineReached(stage, now - self.at)


def check_deadline(deadline: Deadline | None, stage: str) -> None:
    """:meth:`Deadline.check` that accepts None (no budget)."""
    if deadline is not None:
        deadline.check(stage)
