"""Starts the cell contract refuses, or makes safe (issue 9).

* the robot far from r[0] (0.3 and 1.9 rad away): refused with an ERROR on
  'ff_compensator: selection' naming each joint, its actual and its expected
  position, nothing streamed; with ``approach:=true`` streamed from where the
  robot is, without a saturated sample and with |w| <= w_max on every step;
* start:=on_service, a valid trajectory and then an invalid one (a NaN):
  ~/start answers success false and nothing is streamed (the rejection
  forgets the earlier trajectory); a valid one afterwards starts;
* a trajectory naming joints the servo does not have, under the default
  configuration (joint_names empty): rejected naming them.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from std_srvs.srv import Trigger

from faults.cell import (DRIVE, ERROR, SELECTION, STREAM, W_MAX, saturated_samples,
                         settle_samples, start_cell)
from ros_helpers import FakeRobot, ramp_trajectory, trajectory_msg, wait_for

pytestmark = [pytest.mark.ros, pytest.mark.slow]

OFFSET = np.array([0.3, -1.9])          # where the robot is, relative to r[0] [rad]


def _rejected(s):
    return s.level == ERROR and s.message.startswith('taught_data rejected')


def test_start_far_from_r0_is_refused(launch, probe):
    r = ramp_trajectory(500)
    y0 = r[0] + OFFSET
    start_cell(launch, probe, y0)
    t0 = time.monotonic()
    probe.taught.publish(trajectory_msg(r))
    err = probe.wait_status(SELECTION, _rejected, 20, 'the rejection', since=t0)
    print(f'\n{err.message}')
    for name, actual, expected in zip(('joint1', 'joint2'), y0, r[0], strict=True):
        assert (f'{name} is at {actual:.6f} rad, the trajectory starts at {expected:.6f} rad'
                in err.message)
    probe.assert_nothing_streamed(since=err.t)


def test_start_far_from_r0_with_approach_streams_within_w_max(launch, probe):
    r = ramp_trajectory(500)
    y0 = r[0] + OFFSET
    # feedback_timeout 0.5 s: not the watchdog under test; this loaded VM delays the
    # lockstep servo's answers by over 0.1 s at times (a 'feedback lost' abort).
    start_cell(launch, probe, y0, compensator={'approach': True, 'feedback_timeout': 0.5})
    t0 = time.monotonic()
    probe.taught.publish(trajectory_msg(r))
    final = probe.wait_status(STREAM, lambda s: s.values.get('state') in ('complete', 'stopped'),
                              60, 'the stream ended', since=t0)
    assert final.values['state'] == 'complete', final.values.get('stop reason', final.values)
    approach = int(final.values['approach samples'])
    rest = probe.wait_status(DRIVE, lambda s: s.values.get('state') == 'at rest', 30,
                             'the drive at rest', since=final.t)
    probe.wait_heard(final, rest)
    u = probe.positions()
    w = np.array([m.velocity for _, m in list(probe.inputs)])
    print(f'\napproach: {approach} samples ({approach * 0.002:.3f} s), {u.shape[0]} streamed, '
          f'max |w| {np.max(np.abs(w)):.4f} rad/s over {w.shape[0]} steps, saturated '
          f'{saturated_samples(rest)}')
    tail = int(probe.latest(SELECTION).values['settling tail'].split()[0])
    assert tail > 0                                            # r_end held, to rest
    assert u.shape[0] == approach + r.shape[0] + tail == int(final.values['published'])
    assert np.max(np.abs(u[-1] - r[-1])) <= 1e-9                # ends at rest on r_end
    assert np.max(np.abs(u[-1] - u[-2])) <= 1e-6 * 0.002
    assert np.max(np.abs(u[0] - y0)) <= 0.01                   # starts where the robot is
    assert w.shape[0] >= u.shape[0]
    assert np.max(np.abs(w)) <= W_MAX
    assert saturated_samples(rest) == 0


def test_rejection_then_start_service_streams_nothing(launch, probe):
    r = ramp_trajectory(300)
    FakeRobot(probe.node, positions=r[0])
    start_cell(launch, probe, None, compensator={'start': 'on_service'})
    t0 = time.monotonic()
    probe.taught.publish(trajectory_msg(r))
    probe.wait_status(SELECTION, lambda s: s.level == 0 and s.message.startswith('mu ='), 20,
                      'the valid trajectory prepared', since=t0)
    bad = trajectory_msg(r)
    bad.points[100].positions[1] = math.nan
    t1 = time.monotonic()
    probe.taught.publish(bad)
    err = probe.wait_status(SELECTION, _rejected, 20, 'the rejection', since=t1)
    print(f'\n{err.message}')
    response, _ = probe.call(Trigger, '/ff_compensator/start')
    assert not response.success
    assert 'no valid trajectory' in response.message
    probe.assert_nothing_streamed(since=time.monotonic())
    # The node is not wedged: the next valid trajectory starts on ~/start.
    t2 = time.monotonic()
    probe.taught.publish(trajectory_msg(r))
    probe.wait_status(SELECTION, lambda s: s.level == 0 and s.message.startswith('mu ='), 20,
                      'the valid trajectory prepared', since=t2)
    response, _ = probe.call(Trigger, '/ff_compensator/start')
    assert response.success, response.message
    tail = settle_samples(r)                                   # r, then its settling tail
    wait_for(lambda: len(probe.commands) == r.shape[0] + tail, timeout=20,
             what='the whole stream')


def test_unknown_joints_are_rejected_naming_them(launch, probe):
    r = ramp_trajectory(300)
    start_cell(launch, probe, r[0])                            # joint1, joint2
    t0 = time.monotonic()
    probe.taught.publish(trajectory_msg(r, names=('shoulder', 'elbow')))
    err = probe.wait_status(SELECTION, _rejected, 20, 'the rejection', since=t0)
    print(f'\n{err.message}')
    assert "['shoulder', 'elbow']" in err.message
    assert 'joint1' in err.message and 'joint2' in err.message    # the joints heard
    probe.assert_nothing_streamed(since=err.t)


def test_refusal_message_is_well_formed():
    from ff_compensator.feedback import StartStateError, check_start

    with pytest.raises(StartStateError) as exc:
        check_start([0.3, -1.7], [0.0, 0.2], ['joint1', 'joint2'], 0.01)
    message = str(exc.value)
    assert message.count('(') == message.count(')'), message
