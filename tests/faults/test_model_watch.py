"""The model watchdog in a cell (issue 18): the compensator predicts the robot's response
from the commands it sent, and stops a stream the robot does not follow.

A servo_sim process stands in for a forward_position_controller (``command_source:
forward``, its own 2 ms clock) on joint1 and joint2; the compensator publishes its
commands there in ``command_joints`` order.

* ``command_joints`` in the wrong order: the drive gets joint2's position for joint1 and
  the other way round, a 0.2 rad step on each. The stream is aborted by the model
  residual within 100 ms of stream time (50 samples) and before the robot has moved
  50 mrad (the path tolerance, 0.5 rad, would let it move 0.5 rad first).
* the same cell in the right order streams the whole trajectory with no residual.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from faults.cell import CELL_COMMAND_TIMEOUT, ERROR, STREAM, wait_alive
from ros_helpers import ramp_trajectory, trajectory_msg, wait_for

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NAMES = ['joint1', 'joint2']
FORWARD = '/forward_position_controller/commands'


def _forward_cell(launch, probe, r0, command_joints):
    # command_timeout 1 s on both sides: no pause of a busy machine makes the drive give
    # the motion up (and the compensator end the stream for it) before the model check.
    servo = launch('servo_sim', {'joint_names': NAMES,
                                 'initial_positions': [float(v) for v in r0],
                                 'command_source': 'forward', 'mode': 'wall_clock',
                                 'command_timeout': CELL_COMMAND_TIMEOUT})
    comp = launch('ff_compensator', {'start_delay': 0.1, 'wait_for_subscribers': 1,
                                     'feedback_timeout': 0.5, 'command_topic': FORWARD,
                                     'command_joints': command_joints,
                                     'robot_command_timeout': CELL_COMMAND_TIMEOUT})
    procs = [servo, comp]
    node = probe.node
    wait_alive(procs, lambda: probe.taught.get_subscription_count() >= 1, 60,
               'the compensator subscribing taught_data')
    wait_alive(procs, lambda: node.count_subscribers(FORWARD) >= 1
               and node.count_subscribers('/joint_states') >= 2, 60,
               'the forward commands and joint_states subscriptions')
    wait_alive(procs, lambda: probe.states, 60, 'the servo broadcasting joint_states')
    wait_alive(procs, lambda: probe.latest(STREAM), 60, "the compensator's stream status")
    return servo, comp


def _stream_to_its_end(probe, r):
    """Publish ``r`` as taught_data; the compensator's final stream status (complete or
    stopped) and the monotonic time it was sent at."""
    t0 = time.monotonic()
    probe.taught.publish(trajectory_msg(r))
    final = probe.wait_status(STREAM, lambda s: s.values.get('state') in ('complete',
                                                                          'stopped'),
                              60, 'the stream ended', since=t0)
    return final, t0


def test_commands_in_the_wrong_joint_order_are_stopped_by_the_model_residual(launch, probe):
    r = ramp_trajectory(2000)
    _forward_cell(launch, probe, r[0], ['joint2', 'joint1'])    # the drive's are joint1, 2
    t0 = time.monotonic()
    probe.taught.publish(trajectory_msg(r))
    err = probe.wait_status(STREAM, lambda s: s.level == ERROR
                            and s.message.startswith('aborted:'), 30, 'the abort', since=t0)
    print(f'\n{err.message}')
    assert 'model residual' in err.message and 'does not follow its commands' in err.message
    final = probe.wait_status(STREAM, lambda s: s.values.get('state') == 'stopped', 30,
                              'the stream stopped', since=t0)
    stop_from = int(final.values['stop from sample'])
    assert stop_from <= 50, final.values                       # 100 ms of stream time
    # What the robot had done when the compensator said so: joint_states received
    # before the ERROR (the probe's receipt times, both on this process's clock).
    seen = [np.array(m.position) for t, m in list(probe.states) if t <= err.t]
    moved = np.max(np.abs(np.array(seen) - np.array(r[0])))
    print(f'stop from sample {stop_from}; moved {moved * 1e3:.1f} mrad before the ERROR')
    assert moved <= 0.05


def test_the_right_joint_order_streams_everything_without_a_residual(launch, probe):
    r = ramp_trajectory(800)
    _forward_cell(launch, probe, r[0], ['joint1', 'joint2'])
    final, _ = _stream_to_its_end(probe, r)
    assert final.values['state'] == 'complete', final.values
    assert not [s for s in probe.statuses if s.name == STREAM and s.level == ERROR]
    wait_for(lambda: probe.latest('/servo_sim: drive') is not None, what='the drive status')


def test_a_stream_the_robot_refuses_is_aborted_not_completed(launch, probe):
    """A 2-joint trajectory for a 3-joint robot: the drive refuses every command (one
    joint missing) and holds. The stream used to end 'complete' with the robot never
    moved; now the model residual ends it with a controlled stop and an ERROR."""
    from faults.cell import start_cell

    r = ramp_trajectory(2000)                                  # joint1, joint2
    start_cell(launch, probe, [*r[0], 0.0], names=('joint1', 'joint2', 'joint3'))
    final, t0 = _stream_to_its_end(probe, r)
    assert final.values['state'] == 'stopped', final.values
    assert 'model residual' in final.values['stop reason'], final.values
    drive = probe.wait_status('/servo_sim: drive',
                              lambda s: int(s.values.get('rejected commands', 0)) > 0, 30,
                              'the drive counting the refused commands', since=t0)
    assert int(drive.values['rejected commands']) > 0
