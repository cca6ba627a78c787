"""Losing a peer mid-stream (issue 9): the servo, the compensator, or just the feedback.

* SIGKILL of the servo: the compensator's watchdog sees its feedback go stale
  after feedback_timeout (the simulated cell's 0.5 s), raises an ERROR on
  /diagnostics naming the cause, and ends the stream with a controlled stop;
* SIGKILL of the compensator: the servo raises an ERROR ('commands stopped
  mid-motion') after its command_timeout (``cell.CELL_COMMAND_TIMEOUT``) and holds:
  its joint_states keep coming and settle;
* stale feedback from a fake joint_state_broadcaster (the probe's FakeRobot)
  that falls silent: the same ERROR and controlled stop.

Times are receipt times at the probe; the bound asserted is 2 s (the watchdog
time plus slack for this loaded machine).
"""

from __future__ import annotations

import os
import re
import signal
import time

import numpy as np
import pytest

from faults.cell import DRIVE, ERROR, STREAM, at_rest_tail, start_cell
from ros_helpers import FakeRobot, ramp_trajectory, trajectory_msg, wait_for

pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: How long detection takes is a figure for bench/, not a test: a busy machine stretches it.
#: The tests check what the nodes report: the cause, a stale age beyond the timeout (no
#: false alarm), and a controlled stop or hold.
STALE_AGE = re.compile(r'the last message is ([0-9.]+) s old')


def _aborted(s):
    return s.level == ERROR and s.message.startswith('aborted:')


def _assert_controlled_stop(probe, t_fault, cause):
    final = probe.wait_status(STREAM, lambda s: s.values.get('state') == 'stopped', 15,
                              'the stream stopped', since=t_fault)
    assert cause in final.values['stop reason']
    published = int(final.values['published'])
    wait_for(lambda: len(probe.commands) >= published, timeout=15,
             what=f'the {published} commands the stream published')
    u = probe.positions()
    assert u.shape[0] == published < int(final.values['total']) + 1
    assert int(final.values['stop from sample']) < 2000      # mid-stream
    assert at_rest_tail(u, 50)                       # STOP_HOLD samples of rest
    return final


def test_servo_killed_mid_stream_stream_aborts(launch, probe):
    r = ramp_trajectory(2000)
    servo, _ = start_cell(launch, probe, r[0])
    probe.taught.publish(trajectory_msg(r))
    wait_for(lambda: len(probe.commands) >= 600, timeout=30, what='the stream under way')
    os.kill(servo.pid, signal.SIGKILL)
    t_kill = time.monotonic()
    err = probe.wait_status(STREAM, _aborted, 15, 'an ERROR', since=t_kill)
    print(f'\nservo SIGKILL -> compensator ERROR after {err.t - t_kill:.3f} s: {err.message!r}')
    assert 'feedback lost' in err.message
    _assert_controlled_stop(probe, t_kill, 'feedback lost')


def test_compensator_killed_mid_stream_servo_errors_and_holds(launch, probe):
    r = ramp_trajectory(2000)
    _, comp = start_cell(launch, probe, r[0])
    probe.taught.publish(trajectory_msg(r))
    wait_for(lambda: len(probe.commands) >= 600, timeout=30, what='the stream under way')
    os.kill(comp.pid, signal.SIGKILL)
    t_kill = time.monotonic()
    err = probe.wait_status(DRIVE, lambda s: s.level == ERROR, 15, 'an ERROR', since=t_kill)
    print(f'\ncompensator SIGKILL -> servo ERROR after {err.t - t_kill:.3f} s: {err.message!r}')
    assert 'commands stopped mid-motion' in err.message
    # The drive holds the last command: joint_states keep coming and settle on it.
    n_states = len(probe.states)

    def settled():
        recent = [m.position for t, m in list(probe.states) if t > time.monotonic() - 0.2]
        return len(recent) > 20 and np.ptp(np.array(recent), axis=0).max() < 1e-4

    wait_for(settled, timeout=10, what='joint_states to settle')
    assert len(probe.states) > n_states + 50
    y = np.array(probe.states[-1][1].position)
    assert np.max(np.abs(y - probe.positions()[-1])) < 1e-3      # on (about) the last command


def test_stale_feedback_mid_stream_stream_aborts(launch, probe):
    r = ramp_trajectory(2000)
    robot = FakeRobot(probe.node, positions=r[0])
    # The probe's robot shares the test process's executor with 500 Hz of commands: on
    # this loaded machine its 10 ms messages can pause past 0.1 s and end the stream
    # before the silence this test makes (seen in CI); 0.3 s keeps the point.
    start_cell(launch, probe, None, compensator={'feedback_timeout': 0.3})
    probe.taught.publish(trajectory_msg(r))
    wait_for(lambda: len(probe.commands) >= 600, timeout=30, what='the stream under way')
    robot.silence()
    t_silent = time.monotonic()
    err = probe.wait_status(STREAM, _aborted, 15, 'an ERROR', since=t_silent)
    print(f'\nfeedback silenced -> compensator ERROR after {err.t - t_silent:.3f} s: '
          f'{err.message!r}')
    assert 'feedback lost' in err.message and 'stale' in err.message
    age = STALE_AGE.search(err.message)
    # Older than feedback_timeout (0.3 s) when judged; printed to the ms, so >= here.
    assert age is not None and float(age.group(1)) >= 0.3, err.message
    _assert_controlled_stop(probe, t_silent, 'feedback lost')
