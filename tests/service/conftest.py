"""Load the shared Zenoh test helpers (tests/service/*.py) as importable modules."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent.parent / "service"

for _name, _file in (("promplan_zenoh_helpers", "zenoh_helpers.py"),
                     ("promplan_op_examples", "examples.py"),
                     ("promplan_tls_helpers", "tls_helpers.py")):
    if _name not in sys.modules:
        _spec = importlib.util.spec_from_file_location(_name, _HERE / _file)
        assert _spec is not None and _spec.loader is not None
        _module = importlib.util.module_from_spec(_spec)
        sys.modules[_name] = _module
        _spec.loader.exec_module(_module)
