"""Bounds of the goal rules (ff_compensator.goal, issue 18): a header.stamp may not hold
the node for longer than MAX_START_WAIT; the refusal names the stamp, now and the bound.
The start delay's other rules are the doctests of ``start_delay``."""

from __future__ import annotations

import pytest

from ff_compensator.goal import INVALID_GOAL, MAX_START_WAIT, GoalError, start_delay

NOW = 5_000_000_000


@pytest.mark.parametrize('ahead', [3600.0, float(2**31 - 1)])
def test_a_stamp_far_ahead_is_refused_naming_the_bound(ahead):
    with pytest.raises(GoalError, match=r'beyond the longest start wait of 60 s') as info:
        start_delay(NOW + round(ahead * 1e9), NOW, 1.0, 0.2)
    assert info.value.code == INVALID_GOAL
    assert f'{ahead:.3f} s after now' in str(info.value)


def test_a_stamp_within_the_bound_is_kept():
    assert start_delay(NOW + round(MAX_START_WAIT * 1e9), NOW, 1.0, 0.2) == pytest.approx(
        MAX_START_WAIT, rel=1e-15)
    assert start_delay(NOW + 10**9, NOW, 1.0, 0.2) == pytest.approx(1.0, abs=1e-12)
