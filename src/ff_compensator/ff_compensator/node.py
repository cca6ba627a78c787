"""ROS 2 wiring of the feedforward compensator (``ros2 run ff_compensator node``).

Takes ``taught_data`` (trajectory_msgs/JointTrajectory), selects the pole at
start-up and computes the modified taught data offline
(:func:`ff_compensator.prepare.prepare`), then streams one
sensor_msgs/JointState per sample on ``modified_taught_data`` every T from a
deadline thread (:class:`ff_common.deadline.DeadlineStreamer`). All
numerics live in the ROS-free modules; this file only wires topics,
services and parameters to them.
"""

from __future__ import annotations

import threading
from dataclasses import replace
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.timer import Timer
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from ff_common.deadline import DeadlineStreamer, StreamStats
from ff_common.ros import (changed_values, declare_config, diagnostic_array,
                           read_config_values, spin_node, stamp_from_ns)
from ff_common.taught import from_joint_trajectory

from .config import CompensatorConfig, ConfigError, validate
from .prepare import Prepared, format_summary, prepare, summary_rows

__all__ = ['CompensatorNode', 'main', 'TAUGHT_QOS']

#: taught_data is a one-shot, whole trajectory: reliable, and transient_local
#: so a compensator started after the planner still receives it (depth 1:
#: only the latest trajectory matters).
TAUGHT_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL,
                        history=HistoryPolicy.KEEP_LAST)

# name: (description, read_only); defaults and types come from CompensatorConfig.
_PARAMS: dict[str, tuple[str, bool]] = {
    'kv': ('velocity-loop gain Kv [1/s] (manufacturer setting)', False),
    'kp': ('position-loop gain Kp [1/s]', False),
    'w_max': ('control-input limit w_m [rad/s]', False),
    'period': ('sample period T [s] of taught data and stream', False),
    'p': ('decay threshold of eq. (21), in (0, 1)', False),
    'selection': ('pole selection: paper | exact | none (uncompensated)', False),
    'discretization': ('discretization of F(s): zoh | tustin', False),
    'pole': ('fixed pole mu [1/s] (< 0) overriding the selection; 0.0 = select', False),
    'mu_fastest': ('fastest pole searched [1/s]; 0.0 = -10 Kv', False),
    'mu_slowest': ('slowest pole searched [1/s]; 0.0 = -Kv/2', False),
    'joint_names': ('joints accepted (any order); empty = as in taught_data', False),
    'qos_depth': ('history depth of the command stream [samples]', True),
    'start': ('on_taught_data | on_service (~/start)', False),
    'start_delay': ('delay between ready and the first sample [s]', False),
    'wait_for_subscribers': ('stream only once this many subscribers matched', False),
}
_DEFAULTS = CompensatorConfig()


class CompensatorNode(Node):  # type: ignore[misc]  # rclpy ships no type information
    """Select the feedforward pole for each taught trajectory and stream u every T.

    Parameters
    ----------
    node_name : str
        Default ``'ff_compensator'``.
    **kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``parameter_overrides``, ``context``).
    """

    def __init__(self, node_name: str = 'ff_compensator', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        declare_config(self, _DEFAULTS, _PARAMS)
        self.declare_parameter('mirror_topic', '', ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING, read_only=True,
            description='also publish u as std_msgs/Float64MultiArray here '
                        '(e.g. /forward_position_controller/commands); empty = off'))
        self.cfg = validate(CompensatorConfig(**read_config_values(self, _DEFAULTS, _PARAMS)))
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._lock = threading.Lock()
        self.prepared: Prepared | None = None
        self.streamer: DeadlineStreamer | None = None
        self.last_stats: StreamStats | None = None
        self.streams_completed = 0
        self._last_error = ''

        # The command stream must survive a machine stall without loss: reliable,
        # keep_last sized by qos_depth samples (default 2 s at 2 ms).
        stream_qos = QoSProfile(depth=self.cfg.qos_depth, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.VOLATILE,
                                history=HistoryPolicy.KEEP_LAST)
        self.command_pub = self.create_publisher(JointState, 'modified_taught_data', stream_qos)
        mirror = self.get_parameter('mirror_topic').value
        self.mirror_pub = (self.create_publisher(Float64MultiArray, mirror, stream_qos)
                           if mirror else None)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(JointTrajectory, 'taught_data', self._on_taught_data, TAUGHT_QOS)
        self.create_service(Trigger, '~/start', self._on_start)
        self.create_service(Trigger, '~/stop', self._on_stop)
        self._waiting_timer: Timer | None = None
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(
            f'ready: waiting for taught_data (selection={self.cfg.selection}, '
            f'discretization={self.cfg.discretization}, w_max={self.cfg.w_max} rad/s)')

    # -- parameters -----------------------------------------------------------------
    def _on_set_parameters(self, params: list[rclpy.Parameter]) -> SetParametersResult:
        changes = changed_values(params, _DEFAULTS, _PARAMS)
        if not changes:
            return SetParametersResult(successful=True)
        try:
            candidate = validate(replace(self.cfg, **changes))
        except (ConfigError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.cfg = candidate
        self.get_logger().info(f'parameters changed (apply to the next trajectory): {changes}')
        return SetParametersResult(successful=True)

    # -- taught data ----------------------------------------------------------------
    def _reject(self, what: str) -> None:
        self._last_error = what
        self.get_logger().error(f'taught_data rejected, nothing streamed: {what}')
        self._publish_status(DiagnosticStatus.ERROR, f'taught_data rejected: {what}', [])

    def _on_taught_data(self, msg: JointTrajectory) -> None:
        if self.streamer is not None and self.streamer.running:
            self._reject('a stream is in progress; call ~/stop before sending a new trajectory')
            return
        cfg = self.cfg
        try:
            taught = from_joint_trajectory(msg, cfg.period, expected_joints=cfg.joint_names)
            prep = prepare(taught, cfg)
        except ValueError as exc:  # TrajectoryError, InfeasibleTrajectoryError, bad numbers
            self._reject(str(exc))
            return
        with self._lock:
            self.prepared = prep
            self._last_error = ''
        self.get_logger().info(format_summary(summary_rows(prep)))
        if not prep.within_limit:
            self.get_logger().warn('the exact check predicts saturation: simulated peak |w| '
                                   f'exceeds w_max = {cfg.w_max} rad/s on some joint')
        self._publish_status(*self._selection_status(prep))
        if taught.resampled:
            self.get_logger().warn(f'taught_data was not on the {cfg.period} s grid: '
                                   'linearly resampled')
        if cfg.start == 'on_taught_data':
            self.start_stream()

    # -- streaming ------------------------------------------------------------------
    def start_stream(self) -> tuple[bool, str]:
        """Start streaming the prepared commands; returns (started, message)."""
        with self._lock:
            prep = self.prepared
            if prep is None:
                return False, 'no valid trajectory prepared'
            if self.streamer is not None and self.streamer.running:
                return False, 'already streaming'
            if self._waiting_timer is not None:
                return False, 'already waiting for subscribers'
        need = self.cfg.wait_for_subscribers
        if need and self.command_pub.get_subscription_count() < need:
            self.get_logger().info(f'waiting for {need} subscriber(s) on '
                                   f'{self.command_pub.topic_name}')
            self._waiting_timer = self.create_timer(0.05, self._check_subscribers)
            return True, f'waiting for {need} subscriber(s)'
        return self._launch(prep)

    def _check_subscribers(self) -> None:
        if self.command_pub.get_subscription_count() >= self.cfg.wait_for_subscribers:
            self.destroy_timer(self._waiting_timer)
            self._waiting_timer = None
            if self.prepared is not None:
                self._launch(self.prepared)

    def _launch(self, prep: Prepared) -> tuple[bool, str]:
        names = list(prep.taught.joint_names)
        rows = prep.commands.tolist()   # Python floats: cheap per-sample message fill
        pub, mirror = self.command_pub, self.mirror_pub

        def publish(n: int, due_ns: int) -> None:
            msg = JointState()
            msg.header.stamp = stamp_from_ns(due_ns)
            msg.name = names
            msg.position = rows[n]
            pub.publish(msg)
            if mirror is not None:
                mirror.publish(Float64MultiArray(data=rows[n]))

        streamer = DeadlineStreamer(prep.config.period, len(rows), publish,
                                    on_done=self._on_stream_done)
        with self._lock:
            self.streamer = streamer
        streamer.start(delay=prep.config.start_delay)
        self.get_logger().info(f'streaming {len(rows)} samples on {pub.topic_name} '
                               f'every {prep.config.period * 1e3:g} ms')
        return True, f'streaming {len(rows)} samples'

    def _on_stream_done(self, stats: StreamStats) -> None:
        self.last_stats = stats
        streamer = self.streamer
        if streamer is not None and streamer.error is not None:
            self.get_logger().error(f'stream aborted by an error: {streamer.error!r}')
        if stats.complete:
            self.streams_completed += 1
        self.get_logger().info(
            f'stream {"complete" if stats.complete else "stopped"}: '
            f'{stats.published}/{stats.total} samples, {stats.late} late '
            f'(> {stats.late_threshold * 1e3:g} ms), '
            f'max lateness {stats.max_lateness * 1e3:.2f} ms, '
            f'p99 {stats.percentile(99) * 1e3:.2f} ms')
        self._publish_diagnostics()

    def _on_start(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.start_stream()
        return response

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        streamer = self.streamer
        if streamer is None or not streamer.running:
            response.success, response.message = False, 'not streaming'
        else:
            streamer.stop()
            streamer.join(1.0)
            response.success = True
            response.message = f'stopped after {streamer.stats.published} samples'
        return response

    # -- diagnostics ----------------------------------------------------------------
    def stream_rows(self) -> list[tuple[str, str]]:
        """Stream timing as (key, value) strings."""
        streamer = self.streamer
        if streamer is None:
            return [('state', 'idle')]
        s = streamer.stats
        state = 'streaming' if streamer.running else ('complete' if s.complete else 'stopped')
        return [('state', state), ('published', str(s.published)), ('total', str(s.total)),
                ('late', str(s.late)), ('max lateness [ms]', f'{s.max_lateness * 1e3:.3f}'),
                ('p99 lateness [ms]', f'{s.percentile(99) * 1e3:.3f}'),
                ('streams completed', str(self.streams_completed))]

    @staticmethod
    def _selection_status(prep: Prepared) -> tuple[bytes, str, list[tuple[str, str]]]:
        """(level, message, rows) of the selection.

        WARN when the exact check predicts saturation, else OK.
        """
        text = f'mu = {prep.mu:.3f} 1/s' if prep.mu is not None else 'uncompensated'
        if prep.within_limit:
            return DiagnosticStatus.OK, text, summary_rows(prep)
        return (DiagnosticStatus.WARN, text + ' (exact check: saturation expected)',
                summary_rows(prep))

    def _publish_status(self, level: bytes, message: str, rows: list[tuple[str, str]],
                        topic: str = 'selection') -> None:
        self.diag_pub.publish(diagnostic_array(self, level, topic, message, rows))

    def _publish_diagnostics(self) -> None:
        prep = self.prepared
        if self._last_error:
            self._publish_status(DiagnosticStatus.ERROR,
                                 f'taught_data rejected: {self._last_error}', [])
        elif prep is not None:
            self._publish_status(*self._selection_status(prep))
        else:
            self._publish_status(DiagnosticStatus.OK, 'waiting for taught_data', [])
        streamer = self.streamer
        late = streamer is not None and streamer.stats.late > 0
        rows = self.stream_rows()
        self._publish_status(DiagnosticStatus.WARN if late else DiagnosticStatus.OK,
                             rows[0][1], rows, topic='stream')

    def destroy_node(self) -> None:
        """Stop the stream thread before the node goes away."""
        if self.streamer is not None:
            self.streamer.stop()
            self.streamer.join(1.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run ff_compensator node``."""
    spin_node(CompensatorNode, args=args, config_errors=(ConfigError,))


if __name__ == '__main__':
    main()
