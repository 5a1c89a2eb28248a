"""Lazy re-exports of a package's main names from its modules (PEP 562).

``from promplan.solvers import ProMP`` works without ``promplan.solvers`` importing every
module up front (the service's workers and the command line import only what they use):
a name is imported from its module on first access.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(package: str, sources: Mapping[str, Sequence[str]]
                 ) -> tuple[Callable[[str], Any], Callable[[], list[str]], list[str]]:
    """``(__getattr__, __dir__, __all__)`` for ``package`` re-exporting, for each module
    name (relative to ``package``) in ``sources``, the names listed.

    Raises
    ------
    ValueError
        A name listed under two modules.
    """
    module_of: dict[str, str] = {}
    for module, names in sources.items():
        for name in names:
            if name in module_of:
                raise ValueError(f"{package}: {name!r} is listed under both "
                                 f"{module_of[name]!r} and {module!r}")
            module_of[name] = module
    names = sorted(module_of)

    def __getattr__(name: str) -> Any:
        module = module_of.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{package}.{module}"), name)

    def __dir__() -> list[str]:
        return names

    return __getattr__, __dir__, list(names)
