"""Helpers for tests that run real nodes in this process over loopback DDS.

:class:`Graph` is an rclpy context (on the session's private ROS_DOMAIN_ID,
see tests/conftest.py) and a single-threaded executor spinning in a
background thread; everything is destroyed and shut down afterwards.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402
from builtin_interfaces.msg import Duration  # noqa: E402


class Graph:
    """An rclpy context with an executor thread; nodes added are spun and destroyed."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        # Single-threaded on purpose: with rclpy 7.1 (Jazzy) a MultiThreadedExecutor
        # spun with spin_once() sometimes stops servicing a subscription under a burst
        # of messages (seen here: 31 of 300 delivered); the nodes' own main() uses
        # rclpy.spin(), i.e. a SingleThreadedExecutor, too.
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes: list[Any] = []
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # context shut down underneath
            pass

    def add(self, node: Any) -> Any:
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, name: str) -> Any:
        return self.add(rclpy.create_node(name, context=self.context))

    def close(self) -> None:
        for node in reversed(self.nodes):
            self.executor.remove_node(node)
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(2.0)
        self.executor.shutdown()


def wait_for(predicate: Callable[[], bool], timeout: float = 30.0, what: str = 'condition') -> None:
    """Poll ``predicate`` until true, or fail the test after ``timeout`` seconds.

    The bound only ends a hung test; nothing is asserted about the time taken. 30 s by
    default: discovery on a busy machine (an action server seen by its client, seen
    once at 10 s) takes seconds when an announcement is missed."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.01)
    pytest.fail(f'timed out after {timeout} s waiting for {what}')


def wait_matched(*pairs: tuple[Any, Any], settle: float = 0.3) -> None:
    """Wait until each (publisher, subscription) pair sees the other, then let the
    reliable handshake settle: samples sent to a half-matched reader can be lost."""
    for pub, sub in pairs:
        wait_for(lambda pub=pub, sub=sub: (pub.get_subscription_count() >= 1
                                           and sub.get_publisher_count() >= 1),
                 what=f'{pub.topic_name} matched')
    time.sleep(settle)


def ramp_trajectory(n: int = 400, period: float = 0.002,
                    names: tuple[str, ...] = ('joint1', 'joint2')) -> np.ndarray:
    """A smooth rest-to-rest move, (n, J) rad: small enough to stay unsaturated at mu=-165."""
    s = np.linspace(0.0, 1.0, n)
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    return np.column_stack([(0.1 + 0.05 * j) * blend + 0.2 * j for j in range(len(names))])


def trajectory_msg(positions: np.ndarray, period: float = 0.002,
                   names: tuple[str, ...] = ('joint1', 'joint2')) -> JointTrajectory:
    """A JointTrajectory with one point per sample at n * period."""
    msg = JointTrajectory(joint_names=list(names))
    step = round(period * 1e9)
    for n, row in enumerate(positions):
        ns = n * step
        msg.points.append(JointTrajectoryPoint(
            positions=[float(v) for v in row],
            time_from_start=Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
    return msg


#: model_tolerance for a compensator whose robot is a :class:`FakeRobot` that rests where
#: it is put or jumps to each command (not the model's loop): < 0 turns the model
#: watchdog, which stops a stream the robot does not follow, off for tests about
#: something else. Its own tests (tests/core/test_model_watch.py, tests/faults/
#: test_model_watch.py) use robots that follow, or that fail to on purpose.
STILL_ROBOT_MODEL_TOLERANCE = -1.0
#: ``robot_command_timeout`` for a compensator commanding a FakeRobot, which never gives a
#: motion up (this test process's executor can stall for more than the default 0.1 s).
FAKE_ROBOT_COMMAND_TIMEOUT = 0.0


class FakeRobot:
    """A stand-in for a cell's joint_state_broadcaster: publishes ``positions`` (settable)
    on ``joint_states`` every ``period`` seconds from ``node`` (spun by the Graph)."""

    def __init__(self, node: Any, names: tuple[str, ...] = ('joint1', 'joint2'),
                 positions: Any = (0.0, 0.2), period: float = 0.01) -> None:
        from sensor_msgs.msg import JointState

        self._msg_type = JointState
        self.node = node
        self.names = list(names)
        self.positions = [float(p) for p in positions]
        self.pub = node.create_publisher(JointState, 'joint_states', 10)
        self.timer = node.create_timer(period, self._tick)

    def _tick(self) -> None:
        msg = self._msg_type(name=self.names, position=self.positions)
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)

    def silence(self) -> None:
        """Stop publishing (the feedback goes stale)."""
        self.timer.cancel()
