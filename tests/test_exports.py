"""The subpackages re-export their main names lazily (``from promplan.solvers import
ProMP``), each the very object of its module, without importing every module up front."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from promplan.exports import lazy_exports

PACKAGES = ("promplan.solvers", "promplan.geometry", "promplan.service", "promplan.clients")


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_name_is_its_modules_object(package: str) -> None:
    pkg = importlib.import_module(package)
    assert pkg.__all__ and sorted(pkg.__all__) == pkg.__all__ == dir(pkg)
    for name in pkg.__all__:
        value = getattr(pkg, name)
        owner = importlib.import_module(value.__module__) if hasattr(value, "__module__") \
            else None
        if owner is not None and hasattr(owner, name):
            assert getattr(owner, name) is value, f"{package}.{name}"
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        pkg.no_such_name  # noqa: B018


def test_readme_style_imports() -> None:
    from promplan.clients import Client
    from promplan.clients.client import Client as ClientDirect
    from promplan.geometry import load_robot
    from promplan.service import attach, serve
    from promplan.solvers import ProMP, condition_constrained, fit_promp, solve_reps
    from promplan.solvers.promp import ProMP as ProMPDirect

    assert Client is ClientDirect and ProMP is ProMPDirect
    assert all(callable(f) for f in (load_robot, serve, attach, fit_promp, solve_reps,
                                     condition_constrained))
    from promplan.solvers import promp  # a submodule still imports as one

    assert promp.ProMP is ProMP


def test_importing_a_package_imports_none_of_its_heavy_modules() -> None:
    code = ("import sys, promplan.solvers, promplan.geometry; "
            "print(sorted(m for m in sys.modules if m.startswith(("
            "'promplan.solvers.', 'promplan.geometry.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


def test_a_name_under_two_modules_is_refused() -> None:
    with pytest.raises(ValueError, match="'x' is listed under both 'a' and 'b'"):
        lazy_exports("pkg", {"a": ("x",), "b": ("x", "y")})
