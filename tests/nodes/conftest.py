"""Fixtures for tests that run real nodes in this process (helpers in tests/ros_helpers.py)."""

from __future__ import annotations

from typing import Iterator

import pytest

from ros_helpers import Graph


@pytest.fixture
def graph() -> Iterator[Graph]:
    g = Graph()
    try:
        yield g
    finally:
        g.close()
