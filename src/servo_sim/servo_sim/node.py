"""ROS 2 wiring of the servo drive simulator (``ros2 run servo_sim node``).

Subscribes to the command stream ``modified_taught_data``
(sensor_msgs/JointState, position = u[n]), runs :class:`servo_sim.drive.Drive`
per joint, and publishes ``joint_states`` (position y, velocity y') and
``control_input`` (a JointState whose *velocity* field is w, the
velocity-loop reference in rad/s), each stamped like the command it answers,
plus saturation counts on /diagnostics.

Modes (parameter ``mode``):

* ``lockstep`` (default): one model step per received command; the outputs
  are a deterministic function of the commands, equal to
  :func:`ff_common.servo_model.simulate`.
* ``wall_clock``: the drive's own T clock (a deadline thread). At each tick
  it takes the newest command; if none arrived since the last tick it holds
  the last one and counts the hold. Commands overwritten before a tick are
  counted as skipped.
"""

from __future__ import annotations

import threading
from dataclasses import replace
from typing import Any

import numpy as np
import rclpy
from numpy.typing import NDArray
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ff_common.deadline import DeadlineStreamer
from ff_common.ros import (changed_values, declare_config, diagnostic_array, ns_from_stamp,
                           read_config_values, spin_node, stamp_from_ns)

from .config import ServoConfig, ServoConfigError, validate
from .drive import Drive

__all__ = ['ServoSimNode', 'main']

# name: (description, read_only); defaults and types come from ServoConfig.
_PARAMS: dict[str, tuple[str, bool]] = {
    'kp': ('position-loop gain Kp [1/s]', False),
    'kv': ('velocity-loop gain Kv [1/s]', False),
    'w_max': ('control-input saturation w_m [rad/s]', False),
    'period': ('drive period T [s]', False),
    'mode': ('lockstep | wall_clock', True),
    'qos_depth': ('history depth of commands and outputs [samples]', True),
    'idle_timeout': ('wall_clock: stop stepping after this long without commands [s]', False),
}


_DEFAULTS = ServoConfig()


class ServoSimNode(Node):  # type: ignore[misc]  # rclpy ships no type information
    """Simulated joint drives with control-input saturation.

    Parameters
    ----------
    node_name : str
        Default ``'servo_sim'``.
    **kwargs
        Passed to :class:`rclpy.node.Node`.
    """

    def __init__(self, node_name: str = 'servo_sim', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        declare_config(self, _DEFAULTS, _PARAMS)
        self.cfg = validate(ServoConfig(**read_config_values(self, _DEFAULTS, _PARAMS)))
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._lock = threading.Lock()
        self.drive: Drive | None = None
        self.joint_names: list[str] = []
        self.rejected = 0        # commands refused (names, sizes, non-finite)
        self.holds = 0           # wall_clock: ticks that held the last command mid-stream
        self.skipped = 0         # wall_clock: commands overwritten before a tick
        self._pending_holds = 0
        self._latest: tuple[NDArray[np.float64], int] | None = None
        self._last_command: NDArray[np.float64] | None = None
        self._fresh = False
        self._idle_ticks = 0
        self._reset_requested = False

        # Reliable with a deep history: a stall delays commands, never drops them.
        qos = QoSProfile(depth=self.cfg.qos_depth, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
        self.state_pub = self.create_publisher(JointState, 'joint_states', qos)
        self.input_pub = self.create_publisher(JointState, 'control_input', qos)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.command_sub = self.create_subscription(JointState, 'modified_taught_data',
                                                    self._on_command, qos)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.create_timer(1.0, self._publish_diagnostics)
        self._drive_clock: DeadlineStreamer | None = None
        if self.cfg.mode == 'wall_clock':
            self._drive_clock = DeadlineStreamer(self.cfg.period, 2**62, self._tick,
                                                 record_lateness=False)
            self._drive_clock.start()
        self.get_logger().info(f'ready ({self.cfg.mode}): Kp={self.cfg.kp} Kv={self.cfg.kv} '
                               f'w_max={self.cfg.w_max} rad/s T={self.cfg.period} s')

    def _on_set_parameters(self, params: list[rclpy.Parameter]) -> SetParametersResult:
        changes = changed_values(params, _DEFAULTS, _PARAMS)
        if not changes:
            return SetParametersResult(successful=True)
        try:
            cfg = validate(replace(self.cfg, **changes))
        except (ServoConfigError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            self.cfg = cfg
            self._reset_requested = True   # new gains take effect from rest
        return SetParametersResult(successful=True)

    # -- commands -------------------------------------------------------------------
    def _validate(self, msg: JointState) -> NDArray[np.float64] | None:
        names = list(msg.name)
        position = np.asarray(msg.position, dtype=float)
        problem = ''
        if not names or len(names) != position.size:
            problem = (f'command has {len(names)} names and {position.size} positions')
        elif self.joint_names and names != self.joint_names:
            problem = f'command names {names} differ from the drive joints {self.joint_names}'
        elif not np.all(np.isfinite(position)):
            problem = f'command position is not finite: {position.tolist()}'
        if problem:
            self.rejected += 1
            self.get_logger().warn(f'{problem}; holding the last command',
                                   throttle_duration_sec=1.0)
            return None
        return position

    def _ensure_drive(self, names: list[str], position: NDArray[np.float64]) -> Drive:
        if self.drive is None or self._reset_requested:
            cfg = self.cfg
            self.drive = Drive(cfg.kp, cfg.kv, cfg.period, cfg.w_max, position)
            self.joint_names = names
            self._reset_requested = False
        return self.drive

    def _on_command(self, msg: JointState) -> None:
        with self._lock:
            position = self._validate(msg)
            stamp_ns = ns_from_stamp(msg.header.stamp)
            if position is None:
                if self._last_command is None:
                    return
                position = self._last_command
            else:
                self._ensure_drive(list(msg.name), position)
            if self.cfg.mode == 'lockstep':
                self._last_command = position
                self._step(position, stamp_ns)
            else:
                if self._fresh:
                    self.skipped += 1
                self._latest = (position, stamp_ns)
                self._fresh = True

    def _step(self, command: NDArray[np.float64], stamp_ns: int) -> None:
        assert self.drive is not None
        out = self.drive.step(command)
        stamp = stamp_from_ns(stamp_ns)
        state = JointState(name=self.joint_names, position=out.position.tolist(),
                           velocity=out.velocity.tolist())
        state.header.stamp = stamp
        w = JointState(name=self.joint_names, velocity=out.control_input.tolist())
        w.header.stamp = stamp
        self.state_pub.publish(state)
        self.input_pub.publish(w)

    def _tick(self, n: int, due_ns: int) -> None:
        with self._lock:
            if self.drive is None:
                return
            if self._fresh:
                assert self._latest is not None
                self._last_command = self._latest[0]
                self._fresh = False
                self.holds += self._pending_holds
                self._pending_holds = 0
                self._idle_ticks = 0
            else:
                self._idle_ticks += 1
                if self._idle_ticks * self.cfg.period > self.cfg.idle_timeout:
                    self._pending_holds = 0      # idle after a stream: not a miss
                    return
                self._pending_holds += 1
            if self._last_command is not None:
                self._step(self._last_command, due_ns)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            self._reset_requested = True
            self._last_command = None
        response.success, response.message = True, 'the next command puts the drive at rest'
        return response

    def _publish_diagnostics(self) -> None:
        with self._lock:
            drive = self.drive
            counts = drive.saturated_counts.tolist() if drive is not None else []
            steps = drive.steps if drive is not None else 0
            values = [('mode', self.cfg.mode), ('steps', str(steps)),
                      ('rejected commands', str(self.rejected))]
            values += [(f'saturated samples {n}', str(c))
                       for n, c in zip(self.joint_names, counts, strict=True)]
            if self.cfg.mode == 'wall_clock':
                values += [('held (late) ticks', str(self.holds)),
                           ('skipped commands', str(self.skipped))]
        saturated = sum(counts)
        level = DiagnosticStatus.WARN if saturated or self.rejected else DiagnosticStatus.OK
        message = (f'{saturated} saturated joint-samples in {steps} steps' if drive is not None
                   else 'waiting for commands')
        self.diag_pub.publish(diagnostic_array(self, level, 'drive', message, values))

    def destroy_node(self) -> None:
        """Stop the wall-clock thread, publish the final counts, then destroy."""
        if self._drive_clock is not None:
            self._drive_clock.stop()
            self._drive_clock.join(1.0)
        if self.context.ok():
            self._publish_diagnostics()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run servo_sim node``."""
    spin_node(ServoSimNode, args=args, config_errors=(ServoConfigError,))


if __name__ == '__main__':
    main()
