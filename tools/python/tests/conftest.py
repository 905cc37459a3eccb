"""Shared fixtures: a private iceoryx2 domain per test, and the repository's paths."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
_counter = itertools.count()


@pytest.fixture
def domain() -> str:
    """A domain no other test (or engineer's parallel run) uses: processes only meet inside one."""
    return f"pytest_{os.getpid()}_{next(_counter)}"
