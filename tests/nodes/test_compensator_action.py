"""The compensator as a joint_trajectory_controller's peers see it (issue 10).

MoveIt sends control_msgs/FollowJointTrajectory goals to ``~/follow_joint_trajectory``:
a sparse trajectory with velocities and accelerations, its joints in any order.
The node resamples it (quintic), selects, checks, streams, feeds back desired /
actual / error and ends the goal with the result codes of control_msgs. A
ros2_control forward_position_controller takes Float64MultiArray commands in its
own ``joints`` order (``command_joints``).

The robot is a :class:`ros_helpers.FakeRobot` that, by default, follows the
Float64MultiArray commands (a perfect drive), or holds still (a blocked joint).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from rclpy.action import ActionClient
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from control_msgs.action import FollowJointTrajectory
from control_msgs.msg import JointTolerance
from ros_helpers import (FAKE_ROBOT_COMMAND_TIMEOUT, STILL_ROBOT_MODEL_TOLERANCE, FakeRobot,
                         wait_for)
from ff_compensator.node import CompensatorNode

pytestmark = pytest.mark.ros
T = 0.002
CONTROLLER = ('joint1', 'joint2')          # the controller's joints order
GOAL_ORDER = ('joint2', 'joint1')          # MoveIt's order in the goal: different
COMMANDS = '/forward_position_controller/commands'
Result = FollowJointTrajectory.Result
D = 0.8                                    # the move's duration [s]


def _profile(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-jerk rest-to-rest move of each joint in CONTROLLER order: p, p', p''.

    p_j(t) = a_j b(t / D) + 0.2 j with b(s) = 10 s^3 - 15 s^4 + 6 s^5 (the blend of
    ros_helpers.ramp_trajectory), a_j = 0.1 + 0.05 j.
    """
    s = np.clip(t / D, 0.0, 1.0)[:, None]
    a = np.array([0.1, 0.15])
    p = a * (10 * s**3 - 15 * s**4 + 6 * s**5) + np.array([0.0, 0.2])
    v = a * (30 * s**2 - 60 * s**3 + 30 * s**4) / D
    acc = a * (60 * s - 180 * s**2 + 120 * s**3) / D**2
    return p, v, acc


def _duration(seconds: float) -> Duration:
    ns = round(seconds * 1e9)
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def sparse_goal(k: int = 20, seed: int = 3, *, order: tuple[str, ...] = GOAL_ORDER,
                derivatives: bool = True) -> FollowJointTrajectory.Goal:
    """A MoveIt-like goal: k unevenly spaced points over D with p, p', p''."""
    rng = np.random.default_rng(seed)
    inner = np.sort(rng.uniform(0.05, 0.95, k - 2))
    times = np.concatenate([[0.0], inner, [1.0]]) * D
    p, v, a = _profile(times)
    cols = [CONTROLLER.index(n) for n in order]
    traj = JointTrajectory(joint_names=list(order))
    for i, t in enumerate(times):
        point = JointTrajectoryPoint(positions=p[i, cols].tolist(),
                                     time_from_start=_duration(float(t)))
        if derivatives:
            point.velocities = v[i, cols].tolist()
            point.accelerations = a[i, cols].tolist()
        traj.points.append(point)
    return FollowJointTrajectory.Goal(trajectory=traj)


@dataclass
class Cell:
    comp: Any
    robot: FakeRobot
    client: Any
    commands: list[list[float]] = field(default_factory=list)
    feedback: list[Any] = field(default_factory=list)
    follow: bool = True


def _cell(graph, *, follow: bool = True, **params: Any) -> Cell:
    params.setdefault('feedback_timeout', 1.0)     # one loaded executor serves everything
    # The FakeRobot jumps to each command (or rests): not the model's loop.
    params.setdefault('model_tolerance', STILL_ROBOT_MODEL_TOLERANCE)
    params.setdefault('robot_command_timeout', FAKE_ROBOT_COMMAND_TIMEOUT)
    overrides = [Parameter('start_delay', value=0.05), Parameter('command_topic', value=COMMANDS),
                 Parameter('command_joints', value=list(CONTROLLER))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    comp = graph.add(CompensatorNode(context=graph.context, parameter_overrides=overrides))
    probe = graph.node('moveit')
    robot = FakeRobot(probe, names=CONTROLLER, positions=_profile(np.zeros(1))[0][0])
    client = ActionClient(probe, FollowJointTrajectory, '/ff_compensator/follow_joint_trajectory')
    cell = Cell(comp, robot, client, follow=follow)

    def on_command(msg: Float64MultiArray) -> None:
        cell.commands.append(list(msg.data))
        if cell.follow:
            robot.positions = list(msg.data)      # in CONTROLLER order, like the drive's

    probe.create_subscription(Float64MultiArray, COMMANDS, on_command,
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    wait_for(lambda: not comp.feedback.unknown(list(CONTROLLER)), what='joint_states')
    end = time.monotonic() + 30.0
    while not client.server_is_ready() and time.monotonic() < end:
        time.sleep(0.01)
    if not client.server_is_ready():
        # In two full runs of the suite (one quiet, one beside busy loops) a client never
        # saw its in-process server, within 10 s and within 30 s (cause not found): a
        # new client discovers it anew.
        client.destroy()
        client = ActionClient(probe, FollowJointTrajectory,
                              '/ff_compensator/follow_joint_trajectory')
        cell.client = client
        wait_for(lambda: client.server_is_ready(), what='the action server (second client)')
    if comp.controller_pub is not None:
        wait_for(lambda: comp.controller_pub.get_subscription_count() >= 1,
                 what='commands matched')
    return cell


def _send(cell: Cell, goal: FollowJointTrajectory.Goal, timeout: float = 20.0) -> Any:
    """Send ``goal``; return its (status, result) once done."""
    handle = _accepted(cell, goal)
    future = handle.get_result_async()
    wait_for(future.done, timeout=timeout, what='the goal result')
    return future.result()


def _accepted(cell: Cell, goal: FollowJointTrajectory.Goal) -> Any:
    sent = cell.client.send_goal_async(goal, feedback_callback=cell.feedback.append)
    wait_for(sent.done, what='the goal response')
    handle = sent.result()
    assert handle.accepted
    return handle


def test_moveit_goal_succeeds_in_the_controllers_order(graph):
    from action_msgs.msg import GoalStatus

    cell = _cell(graph)
    got = _send(cell, sparse_goal())
    assert got.status == GoalStatus.STATUS_SUCCEEDED, got.result.error_string
    assert got.result.error_code == Result.SUCCESSFUL
    prep = cell.comp.prepared
    assert prep.taught.joint_names == GOAL_ORDER                     # the goal's order
    u = prep.commands
    # The result can overtake the last commands on this process's one executor.
    wait_for(lambda: len(cell.commands) >= u.shape[0], what='every command')
    assert len(cell.commands) == u.shape[0]
    # The Float64MultiArray is in the controller's order: column k is CONTROLLER[k].
    np.testing.assert_array_equal(np.array(cell.commands), u[:, [1, 0]])
    # Feedback: desired is the reference, error = desired - actual, in the goal's order.
    assert cell.feedback
    fb = cell.feedback[-1].feedback
    assert list(fb.joint_names) == list(GOAL_ORDER)
    np.testing.assert_allclose(np.subtract(fb.desired.positions, fb.actual.positions),
                               fb.error.positions, atol=1e-15)


def test_the_resampled_goal_follows_the_quintic_through_the_points(graph):
    """Quintic resampling of p, p', p'': the taught data is the minimum-jerk curve itself
    (a quintic, reproduced exactly by quintic Hermite segments), and its largest second
    difference is within 1 % of the curve's largest acceleration, 5.77 a / D^2."""
    cell = _cell(graph)
    got = _send(cell, sparse_goal())
    assert got.result.error_code == Result.SUCCESSFUL, got.result.error_string
    taught = cell.comp.prepared.taught
    assert taught.interpolation == 'quintic'
    p, _, a = _profile(taught.times)
    # Knot times travel as whole nanoseconds: |p'| <= 0.3 rad/s times 0.5 ns per knot.
    np.testing.assert_allclose(taught.positions, p[:, [1, 0]], rtol=0, atol=1e-9)
    d2 = np.abs(np.diff(taught.positions, 2, axis=0)).max() / T**2
    assert abs(d2 / np.abs(a).max() - 1.0) < 0.01


def test_cancel_ends_canceled_after_a_controlled_stop(graph):
    from action_msgs.msg import GoalStatus

    cell = _cell(graph)
    handle = _accepted(cell, sparse_goal())
    wait_for(lambda: len(cell.commands) > 150, what='the stream under way')
    cancel = handle.cancel_goal_async()
    wait_for(cancel.done, what='the cancel response')
    future = handle.get_result_async()
    wait_for(future.done, timeout=20, what='the goal result')
    assert future.result().status == GoalStatus.STATUS_CANCELED
    comp = cell.comp
    wait_for(lambda: comp.last_stats is not None
             and len(cell.commands) >= comp.last_stats.published, what='every command')
    u = np.array(cell.commands)
    assert u.shape[0] < cell.comp.prepared.commands.shape[0] + 100   # it did not run out
    v = np.diff(u, axis=0) / T
    assert np.abs(v[-20:]).max() == 0.0                           # at rest at the end
    acc = np.diff(v, axis=0) / T
    assert np.abs(acc[150:]).max() <= 1.5 * 1.05                 # max_acceleration


def test_a_blocked_joint_aborts_with_path_tolerance_violated(graph):
    from action_msgs.msg import GoalStatus

    cell = _cell(graph, follow=False)
    goal = sparse_goal()
    goal.path_tolerance = [JointTolerance(name='joint2', position=0.01)]
    got = _send(cell, goal)
    assert got.status == GoalStatus.STATUS_ABORTED
    assert got.result.error_code == Result.PATH_TOLERANCE_VIOLATED
    assert 'path error of joint2' in got.result.error_string
    assert 'path_tolerance 0.01 rad' in got.result.error_string


@pytest.mark.parametrize('second', ['a valid goal', 'an invalid goal'])
def test_a_goal_refused_while_one_streams_leaves_the_first_alone(graph, second):
    """A second goal while the first streams is refused (INVALID_GOAL, busy; or its own
    code when it is invalid); the first one streams to its end and SUCCEEDS, and the
    selection status still describes it (a JTC would preempt; this node refuses,
    docs/pipeline.md)."""
    from action_msgs.msg import GoalStatus

    cell = _cell(graph)
    first = _accepted(cell, sparse_goal())
    future = first.get_result_async()
    wait_for(lambda: len(cell.commands) > 50, what='the first stream under way')
    prep = cell.comp.prepared
    goal = sparse_goal(seed=4)
    if second == 'an invalid goal':
        goal.trajectory.joint_names[0] = 'elbow'
    got = _send(cell, goal)
    assert got.status == GoalStatus.STATUS_ABORTED
    if second == 'a valid goal':
        assert got.result.error_code == Result.INVALID_GOAL
        assert 'a trajectory is being prepared or streamed' in got.result.error_string
    assert cell.comp.prepared is prep                     # the running one is kept
    assert cell.comp._selection_status[0] != b'\x02'      # not the refusal's ERROR
    wait_for(future.done, timeout=20, what='the first goal result')
    assert future.result().status == GoalStatus.STATUS_SUCCEEDED, \
        future.result().result.error_string
    wait_for(lambda: len(cell.commands) >= prep.commands.shape[0], what='every command')
    assert len(cell.commands) == prep.commands.shape[0]


def test_goal_tolerance_missed_after_goal_time(graph):
    cell = _cell(graph)
    goal = sparse_goal()
    goal.goal_tolerance = [JointTolerance(name='joint1', position=1e-4)]
    goal.goal_time_tolerance = _duration(0.1)
    cell.follow = True
    handle = _accepted(cell, goal)
    wait_for(lambda: len(cell.commands) > 100, what='the stream under way')
    cell.follow = False
    cell.robot.positions = [0.05, 0.2]          # joint1 stuck half-way
    future = handle.get_result_async()
    wait_for(future.done, timeout=20, what='the goal result')
    result = future.result().result
    # The path tolerance (0.5 rad by default) holds; the end is missed.
    assert result.error_code == Result.GOAL_TOLERANCE_VIOLATED, result.error_string
    assert 'goal error of joint1' in result.error_string
    assert '0.1 s after the end' in result.error_string


@pytest.mark.parametrize(('mutate', 'code', 'text'), [
    (lambda g: g.trajectory.joint_names.__setitem__(0, 'elbow'), Result.INVALID_JOINTS,
     "unknown ['elbow']"),
    (lambda g: setattr(g.trajectory.points[3], 'time_from_start', _duration(0.0)),
     Result.INVALID_GOAL, 'points[3].time_from_start must increase'),
    (lambda g: setattr(g.trajectory.header.stamp, 'sec', 1), Result.OLD_HEADER_TIMESTAMP,
     'send stamp 0 to start now'),
    (lambda g: g.path_tolerance.append(JointTolerance(name='joint1', velocity=0.1)),
     Result.INVALID_GOAL, 'path_tolerance[0].velocity = 0.1 (joint1)'),
    (lambda g: g.goal_tolerance.append(JointTolerance(name='wrist', position=0.1)),
     Result.INVALID_JOINTS, "goal_tolerance[0].name 'wrist'"),
])
def test_invalid_goals_get_their_error_code(graph, mutate, code, text):
    from action_msgs.msg import GoalStatus

    cell = _cell(graph, joint_names=list(CONTROLLER))
    goal = sparse_goal()
    mutate(goal)
    got = _send(cell, goal)
    assert got.status == GoalStatus.STATUS_ABORTED
    assert got.result.error_code == code
    assert text in got.result.error_string
    assert not cell.commands                     # nothing was streamed
    assert cell.comp.prepared is None


def test_a_joint_the_robot_never_names_is_invalid_joints(graph):
    """A goal naming a joint that joint_states never names is the joints' fault, refused
    with INVALID_JOINTS after feedback_wait (issue 18, item 10: it was INVALID_GOAL)."""
    from action_msgs.msg import GoalStatus

    cell = _cell(graph, feedback_wait=0.3, command_topic='', command_joints=[])
    goal = sparse_goal()
    goal.trajectory.joint_names[0] = 'elbow'
    got = _send(cell, goal)
    assert got.status == GoalStatus.STATUS_ABORTED
    assert got.result.error_code == Result.INVALID_JOINTS, got.result.error_string
    assert ("joint_states has no position for ['elbow'] (joints heard: ['joint1', 'joint2']) "
            'after feedback_wait 0.3 s') in got.result.error_string
    assert not cell.commands


@pytest.mark.parametrize('joints', [list(CONTROLLER[::-1]), list(CONTROLLER)])
def test_command_joints_are_checked_against_the_controller_joints(graph, joints):
    """A ros2_control controller says its joint order in its ``joints`` parameter, on the
    node that owns the command topic: command_joints in another order is refused before
    the first command, INVALID_JOINTS naming both (issue 18); the same order streams."""
    from action_msgs.msg import GoalStatus
    from rclpy.parameter import Parameter as RclpyParameter

    controller = graph.node('forward_position_controller')
    controller.declare_parameter('joints', joints)
    assert controller.get_parameter('joints').type_ == RclpyParameter.Type.STRING_ARRAY
    cell = _cell(graph)
    client = cell.comp.controller_joints._client
    wait_for(client.service_is_ready, what="the controller's get_parameters")
    got = _send(cell, sparse_goal())
    if joints == list(CONTROLLER):
        assert got.result.error_code == Result.SUCCESSFUL, got.result.error_string
        return
    assert got.status == GoalStatus.STATUS_ABORTED
    assert got.result.error_code == Result.INVALID_JOINTS, got.result.error_string
    assert ("command_joints ['joint1', 'joint2'] are not /forward_position_controller's "
            "joints ['joint2', 'joint1'] (the same joints in another order)"
            in got.result.error_string)
    assert not cell.commands


def test_joint_trajectory_topic_takes_a_default_qos_publisher(graph):
    """``~/joint_trajectory`` is volatile: a plain publisher (the rclpy default) reaches it."""
    cell = _cell(graph)
    probe = graph.node('plain')
    pub = probe.create_publisher(JointTrajectory, '/ff_compensator/joint_trajectory', 10)
    wait_for(lambda: pub.get_subscription_count() >= 1, what='the topic matched')
    pub.publish(sparse_goal(order=CONTROLLER, derivatives=False).trajectory)
    wait_for(lambda: cell.comp.streams_completed == 1, timeout=20, what='the stream')
    assert cell.comp.prepared.taught.interpolation == 'linear'   # positions only: warned
    wait_for(lambda: len(cell.commands) == cell.comp.prepared.commands.shape[0],
             what='every command')


def test_a_future_stamp_is_when_the_first_sample_is_due(graph):
    cell = _cell(graph)
    goal = sparse_goal()
    now = cell.comp.get_clock().now().nanoseconds
    start = now + 1_500_000_000
    goal.trajectory.header.stamp.sec, goal.trajectory.header.stamp.nanosec = divmod(
        start, 1_000_000_000)
    clock = cell.comp.get_clock()
    arrivals: list[int] = []                     # node-clock time of each command [ns]
    cell.robot.node.create_subscription(
        Float64MultiArray, COMMANDS, lambda _: arrivals.append(clock.now().nanoseconds),
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    wait_for(lambda: cell.comp.controller_pub.get_subscription_count() >= 2,
             what='the arrival recorder matched')
    handle = _accepted(cell, goal)
    future = handle.get_result_async()
    wait_for(future.done, timeout=20, what='the goal result')
    assert future.result().result.error_code == Result.SUCCESSFUL
    # Nothing went out before the stamp: the first command arrived at or after it (a
    # slow machine only makes it later). Ordering, not a wait.
    assert arrivals and arrivals[0] >= start, (arrivals[:1], start)


def test_latched_taught_data_starts_on_receipt_whatever_its_stamp(graph):
    """taught_data's stamp is when it was planned (a late joiner gets it long after): it is
    no start time there, unlike on ~/joint_trajectory, where an ended one is refused."""
    from ff_compensator.node import TAUGHT_QOS

    cell = _cell(graph)
    probe = graph.node('planner')
    traj = sparse_goal(order=CONTROLLER).trajectory
    traj.header.stamp.sec = 1                       # 1970: long ended
    latched = probe.create_publisher(JointTrajectory, 'taught_data', TAUGHT_QOS)
    wait_for(lambda: latched.get_subscription_count() >= 1, what='taught_data matched')
    latched.publish(traj)
    wait_for(lambda: cell.comp.streams_completed == 1, timeout=20, what='the stream')
    topic = probe.create_publisher(JointTrajectory, '/ff_compensator/joint_trajectory', 10)
    wait_for(lambda: topic.get_subscription_count() >= 1, what='the topic matched')
    wait_for(lambda: not cell.comp.busy(), what='the node idle')
    cell.follow = False
    start = list(_profile(np.zeros(1))[0][0])
    cell.robot.positions = start                                   # back at the start
    wait_for(lambda: np.allclose(cell.comp.feedback.last(list(CONTROLLER)), start),
             what='the robot heard back at the start')
    topic.publish(traj)
    wait_for(lambda: 'send stamp 0 to start now' in cell.comp._selection_status[1],
             what='the refusal')
    assert cell.comp.streams_completed == 1


def test_a_trajectory_before_the_first_joint_states_waits_for_them(graph):
    """Nodes started together (a launch file): the latched trajectory can arrive before
    the robot's first joint_states; it waits feedback_wait for them instead of failing."""
    from ff_compensator.node import TAUGHT_QOS

    from sensor_msgs.msg import JointState

    comp = graph.add(CompensatorNode(context=graph.context, parameter_overrides=[
        Parameter('start_delay', value=0.05), Parameter('feedback_timeout', value=1.0),
        Parameter('wait_for_subscribers', value=1),
        Parameter('robot_command_timeout', value=FAKE_ROBOT_COMMAND_TIMEOUT)]))
    probe = graph.node('planner')
    got: list[JointState] = []
    probe.create_subscription(JointState, 'modified_taught_data', got.append,
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    latched = probe.create_publisher(JointTrajectory, 'taught_data', TAUGHT_QOS)
    wait_for(lambda: latched.get_subscription_count() >= 1, what='taught_data matched')
    latched.publish(sparse_goal(order=CONTROLLER).trajectory)
    wait_for(lambda: comp.busy(), what='preparing')
    # No robot yet: the worker waits, reading the feedback every 10 ms on its own thread
    # (seen, not slept for: a few of those reads from the worker).
    worker_reads = []
    read = comp._read_feedback

    def counted() -> None:
        if threading.current_thread().name == 'ff_prepare':
            worker_reads.append(1)
        read()

    comp._read_feedback = counted
    wait_for(lambda: len(worker_reads) >= 5, what='the worker waiting for joint_states')
    assert comp.prepared is None and comp.busy()
    FakeRobot(probe, names=CONTROLLER, positions=_profile(np.zeros(1))[0][0])
    wait_for(lambda: comp.streams_completed == 1, timeout=20, what='the stream')
