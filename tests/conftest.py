"""Hypothesis budgets: `ci` (the default, a fixed budget for every run) and `long`
(the separate fuzz run: `HYPOTHESIS_PROFILE=long pytest -q tests/test_fuzz.py`)."""

import os

from hypothesis import settings

settings.register_profile("ci", max_examples=300, deadline=None, derandomize=True)
settings.register_profile("long", max_examples=200_000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
