"""Validation of the plain-dict (JSON) records of the primitives' ``from_dict``.

Every serialised primitive is a dict with a ``type`` tag (e.g. "promplan.promp"), a
``version`` and its fields; :func:`check_record` rejects anything else with an
:class:`~promplan.errors.InvalidInputError` naming what is missing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from promplan.errors import InvalidInputError
from promplan.validation import describe

__all__ = ["check_record"]


#: Record versions ``from_dict`` reads (a missing ``version`` is version 1).
SUPPORTED_VERSIONS = frozenset({1})


def check_record(data: Any, type_tag: str, required: Sequence[str], what: str) -> dict[str, Any]:
    """Check that ``data`` is a record of ``type_tag`` holding the ``required`` keys.

    A missing ``type`` is accepted (hand-written records); a different one is not.

    Raises
    ------
    InvalidInputError
        ``data`` is not a dict, has another type tag, or lacks required keys.
    """
    if not isinstance(data, dict):
        raise InvalidInputError("data", f"a dict ({what}.to_dict form)", describe(data))
    if data.get("type", type_tag) != type_tag:
        raise InvalidInputError("data.type", repr(type_tag), repr(data.get("type")))
    missing = [k for k in required if k not in data]
    if missing:
        raise InvalidInputError("data", f"keys {missing}", repr(sorted(data)))
    version = data.get("version", 1)
    if isinstance(version, bool) or version not in SUPPORTED_VERSIONS:
        raise InvalidInputError("data.version", f"a supported record version "
                                f"{sorted(SUPPORTED_VERSIONS)}", repr(version))
    return data
