"""Early ends asked for from outside (issue 9): ``~/stop`` and SIGINT mid-stream.

Either way the command comes to rest (the last commands are equal) within the
stop distance: after the stop request, the commands already in flight (the
nominal samples published before the stop took over, located by comparing
with compensate() of the trajectory) and then at most v^2 / (2 a) + |v| T per
joint, v from the last two nominal commands, a = max_acceleration (1.5 rad/s^2,
the default); every step of the stop decelerates by at most a. SIGINT also
ends the process with code 0 within 2 s and without a traceback.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from std_srvs.srv import Trigger

from faults.cell import MAX_ACCELERATION, STREAM, T, at_rest_tail, nominal_commands, start_cell
from ros_helpers import ramp_trajectory, trajectory_msg, wait_for

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _check_stop(u, nominal, n_request):
    """The commands ``u`` after a stop requested when ``n_request`` had been received;
    returns the index of the first stop sample."""
    differs = np.flatnonzero(np.any(np.abs(u - nominal[:u.shape[0]]) > 1e-12, axis=1))
    assert differs.size, 'the stream was not stopped early'
    tail = int(differs[0])
    assert n_request <= tail < nominal.shape[0]
    np.testing.assert_allclose(u[:tail], nominal[:tail], rtol=0, atol=1e-15)
    v = (u[tail - 1] - u[tail - 2]) / T
    # All joints reach rest on the same sample (the path is not bent): the stop time is
    # the leading joint's |v| / a, and each joint travels |v_j| t_stop / 2 (plus at most
    # half a period of rounding); for the leading joint this is v^2 / (2 a) + |v| T.
    t_stop = np.max(np.abs(v)) / MAX_ACCELERATION
    bound = np.abs(v) * (t_stop / 2 + T)
    lead = int(np.argmax(np.abs(v)))
    assert bound[lead] == pytest.approx(v[lead]**2 / (2 * MAX_ACCELERATION) + abs(v[lead]) * T)
    in_flight = np.abs(u[tail - 1] - u[n_request - 1])
    travel = np.abs(u[-1] - u[n_request - 1])
    print(f'\nstop requested after sample {n_request - 1}, stop from sample {tail}: '
          f'v = {v.round(4).tolist()} rad/s, travel after the request {travel.tolist()} rad '
          f'(in flight {in_flight.tolist()}, stop bound {bound.tolist()})')
    assert np.all(np.abs(u[-1] - u[tail - 1]) <= bound + 1e-12)
    assert np.all(travel <= in_flight + bound + 1e-12)
    accel = np.abs(np.diff(u[tail - 2:], n=2, axis=0)) / T**2
    assert accel.max() <= MAX_ACCELERATION * (1 + 1e-6)
    assert at_rest_tail(u, 50)
    return tail


def _start(launch, probe):
    r = ramp_trajectory(2000)
    _, comp = start_cell(launch, probe, r[0])
    probe.taught.publish(trajectory_msg(r))
    try:
        wait_for(lambda: len(probe.commands) >= 800, timeout=30, what='the stream under way')
    except pytest.fail.Exception:
        pytest.fail(f'the stream did not get under way ({len(probe.commands)} commands):\n'
                    f'{comp.output()[-3000:]}')
    return comp, nominal_commands(r)


def _wait_published(probe, final):
    """Until the probe holds every command the stopped stream says it published."""
    published = int(final.values['published'])
    wait_for(lambda: len(probe.commands) >= published, timeout=15,
             what=f'the {published} commands the stream published')
    return published


def test_stop_service_mid_stream_stops_within_the_stop_distance(launch, probe):
    _, nominal = _start(launch, probe)
    n_request = len(probe.commands)
    t_request = time.monotonic()
    response, latency = probe.call(Trigger, '/ff_compensator/stop')
    assert response.success, response.message
    assert response.message.startswith('stopping: at rest in')
    final = probe.wait_status(STREAM, lambda s: s.values.get('state') == 'stopped', 15,
                              'the stream stopped', since=t_request)
    assert 'stop requested (~/stop)' in final.values['stop reason']
    published = _wait_published(probe, final)
    u = probe.positions()
    assert u.shape[0] == published
    tail = _check_stop(u, nominal, n_request)
    assert tail == int(final.values['stop from sample'])
    again, _ = probe.call(Trigger, '/ff_compensator/stop')
    assert not again.success and again.message == 'not streaming'


def test_sigint_mid_stream_stops_and_exits_cleanly(launch, probe):
    comp, nominal = _start(launch, probe)
    n_request = len(probe.commands)
    os.kill(comp.pid, signal.SIGINT)
    code = comp.popen.wait(timeout=60)
    assert code == 0
    output = comp.output()
    assert 'Traceback' not in output, output[-3000:]
    assert 'shutdown; stopping: at rest in' in output
    # The stop ends with its hold at rest: that it arrived is the end of the stream (how
    # long the exit takes is bench/bench_shutdown.py's figure).
    wait_for(lambda: at_rest_tail(probe.positions(), 50), timeout=15,
             what='the stop and its hold at rest')
    _check_stop(probe.positions(), nominal, n_request)
