"""The bag's report shows how the stream went (issue 9, stall policy): the stalls, their
length and the policy, read back from the compensator's recorded stream status."""

from __future__ import annotations

import pytest
from ff_bringup.report import report_numbers, stream_numbers
from ff_bringup.run_data import evaluate, load_run

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_report_carries_the_recorded_stream_status(demo_bag):
    run = load_run(demo_bag)
    assert run.stream['state'] == 'complete' and run.stream['on_stall'] == 'shift'
    numbers = report_numbers(run, metrics=evaluate(run))
    stream = numbers['stream']
    assert stream == stream_numbers(run.stream)
    tail = int(run.selection['settling tail'].split()[0])     # r, then its settling tail
    assert stream['published'] == stream['total'] == run.taught.shape[0] + tail
    assert stream['stalls'] == int(run.stream['stalls']) >= 0
    assert stream['worst_stall_ms'] <= stream['stall_time_ms'] + 1e-9
    assert stream['stop_reason'] == ''
    if stream['stalls'] == 0:
        assert stream['shifted_ms'] == 0.0
    else:                           # under shift, every stall re-times the rest
        assert stream['shifted_ms'] == pytest.approx(stream['stall_time_ms'], abs=1e-3)


def test_stream_numbers_of_a_stopped_stream():
    status = {'state': 'stopped', 'published': '950', 'total': '950', 'late': '3',
              'max lateness [ms]': '301.000', 'stalls': '1', 'stall time [ms]': '301.000',
              'worst stall [ms]': '301.000', 'shifted [ms]': '301.000', 'on_stall': 'abort',
              'stop reason': 'aborted: stall of 301.0 ms (on_stall: abort)',
              'stop from sample': '700'}
    got = stream_numbers(status)
    assert (got['state'], got['stalls'], got['on_stall']) == ('stopped', 1, 'abort')
    assert got['worst_stall_ms'] == 301.0 and got['stop_reason'].startswith('aborted: stall')
