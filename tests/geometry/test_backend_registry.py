"""The collision backend registry: both built-in backends whatever was imported first."""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.parametrize("first", ["coal_backend", "fcl_backend", "backend"])
def test_both_builtin_backends_are_available_after_any_import(first: str) -> None:
    """In a fresh interpreter importing one backend module first (an import of
    coal_backend alone used to leave "fcl" unknown: the registry was filled only
    when empty)."""
    code = (f"import promplan.geometry.collision.{first}\n"
            "from promplan.geometry.collision.backend import available_backends\n"
            "print(available_backends())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "('coal', 'fcl')"
