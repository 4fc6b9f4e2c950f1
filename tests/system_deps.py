"""What some tests need from the machine beyond Python, and what they say without it.

`.ci/install-test-deps` (which README.md's test command and .ci/run call) installs it;
what it could not provide, it names with the reason in `.ci/missing-test-deps`. A test
that lacks something skips with that reason only where the file names it: anywhere
else the machine was not set up as the test command sets it up, and the test fails.
"""

from __future__ import annotations

from pathlib import Path
from typing import NoReturn

import pytest

INSTALL = ".ci/install-test-deps"
MARKER = Path(__file__).resolve().parent.parent / ".ci" / "missing-test-deps"


def reasons() -> dict[str, str]:
    """need → why the install script could not provide it."""
    if not MARKER.is_file():
        return {}
    out = {}
    for line in MARKER.read_text().splitlines():
        need, sep, why = line.partition(": ")
        if sep:
            out[need.strip()] = why.strip()
    return out


def unavailable(needs: list[str], problem: str) -> NoReturn:
    """Skip if the install script said why it could not provide every one of `needs`;
    fail otherwise."""
    known = reasons()
    if needs and all(n in known for n in needs):
        why = "; ".join(f"{n}: {known[n]}" for n in needs)
        pytest.skip(f"{problem}, which {INSTALL} could not provide ({why})")
    pytest.fail(f"{problem}: run {INSTALL} first (as root it installs what is missing)")
