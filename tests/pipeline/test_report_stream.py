"""The bag's report shows how the stream went (issue 9, stall policy): the stalls, their
length and the policy, read back from the compensator's recorded stream status."""

from __future__ import annotations

import numpy as np
import pytest

from ff_bringup.report import report_numbers, stream_numbers
from ff_bringup.run_data import evaluate, load_run


@pytest.mark.ros
@pytest.mark.slow
def test_report_carries_the_recorded_stream_status(demo_bag):
    """The report's stream block against what the bag shows by itself: the commands it
    holds, the gaps between their stamps (every gap beyond T is a stall that re-timed
    the rest, on_stall: shift), and the compensator's recorded status text."""
    run = load_run(demo_bag)
    assert run.stream['state'] == 'complete' and run.stream['on_stall'] == 'shift'
    stream = report_numbers(run, metrics=evaluate(run))['stream']
    tail = int(run.selection['settling tail'].split()[0])     # r, then its settling tail
    assert stream['state'] == 'complete' and stream['on_stall'] == 'shift'
    assert stream['published'] == stream['total'] == run.commands.count \
        == run.taught.shape[0] + tail
    gaps_ns = np.diff(run.commands.stamps) - round(run.period * 1e9)
    stretched = gaps_ns[gaps_ns > 0]
    assert stream['stalls'] >= stretched.size              # a stall can also cost no gap
    assert stream['shifted_ms'] == pytest.approx(stretched.sum() * 1e-6, abs=1e-3)
    assert stream['worst_stall_ms'] <= stream['stall_time_ms'] + 1e-9
    assert stream['stop_reason'] == ''
    for key, recorded in (('late', 'late'), ('max_lateness_ms', 'max lateness [ms]'),
                          ('stall_time_ms', 'stall time [ms]')):
        assert stream[key] == float(run.stream[recorded]), key


def test_stream_numbers_of_a_stopped_stream():
    status = {'state': 'stopped', 'published': '950', 'total': '950', 'late': '3',
              'max lateness [ms]': '301.000', 'stalls': '1', 'stall time [ms]': '301.000',
              'worst stall [ms]': '301.000', 'shifted [ms]': '301.000', 'on_stall': 'abort',
              'stop reason': 'aborted: stall of 301.0 ms (on_stall: abort)',
              'stop from sample': '700'}
    got = stream_numbers(status)
    assert (got['state'], got['stalls'], got['on_stall']) == ('stopped', 1, 'abort')
    assert got['worst_stall_ms'] == 301.0 and got['stop_reason'].startswith('aborted: stall')
