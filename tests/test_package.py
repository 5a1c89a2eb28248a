"""The package as a new user meets it: one namespace, one exception tree, a CLI."""

from __future__ import annotations

import importlib
import importlib.util
import os
import subprocess
import sys

import pytest

import promplan
from promplan import InvalidInputError, PromplanError


@pytest.mark.parametrize("name", ["solvers", "geometry", "service", "clients"])
def test_subpackages_import_under_promplan(name: str) -> None:
    module = importlib.import_module(f"promplan.{name}")
    assert module.__name__ == f"promplan.{name}"


@pytest.mark.parametrize("bare", ["service", "solvers", "geometry", "clients"])
def test_no_bare_top_level_modules_installed(bare: str) -> None:
    # Run in a fresh interpreter from a neutral directory: the installed distribution
    # must not put a bare `service` (etc.) on sys.path.
    code = f"import importlib.util, sys; sys.exit(importlib.util.find_spec({bare!r}) is not None)"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    result = subprocess.run([sys.executable, "-c", code], cwd="/", env=env, check=False)
    assert result.returncode == 0, f"a bare top-level module {bare!r} is importable"


def test_exception_tree_is_rooted() -> None:
    for name in promplan.__all__:
        obj = getattr(promplan, name)
        if isinstance(obj, type) and issubclass(obj, Exception):
            assert issubclass(obj, PromplanError)
    err = InvalidInputError("Y", "shape (100, 7)", "shape (3,)")
    assert "Y" in str(err) and "(100, 7)" in str(err) and "(3,)" in str(err)
    assert isinstance(err, ValueError)


def test_cli_help_lists_subcommands() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "promplan", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "promplan" in out
    from promplan.clients.cli import build_parser

    _, loaded = build_parser()
    for name in loaded:
        assert name in out
