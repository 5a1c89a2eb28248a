"""Load the shared Zenoh test helpers: the same loader as tests/service/conftest.py."""

from __future__ import annotations

import runpy
from pathlib import Path

runpy.run_path(str(Path(__file__).resolve().parent.parent / "service" / "conftest.py"))
