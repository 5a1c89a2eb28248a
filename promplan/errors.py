"""The one exception tree of promplan.

Every error promplan raises on purpose derives from :class:`PromplanError`.
Errors keep the data that explains them (the argument, what was expected and what
came; the problem and the solver result), so callers can react without parsing text.

Subpackages add their own leaves (the service's coded errors, the client's
transport errors) under these branches; they never raise bare ``ValueError``.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ConvergenceError",
    "DeadlineReached",
    "InvalidInputError",
    "ModelError",
    "NoSolutionFound",
    "NotFittedError",
    "PromplanError",
    "SceneError",
    "SolverError",
]


class PromplanError(Exception):
    """Root of every error promplan raises on purpose."""


class InvalidInputError(PromplanError, ValueError):
    """An argument failed validation at the boundary.

    Parameters
    ----------
    argument : str
        Name (or dotted path) of the offending argument, e.g. ``"demos[3]"``.
    expected : str
        What was expected: a shape, a range, a set of valid choices.
    got : str
        What came instead, summarised (shape, dtype, value).
    """

    def __init__(self, argument: str, expected: str, got: str) -> None:
        self.argument = argument
        self.expected = expected
        self.got = got
        super().__init__(f"invalid {argument!s}: expected {expected}, got {got}")


class NotFittedError(PromplanError):
    """A model was used before it was fitted."""


class NoSolutionFound(PromplanError):
    """A solver finished without a usable solution.

    Attributes
    ----------
    problem : Any
        The problem that was posed (kept for inspection and re-solving).
    result : Any
        Whatever the solver returned (status, iterates, residuals).
    """

    def __init__(self, problem: Any, result: Any, message: str = "") -> None:
        self.problem = problem
        self.result = result
        super().__init__(message or f"no solution found: {result!r}")


class ConvergenceError(PromplanError):
    """An iterative method stopped before meeting its tolerance."""

    def __init__(self, message: str, iterations: int = 0, residual: float = float("nan")) -> None:
        self.iterations = iterations
        self.residual = residual
        super().__init__(message)


class DeadlineReached(PromplanError):
    """A computation's time budget ran out and the work was abandoned.

    Attributes
    ----------
    stage : str
        Where the deadline was noticed (``"EM iteration 12"``).
    late : float
        How far past the deadline [s] it was noticed.
    """

    def __init__(self, stage: str, late: float) -> None:
        self.stage = stage
        self.late = late
        super().__init__(f"deadline passed at {stage} ({late * 1e3:.1f} ms late)")


class SolverError(PromplanError):
    """A backend (OSQP, IPOPT, coal, FCL, MuJoCo) failed; the original is ``__cause__``."""


class ModelError(PromplanError):
    """A robot model could not be loaded or used (unsupported element, unknown frame)."""


class SceneError(PromplanError):
    """A scene description is malformed; ``field`` names the bad field path."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"scene field {field!s}: {message}")
