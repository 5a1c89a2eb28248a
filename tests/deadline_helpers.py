"""A deadline whose clock ticks in stages, for the deadline tests of every package."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from promplan.deadline import Deadline
from promplan.errors import DeadlineReached

__all__ = ["ExpiresAtStage"]


@dataclass(frozen=True)
class ExpiresAtStage(Deadline):
    """A deadline whose clock ticks in stages: it passes at the first check whose stage
    starts with ``stage`` (the wall clock plays no part); ``seen`` records every stage
    checked. Lets a test stop a solver at a stage only a particular schedule reaches
    (a refinement round, a bisection step) and see where it checks."""

    at: float = math.inf
    stage: str = ""
    seen: list[str] = field(default_factory=list)

    def check(self, stage: str) -> None:
        self.seen.append(stage)
        if stage.startswith(self.stage):
            raise DeadlineReached(stage, 0.0)
