"""Faults that used to end "all is well" (issue 18), each as a cell of real processes.

Each case is the tester's reproduction; the other items have theirs in this folder
(``test_model_watch``: a refused joint, the wrong joint order; ``test_stall``: a stall
beyond the robot's command timeout) or, where a process adds nothing, in tests/nodes.

* a header.stamp an hour ahead locked the node until a restart: refused, naming the
  bound, and the next trajectory streams;
* ``max_acceleration:=1e-9`` was accepted (a cancel then asked for 115 GiB): the node
  does not start, one FATAL line naming the bound;
* two compensators on one domain both streamed the same trajectory (10,130 commands to
  one servo): each refuses, naming the other, and the servo never moves;
* effort in the points was ignored, and a last point at 0.5 rad/s was accepted and ended
  in a single-sample step: both refused, naming the field;
* with ``output: trajectory``, a controller killed mid-goal left 45 s of silence and a
  goal that never ended: the trajectory ends 'stopped', naming the lost feedback and the
  controller that did not answer.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from faults.cell import DRIVE, ERROR, SELECTION, STREAM, settle_samples, start_cell, wait_alive
from ros_helpers import ramp_trajectory, trajectory_msg, wait_for

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _rejected(s):
    return s.level == ERROR and s.message.startswith('taught_data rejected')


def _seen(probe, since: float) -> str:
    """The statuses heard since ``since``, for a failure's message."""
    return '\n'.join(f'{s.name} [{s.level}] {s.message}' for s in list(probe.statuses)
                     if s.t >= since and 'drive' not in s.name)


def test_a_stamp_an_hour_ahead_is_refused_and_the_node_stays_free(launch, probe):
    """On ~/joint_trajectory, whose header.stamp says when to start (a JTC's rule; the
    planner's taught_data starts now)."""
    from trajectory_msgs.msg import JointTrajectory

    r = ramp_trajectory(300)
    start_cell(launch, probe, r[0])
    pub = probe.node.create_publisher(JointTrajectory, '/ff_compensator/joint_trajectory', 10)
    wait_for(lambda: pub.get_subscription_count() >= 1, what='~/joint_trajectory matched')
    ahead = trajectory_msg(r)
    ahead.header.stamp.sec = int(time.time()) + 3600
    t0 = time.monotonic()
    pub.publish(ahead)
    try:
        err = probe.wait_status(SELECTION, lambda s: s.level == ERROR
                                and 'rejected' in s.message, 30, 'the rejection', since=t0)
    except pytest.fail.Exception:
        pytest.fail(f'no rejection; heard:\n{_seen(probe, t0)}')
    print(f'\n{err.message}')
    assert 'beyond the longest start wait of 60 s' in err.message
    probe.assert_nothing_streamed(since=err.t)
    # Not busy: the next trajectory (stamp 0: now) streams to its end.
    t1 = time.monotonic()
    pub.publish(trajectory_msg(r))
    final = probe.wait_status(STREAM, lambda s: s.values.get('state') in ('complete',
                                                                          'stopped'),
                              60, 'the stream ended', since=t1)
    assert final.values['state'] == 'complete', final.values.get('stop reason')
    assert int(final.values['published']) == r.shape[0] + settle_samples(r)


def test_a_deceleration_no_stop_can_use_is_refused_at_start(launch):
    comp = launch('ff_compensator', {'max_acceleration': 1e-9})
    code = comp.popen.wait(60)
    lines = [line for line in comp.output().splitlines() if '[FATAL]' in line]
    assert code != 0
    assert len(lines) == 1, comp.output()[-2000:]
    assert ('max_acceleration must be a finite number >= 0.01 rad/s^2, got 1e-09'
            in lines[0])
    assert 'Traceback' not in comp.output()


def test_two_compensators_on_one_robot_both_refuse(launch, probe):
    r = ramp_trajectory(300)
    start_cell(launch, probe, r[0])                                # servo + ff_compensator
    rival = launch('ff_compensator', {'start_delay': 0.1, 'feedback_timeout': 0.5,
                                      'robot_command_timeout': 1.0},
                   {'__node': 'ff_compensator_b'})

    def sees_the_other(node: str) -> bool:
        latest = probe.latest(f'{node}: stream')
        return latest is not None and latest.values.get('other commanders', 'none') != 'none'

    # Each says in its stream status that it sees the other (discovery is complete).
    wait_alive([rival], lambda: sees_the_other('/ff_compensator')
               and sees_the_other('/ff_compensator_b')
               and probe.taught.get_subscription_count() >= 2, 60,
               'each compensator seeing the other on the command stream')
    steps = probe.latest(DRIVE)
    assert steps is not None
    t0 = time.monotonic()
    probe.taught.publish(trajectory_msg(r))

    def refusals() -> dict[str, str]:
        return {s.name.split(':')[0]: s.message for s in list(probe.statuses)
                if s.t >= t0 and s.level == ERROR and s.message.startswith(
                    'not streaming: another publisher commands the robot on '
                    '/modified_taught_data')}

    try:
        wait_for(lambda: len(refusals()) == 2, timeout=30,
                 what='both compensators refusing, each naming the other')
    except pytest.fail.Exception:
        pytest.fail(f'not both refused; heard:\n{_seen(probe, t0)}')
    found = refusals()
    print(f'\n{found}')
    assert '/ff_compensator_b' in found['/ff_compensator']
    assert found['/ff_compensator_b'].count('/ff_compensator') >= 1
    probe.assert_nothing_streamed(since=time.monotonic())
    drive = probe.latest(DRIVE)
    assert drive is not None and drive.values['steps'] == steps.values['steps']


@pytest.mark.parametrize(('defect', 'reason'), [
    ('effort', 'points[0].effort has 2 values: a position stream does not command effort'),
    ('moving end', ('points[299].velocities[0] (joint1) is 0.5 rad/s: a trajectory must '
                    'end at rest')),
])
def test_what_a_position_stream_cannot_honour_is_refused(launch, probe, defect, reason):
    r = ramp_trajectory(300)
    start_cell(launch, probe, r[0])
    msg = trajectory_msg(r)
    for point in msg.points:
        if defect == 'effort':
            point.effort = [0.0, 0.0]
        else:
            point.velocities = [0.0, 0.0]
    if defect == 'moving end':
        msg.points[-1].velocities = [0.5, 0.0]
    t0 = time.monotonic()
    probe.taught.publish(msg)
    err = probe.wait_status(SELECTION, _rejected, 30, 'the rejection', since=t0)
    assert reason in err.message, err.message
    probe.assert_nothing_streamed(since=err.t)


def test_output_trajectory_with_the_controller_killed_ends_the_goal(launch, probe):
    """``output: trajectory`` to a JTC-like controller (servo_sim, command_source
    trajectory) that is SIGKILLed mid-goal: its joint_states stop, the compensator asks it
    for a controlled stop, and as nothing answers it ends the trajectory 'stopped', naming
    both (issue 18, item 7: 45 s of silence and a goal that never ended)."""
    r = ramp_trajectory(2000)                                       # 4 s
    servo = launch('servo_sim', {'joint_names': ['joint1', 'joint2'],
                                 'initial_positions': [float(v) for v in r[0]],
                                 'command_source': 'trajectory', 'command_timeout': 1.0})
    launch('ff_compensator', {'output': 'trajectory', 'start_delay': 0.1,
                              'feedback_timeout': 0.5,
                              'controller_action':
                                  '/joint_trajectory_controller/follow_joint_trajectory'})
    node = probe.node
    wait_alive([servo], lambda: probe.states and probe.latest(STREAM)
               and probe.taught.get_subscription_count() >= 1
               and node.count_subscribers('/joint_states') >= 2, 60,
               'the controller broadcasting and the compensator up')
    t0 = time.monotonic()
    probe.taught.publish(trajectory_msg(r))
    wait_for(lambda: (probe.latest(STREAM) is not None and probe.latest(STREAM).t > t0
                      and int(probe.latest(STREAM).values.get('controller progress', 0))
                      > 200), timeout=30, what='the controller under way')
    os.kill(servo.pid, signal.SIGKILL)
    t_kill = time.monotonic()
    final = probe.wait_status(STREAM, lambda s: s.values.get('state') == 'stopped', 60,
                              'the trajectory ended', since=t_kill)
    reason = final.values.get('stop reason', '')
    print(f'\ncontroller SIGKILL -> stopped after {final.t - t_kill:.3f} s: {reason}')
    assert 'feedback lost' in reason and 'the controller did not answer' in reason, reason
    assert final.level == ERROR
