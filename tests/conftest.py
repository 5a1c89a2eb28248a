"""Test-suite settings shared by every folder.

Hypothesis runs derandomized by default, so CI draws the same examples on every run
and a red build always means the code changed. Set ``HYPOTHESIS_PROFILE=explore`` to
draw fresh random examples while hunting for bugs; every failure found that way is
pinned with ``@example`` in its test.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("deterministic", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))
