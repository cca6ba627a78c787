"""servo_sim as a stand-in for a ros2_control cell (issue 10, item 5): ``command_source``
forward (a forward_position_controller's Float64MultiArray commands) and trajectory (a
joint_trajectory_controller's FollowJointTrajectory action)."""

from __future__ import annotations

import contextlib
import time

import numpy as np
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('control_msgs')

from action_msgs.msg import GoalStatus
from builtin_interfaces.msg import Duration
from control_msgs.action import FollowJointTrajectory
from control_msgs.msg import JointTolerance
from rclpy.action import ActionClient
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ros_helpers import ramp_trajectory, trajectory_msg, wait_for, wait_matched
from ff_common.servo_model import simulate
from servo_sim.config import ServoConfig, ServoConfigError, validate
from servo_sim.node import ServoSimNode

pytestmark = pytest.mark.ros
QOS = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
NAMES = ('a', 'b')
T_NS = 2_000_000
ACTION = '/joint_trajectory_controller/follow_joint_trajectory'
RESULT = FollowJointTrajectory.Result


def make_servo(graph, **params):
    overrides = [Parameter(name, value=value) for name, value in params.items()]
    return graph.add(ServoSimNode(context=graph.context, parameter_overrides=overrides))


def ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def diagnostics(servo) -> dict[str, str]:
    return {kv.key: kv.value for kv in servo._diagnostics().status[0].values}


# -- configuration ----------------------------------------------------------------------
@pytest.mark.parametrize(('field', 'value'), [('command_source', 'topic'),
                                              ('forward_controller', '/abs'),
                                              ('trajectory_controller', '1jtc'),
                                              ('start_tolerance', -0.1)])
def test_invalid_source_settings_name_field_and_value(field, value):
    with pytest.raises(ServoConfigError, match=field) as info:
        validate(ServoConfig(**{field: value}))
    assert repr(value) in str(info.value)


# -- forward: std_msgs/Float64MultiArray on /<forward_controller>/commands ---------------
@contextlib.contextmanager
def paused_clock(servo):
    """Stop the drive clock (no tick can take a command), restart it afterwards."""
    servo._drive_clock.stop()
    servo._drive_clock.join(1.0)
    try:
        yield
    finally:
        servo._drive_clock = servo._start_clock(servo.cfg.period)


def forward_setup(graph, names=NAMES, **params):
    servo = make_servo(graph, command_source='forward', joint_names=list(names),
                       initial_positions=[0.0] * len(names), command_timeout=2.0, **params)
    probe = graph.node('probe')
    pub = probe.create_publisher(Float64MultiArray, '/forward_position_controller/commands',
                                 QoSProfile(depth=10))
    wait_matched((pub, servo.command_sub))
    return servo, probe, pub


def test_forward_burst_keeps_only_the_newest_and_counts_skipped(graph):
    servo, _, pub = forward_setup(graph)
    assert servo.clocked and servo.action_server is None      # mode lockstep: forced
    assert diagnostics(servo)['mode'] == 'wall_clock'
    burst = [[0.01 * k, -0.01 * k] for k in range(1, 6)]
    with paused_clock(servo):
        steps = servo.drive.steps
        for k, data in enumerate(burst, start=1):     # one at a time: depth 1 keeps the newest
            pub.publish(Float64MultiArray(data=data))
            wait_for(lambda k=k: servo.commands == k, what=f'command {k} taken')
        assert servo.drive.steps == steps and servo.skipped == len(burst) - 1
    wait_for(lambda: list(servo._command) == burst[-1], what='the newest command applied')
    assert list(servo._previous) == [0.0, 0.0], 'an overwritten command was applied'
    assert servo.skipped == len(burst) - 1 and servo.rejected == 0
    assert diagnostics(servo)['skipped commands'] == str(len(burst) - 1)


def test_forward_bad_command_is_rejected_and_the_last_one_held(graph):
    servo, _, pub = forward_setup(graph)
    pub.publish(Float64MultiArray(data=[0.1, 0.2]))
    wait_for(lambda: list(servo._command) == [0.1, 0.2], what='the valid command applied')
    pub.publish(Float64MultiArray(data=[1.0]))                    # wrong length
    wait_for(lambda: servo.rejected == 1, what='the short command rejected')
    pub.publish(Float64MultiArray(data=[float('nan'), 0.0]))      # not finite
    wait_for(lambda: servo.rejected == 2, what='the non-finite command rejected')
    wait_for(lambda: servo.drive.at_rest(servo._command), what='the drive at rest')
    assert list(servo._command) == [0.1, 0.2]
    np.testing.assert_allclose(servo.drive.state.position, [0.1, 0.2], atol=1e-4)


def test_forward_commands_are_in_the_nodes_joint_order(graph):
    servo, probe, pub = forward_setup(graph, names=('b', 'a', 'c'))
    states = []
    sub = probe.create_subscription(JointState, 'joint_states', states.append, QOS)
    wait_matched((servo.state_pub, sub))
    pub.publish(Float64MultiArray(data=[0.05, -0.03, 0.0]))
    wait_for(lambda: servo.commands == 1 and servo.drive.at_rest(servo._command),
             what='the drive at rest on the command')
    # The probe can be behind the drive on a busy machine: until a broadcast of the rest.
    wait_for(lambda: bool(states) and np.allclose(states[-1].position, [0.05, -0.03, 0.0],
                                                  atol=1e-4), what='a joint_states at rest')
    last = states[-1]
    assert list(last.name) == ['b', 'a', 'c']
    np.testing.assert_allclose(last.position, [0.05, -0.03, 0.0], atol=1e-4)


# -- trajectory: control_msgs/action/FollowJointTrajectory --------------------------------
def trajectory_setup(graph, start, **params):
    servo = make_servo(graph, command_source='trajectory', joint_names=list(NAMES),
                       initial_positions=[float(v) for v in start], **params)
    probe = graph.node('probe')
    client = ActionClient(probe, FollowJointTrajectory, ACTION)
    assert client.wait_for_server(timeout_sec=5.0)
    assert servo.command_sub is None
    return servo, probe, client


def goal_of(positions, names=NAMES, **fields):
    goal = FollowJointTrajectory.Goal(trajectory=trajectory_msg(positions, names=names))
    for name, value in fields.items():
        setattr(goal, name, value)
    return goal


def send(client, goal, feedback=None):
    future = client.send_goal_async(goal, feedback_callback=feedback)
    wait_for(future.done, what='the goal response')
    return future.result()


def result_of(handle, timeout=5.0):
    future = handle.get_result_async()
    wait_for(future.done, timeout, what='the goal result')
    return future.result()


def test_trajectory_succeeds_and_the_states_equal_simulate(graph):
    r = ramp_trajectory(300, names=NAMES)
    servo, probe, client = trajectory_setup(graph, r[0])
    states, feedback = [], []
    sub = probe.create_subscription(JointState, 'joint_states', states.append, QOS)
    wait_matched((servo.state_pub, sub))
    handle = send(client, goal_of(r), lambda m: feedback.append(m.feedback))
    assert handle.accepted
    res = result_of(handle)
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.error_string
    assert res.result.error_code == RESULT.SUCCESSFUL
    # The feedback names its sample's tick: sample 0 was applied at t0 (stamps are the
    # ticks' due times, T apart); one sample per tick from there.
    wait_for(lambda: bool(feedback), what='feedback')
    fb = feedback[-1]
    assert list(fb.joint_names) == list(NAMES)
    t0 = ns(fb.header.stamp) - ns(fb.desired.time_from_start)
    n_fb = ns(fb.desired.time_from_start) // T_NS
    np.testing.assert_array_equal(fb.desired.positions, r[n_fb])
    np.testing.assert_allclose(np.subtract(fb.desired.positions, fb.actual.positions),
                               fb.error.positions, rtol=0, atol=1e-15)
    t_end = t0 + (len(r) - 1) * T_NS
    wait_for(lambda: ns(states[-1].header.stamp) >= t_end, what='the last sample published')
    run = [m for m in states if t0 <= ns(m.header.stamp) <= t_end]
    assert [ns(m.header.stamp) - t0 for m in run] == [n * T_NS for n in range(len(r))]
    y, y_dot, _ = simulate(r, 37.5, 150.0, 0.002, 0.7)
    np.testing.assert_array_equal([m.position for m in run], y)
    np.testing.assert_array_equal([m.velocity for m in run], y_dot)
    rows = diagnostics(servo)
    assert rows['command_source'] == 'trajectory' and rows['goals succeeded'] == '1'
    assert rows['active goal'] == 'none' and rows['goals aborted'] == '0'


def test_cancel_holds_the_current_command(graph):
    r = ramp_trajectory(2000, names=NAMES)            # 4 s: canceled long before the end
    servo, _, client = trajectory_setup(graph, r[0])
    handle = send(client, goal_of(r))
    assert handle.accepted
    wait_for(lambda: servo._run is not None and servo._run.index > 50, what='the goal moving')
    cancel = handle.cancel_goal_async()
    wait_for(cancel.done, what='the cancel response')
    res = result_of(handle)
    assert res.status == GoalStatus.STATUS_CANCELED
    held = np.array(servo._command)
    k = int(np.flatnonzero((r == held).all(axis=1))[0])   # the last sample applied
    assert 50 <= k < len(r) - 1                       # index > 50: sample 50 or later
    wait_for(lambda: servo.drive.at_rest(held), what='the drive at rest')
    assert np.array_equal(servo._command, held)
    np.testing.assert_allclose(servo.drive.state.position, held, atol=1e-4)
    assert servo.goals['canceled'] == 1


def test_path_tolerance_violation_aborts(graph):
    r = ramp_trajectory(300, names=NAMES)
    servo, _, client = trajectory_setup(graph, r[0])
    tolerance = [JointTolerance(name='b', position=1e-4)]   # the lag exceeds it soon
    res = result_of(send(client, goal_of(r, path_tolerance=tolerance)))
    assert res.status == GoalStatus.STATUS_ABORTED
    assert res.result.error_code == RESULT.PATH_TOLERANCE_VIOLATED
    text = res.result.error_string
    assert 'b |error|' in text and 'path_tolerance 0.0001 rad' in text
    assert servo.goals['aborted'] == 1 and servo._run is None


def test_goal_tolerance_not_reached_in_time_aborts(graph):
    r = ramp_trajectory(100, names=NAMES)
    servo, _, client = trajectory_setup(graph, r[0])
    goal = goal_of(r, goal_tolerance=[JointTolerance(name='a', position=1e-9)],
                   goal_time_tolerance=Duration(sec=0, nanosec=20_000_000))
    res = result_of(send(client, goal))
    assert res.result.error_code == RESULT.GOAL_TOLERANCE_VIOLATED
    assert 'goal_time_tolerance 0.02 s' in res.result.error_string


def test_unknown_joint_is_rejected(graph):
    r = ramp_trajectory(50, names=NAMES)
    servo, _, client = trajectory_setup(graph, r[0])
    handle = send(client, goal_of(r, names=('a', 'c')))
    assert not handle.accepted
    assert servo.goals['rejected'] == 1 and servo._run is None


def test_first_point_far_from_the_drive_is_invalid(graph):
    r = ramp_trajectory(50, names=NAMES)
    servo, _, client = trajectory_setup(graph, r[0])
    res = result_of(send(client, goal_of(r + np.array([0.0, 0.1]))))
    assert res.status == GoalStatus.STATUS_ABORTED
    assert res.result.error_code == RESULT.INVALID_GOAL
    assert 'on b' in res.result.error_string and 'start_tolerance' in res.result.error_string
    assert servo.drive.steps == 0                          # never moved


def test_malformed_trajectory_is_invalid(graph):
    r = ramp_trajectory(50, names=NAMES)
    _, _, client = trajectory_setup(graph, r[0])
    goal = goal_of(r)
    goal.trajectory.points[3].positions = [0.0]
    res = result_of(send(client, goal))
    assert res.result.error_code == RESULT.INVALID_GOAL
    assert 'points[3].positions' in res.result.error_string


def test_old_header_stamp_aborts(graph):
    r = ramp_trajectory(50, names=NAMES)
    _, _, client = trajectory_setup(graph, r[0])
    goal = goal_of(r)
    goal.trajectory.header.stamp.sec = int(time.time()) - 10   # ended 10 s ago
    res = result_of(send(client, goal))
    assert res.status == GoalStatus.STATUS_ABORTED
    assert res.result.error_code == RESULT.OLD_HEADER_TIMESTAMP


def test_new_goal_preempts_a_waiting_one_only_from_the_current_command(graph):
    r = ramp_trajectory(100, names=NAMES)
    servo, _, client = trajectory_setup(graph, r[0])
    later = goal_of(r)
    later.trajectory.header.stamp.sec = int(time.time()) + 30    # waits: the drive holds
    first = send(client, later)
    assert first.accepted
    wait_for(lambda: servo._run is not None, what='the first goal installed')
    assert 'waiting for its start' in diagnostics(servo)['active goal']
    refused = servo.set_parameters([Parameter('kp', value=30.0)])[0]
    assert not refused.successful and 'trajectory goal is active' in refused.reason
    far = send(client, goal_of(r + 0.2))
    assert not far.accepted                                  # would preempt from elsewhere
    second = send(client, goal_of(r))
    assert second.accepted
    res = result_of(first)
    assert res.status == GoalStatus.STATUS_ABORTED and 'preempted' in res.result.error_string
    assert result_of(second).status == GoalStatus.STATUS_SUCCEEDED
    assert servo.goals == {'succeeded': 1, 'aborted': 1, 'canceled': 0, 'rejected': 1}
