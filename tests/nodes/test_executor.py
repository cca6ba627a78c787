"""Which executor ``ff_common.ros.spin_node`` runs a node with (issue 12, item 2).

* ``FF_EXECUTOR`` over the ``executor`` keyword over 'events'; anything else is
  refused naming it (a FATAL line and exit code 2 in a process).
* rclpy's EventsExecutor where it works; the SingleThreadedExecutor where
  :func:`ff_common.ros.events_unsupported` names a reason: the compensator
  (guard conditions, an action server) and the servo simulator with
  ``command_source: trajectory`` (an action server). Two canaries pin the
  rclpy 7.1 limitations behind those reasons, so that an rclpy that lifts one
  fails here and the fallback can be reconsidered.
* Under the EventsExecutor the servo simulator in lockstep still equals
  ``simulate`` bit for bit, and SIGINT/SIGTERM still end the spin with the
  context alive (``destroy_node`` can publish), within 2 s.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from ff_common import ros
from ff_common.servo_model import simulate
from ros_helpers import wait_for, wait_matched

pytestmark = pytest.mark.ros
QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize(('env', 'keyword', 'expected'), [
    (None, None, 'events'), (None, 'single', 'single'), ('single', None, 'single'),
    ('single', 'events', 'single'), ('events', 'single', 'events'), ('', 'single', 'single'),
])
def test_requested_executor_env_over_keyword_over_events(monkeypatch, env, keyword, expected):
    if env is None:
        monkeypatch.delenv(ros.EXECUTOR_ENV, raising=False)
    else:
        monkeypatch.setenv(ros.EXECUTOR_ENV, env)
    assert ros.requested_executor(keyword) == expected


def test_requested_executor_refuses_unknown_values(monkeypatch):
    monkeypatch.setenv(ros.EXECUTOR_ENV, 'multi')
    with pytest.raises(ValueError, match="FF_EXECUTOR must be one of events, single, got 'multi'"):
        ros.requested_executor()
    monkeypatch.delenv(ros.EXECUTOR_ENV)
    with pytest.raises(ValueError, match="executor must be one of"):
        ros.requested_executor('fast')


def test_events_unsupported_names_guard_conditions_and_actions(context):
    from control_msgs.action import FollowJointTrajectory
    from rclpy.action import ActionServer

    plain = rclpy.create_node('plain', context=context)
    plain.create_timer(1.0, lambda: None)
    plain.create_subscription(JointState, 'x', lambda _: None, 10, raw=True)
    guarded = rclpy.create_node('guarded', context=context)
    ros.ExecutorCalls(guarded)
    action = rclpy.create_node('action', context=context)
    ActionServer(action, FollowJointTrajectory, 'fjt', lambda handle: None)
    try:
        assert ros.events_unsupported(plain) == ''
        assert 'guard conditions' in ros.events_unsupported(guarded)
        assert 'action server' in ros.events_unsupported(action)
    finally:
        for node in (plain, guarded, action):
            node.destroy_node()


def test_pipeline_nodes_executor_choice(context):
    from ff_compensator.node import CompensatorNode
    from servo_sim.node import ServoSimNode

    nodes = [CompensatorNode(context=context),
             ServoSimNode('servo_stream', context=context),
             ServoSimNode('servo_trajectory', context=context, parameter_overrides=[
                 rclpy.Parameter('command_source', value='trajectory')])]
    try:
        reasons = [ros.events_unsupported(n) for n in nodes]
    finally:
        for node in nodes:
            node.destroy_node()
    assert 'guard conditions' in reasons[0]
    assert reasons[1] == ''
    assert 'action server' in reasons[2]


def test_canary_events_executor_refuses_guard_conditions(context):
    """rclpy 7.1: a node with a guard condition cannot be spun by the EventsExecutor."""
    from rclpy.experimental import EventsExecutor

    node = rclpy.create_node('guard_canary', context=context)
    node.create_guard_condition(lambda: None)
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    try:
        with pytest.raises(RuntimeError, match='Guard conditions not supported'):
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown(timeout_sec=0.5)
        node.destroy_node()


#: spin_once calls the busy-looping EventsExecutor makes at once, and the bound [s] that
#: ends the loop of a sound one (it would block 1 s per call).
SPINS, IDLE_BOUND = 200, 30.0


def test_canary_events_executor_busy_loops_on_an_awaiting_task(context):
    """rclpy 7.1: a task awaiting a Future is re-run at once, again and again (the reason
    the action servers' async execute callbacks stay on the SingleThreadedExecutor)."""
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    executor = EventsExecutor(context=context)
    future = Future(executor=executor)
    done = threading.Event()

    async def waiter() -> None:
        await future
        done.set()

    executor.create_task(waiter)
    # Nothing else is ready: a sound executor blocks each spin_once for its whole
    # timeout, so SPINS calls would take SPINS seconds; the flaw returns from each at
    # once. The loop also ends after IDLE_BOUND seconds, which only the sound executor
    # reaches (with a few calls): the count, not the time, is asserted.
    spins, end = 0, time.monotonic() + IDLE_BOUND
    while spins < SPINS and time.monotonic() < end:
        executor.spin_once(timeout_sec=1.0)
        spins += 1
    future.set_result(None)
    while not done.is_set() and time.monotonic() < end + IDLE_BOUND:
        executor.spin_once(timeout_sec=1.0)
    executor.shutdown(timeout_sec=0.5)
    assert done.is_set()
    assert spins == SPINS, f'spin_once blocked: {spins} calls in {IDLE_BOUND} s'


def test_servo_lockstep_under_the_events_executor_equals_simulate(context):
    from rclpy.experimental import EventsExecutor
    from servo_sim.node import ServoSimNode

    names = ['joint1', 'joint2']
    servo = ServoSimNode(context=context, parameter_overrides=[
        rclpy.Parameter('joint_names', value=names),
        rclpy.Parameter('initial_positions', value=[0.0, 0.0]),
        rclpy.Parameter('command_timeout', value=5.0)])
    assert ros.events_unsupported(servo) == ''
    probe = rclpy.create_node('events_probe', context=context)
    states: list[JointState] = []
    inputs: list[JointState] = []
    pub = probe.create_publisher(JointState, 'modified_taught_data', QOS)
    sub = probe.create_subscription(JointState, 'joint_states',
                                    lambda m: states.append(m) if m.header.stamp.sec == 7
                                    else None, QOS)
    probe.create_subscription(JointState, 'control_input', inputs.append, QOS)
    executor = EventsExecutor(context=context)
    executor.add_node(servo)
    executor.add_node(probe)
    stop = threading.Event()
    thread = threading.Thread(target=_spin, args=(executor, stop), daemon=True)
    thread.start()
    t = np.arange(400) * 0.002
    u = np.column_stack([0.3 * np.sin(2 * np.pi * t), 0.05 * t])   # joint1 saturates
    u[0] = 0.0
    try:
        wait_matched((pub, servo.command_sub), (servo.state_pub, sub))
        for n, row in enumerate(u):
            msg = JointState(name=names[::-1], position=row[::-1].tolist())  # any order
            msg.header.stamp.sec, msg.header.stamp.nanosec = 7, n
            pub.publish(msg)
            time.sleep(0.0005)
        wait_for(lambda: len(states) >= len(u) and sum(m.header.stamp.sec == 7 for m in inputs)
                 >= len(u), what='every command answered')
    finally:
        stop.set()                # no spin after the shutdown
        thread.join(2.0)
        executor.shutdown(timeout_sec=1.0)
        servo.destroy_node()
        probe.destroy_node()
    y, y_dot, w = simulate(u, 37.5, 150.0, 0.002, 0.7)
    assert [m.header.stamp.nanosec for m in states] == list(range(len(u)))
    np.testing.assert_array_equal([m.position for m in states], y)
    np.testing.assert_array_equal([m.velocity for m in states], y_dot)
    answered = [m for m in inputs if m.header.stamp.sec == 7]
    np.testing.assert_array_equal([m.velocity for m in answered], w)
    assert np.max(np.abs(w[:, 0])) == 0.7


def _spin(executor, stop: threading.Event) -> None:
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.05)


#: A node whose destroy_node reports whether the context was still alive.
_PROBE_NODE = """
import sys
sys.path[:0] = {paths!r}
import rclpy
from rclpy.node import Node
from ff_common.ros import spin_node

class Probe(Node):
    def __init__(self):
        super().__init__('spin_probe')
        self.create_timer(0.05, lambda: None)
        print('up', flush=True)

    def destroy_node(self):
        print('context ok in destroy_node:', self.context.ok(), flush=True)
        print('switch interval:', sys.getswitchinterval(), flush=True)
        super().destroy_node()

spin_node(Probe)
"""


def _run_probe(env_executor: str | None, sig: int) -> tuple[int, str]:
    root = Path(__file__).resolve().parents[2]
    paths = [str(root / 'src' / p) for p in ('ff_common',)]
    env = dict(os.environ)
    env.pop(ros.EXECUTOR_ENV, None)
    if env_executor is not None:
        env[ros.EXECUTOR_ENV] = env_executor
    proc = subprocess.Popen([sys.executable, '-c', _PROBE_NODE.format(paths=paths)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        # (communicate() with a timeout would skip what readline() has buffered)
        if 'up' not in first:            # it ended at start-up
            proc.wait(60)
            return proc.returncode, first + proc.stdout.read()
        # 'up' is printed by the node's constructor: spin_node's handlers are in place by
        # then (installed before the factory runs), so the signal needs no wait.
        proc.send_signal(sig)
        proc.wait(60)
        return proc.returncode, first + proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
@pytest.mark.parametrize(('env_executor', 'used'), [(None, 'executor: events'),
                                                     ('single', 'FF_EXECUTOR=single')])
def test_spin_node_signals_keep_the_context_alive_for_destroy_node(env_executor, used, sig):
    code, out = _run_probe(env_executor, sig)
    assert code == 0, out
    assert used in out, out
    assert 'context ok in destroy_node: True' in out, out
    assert f'switch interval: {ros.SWITCH_INTERVAL}' in out, out     # 1 ms, not 5
    assert 'Traceback' not in out, out


def test_spin_node_invalid_executor_exits_2_naming_it():
    code, out = _run_probe('threads', signal.SIGTERM)
    assert code == 2, out
    assert "FATAL" in out and "FF_EXECUTOR must be one of events, single, got 'threads'" in out
    assert 'Traceback' not in out, out


#: How long after the arrival the polled subscription is read [s] (the scenario, not a
#: wait for readiness: a slower machine only reads later).
READ_LATE = 0.05


def test_polled_subscription_gives_messages_in_order_with_receive_times(graph):
    """ff_common.ros.PolledSubscription: no executor callback; drain() hands every message
    waiting, oldest first, with its middleware receive time on the monotonic clock, also
    when it is read long after it arrived (the point: a busy reader sees the true age)."""
    node = graph.node('polled')
    sub = ros.PolledSubscription(node, JointState, 'polled_states', QOS)
    pub = node.create_publisher(JointState, 'polled_states', QOS)
    # A witness: an ordinary subscription, whose callback time bounds the arrival.
    arrived: list[tuple[float, float]] = []
    node.create_subscription(JointState, 'polled_states',
                             lambda m: arrived.append((m.position[0], time.monotonic())), QOS)
    assert sub.topic_name == '/polled_states'
    wait_for(lambda: pub.get_subscription_count() >= 2, what='both subscriptions matched')
    # Handshake instead of a settling sleep: a sentinel until the witness has one, then
    # both readers are matched and the sentinels are drained away.
    wait_for(lambda: pub.publish(JointState(name=['a'], position=[-1.0])) or arrived,
             what='a sentinel through the witness')
    wait_for(lambda: sub.drain(lambda m, t: None) >= 0 and any(v == -1.0 for v, _ in arrived),
             what='the sentinels drained')
    wait_for(lambda: sub.drain(lambda m, t: None) == 0, what='no sentinel left')
    arrived.clear()
    before = time.monotonic()
    for k in range(5):
        pub.publish(JointState(name=['a'], position=[float(k)]))
    wait_for(lambda: len([v for v, _ in arrived if v >= 0]) == 5, what='five at the witness')
    seen = max(t for v, t in arrived if v >= 0)
    # Read late, and only once the witness had them all: the receive times stay the
    # arrival's, so they come before `seen`, not at the read (READ_LATE after it).
    time.sleep(READ_LATE)
    read = time.monotonic()
    got: list[tuple[float, float]] = []
    wait_for(lambda: sub.drain(lambda m, t: got.append((m.position[0], t))) >= 0
             and len([v for v, _ in got if v >= 0]) == 5, what='five messages drained')
    assert sub.drain(lambda m, t: got.append((m.position[0], t))) == 0
    got = [(v, t) for v, t in got if v >= 0]
    assert [v for v, _ in got] == [0.0, 1.0, 2.0, 3.0, 4.0]
    stamps = [t for _, t in got]
    assert stamps == sorted(stamps)
    # from the system clock, converted (a few us of jitter)
    assert before - 0.005 <= stamps[0] and stamps[-1] <= seen + 0.005 < read
    sub.destroy()
    sub.destroy()
    pub.publish(JointState(name=['a'], position=[5.0]))
    assert sub.drain(lambda m, t: got.append((m.position[0], t))) == 0


def test_log_at_takes_a_level_chosen_at_run_time(graph):
    """rclpy keys a log call by its call site and refuses a site whose severity changes
    (the canary: a goal logged 'aborted' then 'succeeded' from one line ended the
    compensator's spin); ff_common.ros.log_at gives each level a site of its own."""
    logger = graph.node('log_levels').get_logger()

    def naive(level: str) -> None:
        (logger.info if level == 'info' else logger.error)(f'naive {level}')

    naive('error')
    with pytest.raises(ValueError, match='severity cannot be changed'):
        naive('info')
    for level in ('error', 'info', 'warn', 'info', 'error'):
        ros.log_at(logger, level, f'log_at {level}')
