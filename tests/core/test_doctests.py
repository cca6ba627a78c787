"""The numpydoc examples of the core modules run (style habit 6, DESIGN.md section 6)."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ['ff_common.validation', 'ff_common.servo_model', 'ff_common.taught', 'ff_common.deadline', 'servo_sim.drive', 'ff_compensator.compensator',
           'ff_compensator.pole_selection', 'ff_compensator.evaluation']


@pytest.mark.parametrize('name', MODULES)
def test_examples(name):
    """Every ``>>>`` example in the module docstrings gives the documented output."""
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
