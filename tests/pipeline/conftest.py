"""Fixtures of the whole-pipeline tests: one demo run per session, shared by every test
that reads its bag (the demo is the expensive part: four processes, 3.6 s of streaming)."""

from __future__ import annotations

import pytest

from ff_bringup.demo import main as demo_main


@pytest.fixture(scope='session')
def demo_bag(tmp_path_factory):
    """A bag of the reference scenario recorded by ``ros2 run ff_bringup demo`` (read-only)."""
    bag = tmp_path_factory.mktemp('demo') / 'demo_bag'
    code = demo_main(['--output', str(bag)])
    assert code == 0, 'the demo did not deliver every sample'
    return bag
