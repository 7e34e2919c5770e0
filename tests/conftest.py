"""Fixtures shared by the test modules."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.harness import Stack


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[Stack]:
    """A real-process Stack in the test's directory; its processes are stopped after the test."""
    with Stack(tmp_path) as s:
        yield s
