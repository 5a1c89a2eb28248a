"""Contextual ProMP conditioned on a context, then constrained, in one call.

``p(v | s) = N(mu_v + K (s - mu_s), S_vv - K S_sv)`` (math.md, "Contextual ProMP",
:meth:`promplan.solvers.contextual_promp.ContextualProMP.condition_context`) gives an
ordinary ProMP for the context s (a goal, an obstacle pose...), which is then conditioned
on the via-points and constrained by :func:`condition_constrained`.

Clearance constraints depend only on the basis, the projection and the offset of the
ProMP (not on its mean or covariance), so they can be built once on
``model.promp``; when the scene itself depends on the context (an obstacle pose in s),
pass a callable ``clearance(promp, context) -> constraints`` instead.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from promplan.errors import InvalidInputError
from promplan.solvers.constrained.conditioning import condition_constrained
from promplan.solvers.constrained.result import ConstrainedResult
from promplan.validation import as_array, describe

__all__ = ["condition_contextual_constrained"]


def condition_contextual_constrained(
    model: Any,
    context: Any,
    *,
    clearance: Sequence[Any] | Any | Callable[[Any, Any], Any] = (),
    **kwargs: Any,
) -> ConstrainedResult:
    """Condition a contextual ProMP on ``context`` and constrain the result.

    Parameters
    ----------
    model : ContextualProMP
        From :func:`promplan.solvers.contextual_promp.fit_contextual_promp`.
    context : (c,) array
        The context s.
    clearance : constraints, or callable ``(promp, context) -> constraints``
        Built on ``model.promp`` (same basis), or per context by the callable.
    **kwargs
        Every other argument of :func:`condition_constrained` (via_points, limits,
        walls, alpha, steps, robot, options, warm_start, covariance, deadline: a
        :class:`~promplan.deadline.Deadline` checked in the solver's iterations,
        limits_along, limit_check_phases, limit_rounds: the joint limits checked and
        refined along the whole movement, on by default).

    Returns
    -------
    ConstrainedResult
        ``result.promp`` is the constrained ProMP for this context.

    Raises
    ------
    InvalidInputError
        A model without ``condition_context``, a context of the wrong shape or with NaN.
    """
    if not hasattr(model, "condition_context") or not hasattr(model, "n_context"):
        raise InvalidInputError("model", "a ContextualProMP", describe(model))
    s = as_array("context", context, (int(model.n_context),))
    promp = model.condition_context(s)
    cons: Any = clearance(promp, s) if callable(clearance) and not hasattr(clearance, "linearize") \
        else clearance
    return condition_constrained(promp, clearance=cons, **kwargs)
