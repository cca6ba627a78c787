"""ROS 2 wiring of the servo drive simulator (``ros2 run servo_sim node``).

A stand-in for a cell's joint drives, for the demo and the tests. The drive
(:class:`servo_sim.drive.Drive`, one per node, all joints) exists from
start-up, at rest on ``initial_positions``, and behaves like a real drive
behind a ``joint_state_broadcaster``:

* Commands: ``modified_taught_data`` (sensor_msgs/JointState, position = u[n]),
  matched to ``joint_names`` by name, in any order. A command with missing or
  unknown names, repeated names, a size mismatch or a non-finite position is
  rejected (counted, throttled warning naming them) and the last command is
  held.
* Outputs: ``joint_states`` (position y, velocity y', in ``joint_names``
  order) and ``control_input`` (a JointState whose *velocity* field is w, the
  velocity-loop reference in rad/s, published for every model step only).
* Broadcast: a deadline thread (:class:`ff_common.deadline.DeadlineStreamer`)
  ticks every period T from start-up. ``joint_states`` is published on every
  tick, also before the first command and after a stream ends, except in
  lockstep mode while commands arrive (then each command is answered
  instead). Tick messages are stamped with the tick's due time on the wall
  clock (``time.time_ns`` base, multiples of T apart).
* Modes (parameter ``mode``, read-only):

  - ``lockstep`` (default): while commands arrive (one within the last
    ``command_timeout``) the drive makes one model step per received command
    and answers it on both outputs, stamped with the command's stamp; the
    answers are a deterministic function of the commands and equal
    :func:`ff_common.servo_model.simulate` bit for bit when the drive starts
    at rest on the first command (``initial_positions`` = u[0]).
  - ``wall_clock``: the drive steps on its own T clock. At each tick it takes
    the newest command; if none arrived since the last tick it holds the last
    one and counts the hold (once a later command shows the stream went on).
    Commands overwritten before a tick are counted as skipped.

* End of a stream: ``command_timeout`` after the last command the stream
  counts as ended. If the drive was moving then (the last two commands differ
  or |y'| exceeds :data:`servo_sim.drive.REST_VELOCITY`, both judged when the
  last command was applied), an ERROR 'drive' status saying that commands
  stopped mid-motion, with the time since the last command, is published on
  /diagnostics at once, and counted; it clears when commands resume. In both
  modes the drive then keeps stepping on its own clock, holding the last
  command, so the state settles like a real drive's. Once it is at rest
  (:meth:`~servo_sim.drive.Drive.at_rest`) and ``max(idle_timeout,
  command_timeout)`` has passed since the last command it *parks*: no more
  model steps (the step count freezes) while ``joint_states`` keeps being
  broadcast with the unchanged state. A stream that ends at rest is not an
  error.
* The simulated plant can differ from the compensator's model
  (:class:`servo_sim.drive.Plant`, ideal by default): ``plant_kp`` /
  ``plant_kv`` (the gains the plant really has; ``kp`` / ``kv`` stay the
  nominal ones), ``coulomb_friction``, ``viscous_friction`` (empty, one value
  or one per joint) and ``feedback_resolution`` (the published position and
  the position loop's y are multiples of it; the true state is kept).
* Parameters that change the loop model (kp, kv, w_max, period and the
  plant's) are applied only while the drive is at rest and no command arrived
  within ``command_timeout``, keeping the state (no jump); otherwise the change is
  rejected with a reason naming the parameter. ``command_timeout``,
  ``idle_timeout`` and ``initial_positions`` (used by the next reset) change
  at any time; ``joint_names``, ``mode`` and ``qos_depth`` are read-only.
* ``~/reset`` (std_srvs/Trigger, simulator only): the drive at rest on
  ``initial_positions``, all counters cleared; refused while commands arrive.
* /diagnostics: a 'drive' status every second (and at once on a mid-motion
  stop): ERROR while stopped mid-motion, else WARN after saturated samples or
  rejected commands, else OK; values: mode, state, steps, commands, rejected
  commands, mid-motion command timeouts, seconds since the last command,
  saturated samples per joint and, in wall_clock mode, held (late) ticks and
  skipped commands.
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np
import rclpy
from numpy.typing import NDArray
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ff_common.deadline import DeadlineStreamer
from ff_common.ros import (changed_values, declare_config, diagnostic_array, ns_from_stamp,
                           read_config_values, spin_node, stamp_from_ns)

from .config import MODEL_FIELDS, ServoConfig, ServoConfigError, plant, validate
from .drive import REST_VELOCITY, Drive, commands_differ

__all__ = ['ServoSimNode', 'main']

# name: (description, read_only); defaults and types come from ServoConfig.
_PARAMS: dict[str, tuple[str, bool]] = {
    'kp': ('position-loop gain Kp [1/s]; changed only at rest', False),
    'kv': ('velocity-loop gain Kv [1/s]; changed only at rest', False),
    'w_max': ('control-input saturation w_m [rad/s]; changed only at rest', False),
    'period': ('drive and joint_states period T [s]; changed only at rest', False),
    'mode': ('lockstep | wall_clock', True),
    'qos_depth': ('history depth of commands and outputs [samples]', True),
    'joint_names': ('the drive joints; commands are matched by name', True),
    'initial_positions': ('rest position at start-up and after ~/reset [rad], one per joint',
                          False),
    'command_timeout': ('the stream has ended after this long without a command [s]', False),
    'idle_timeout': (('a drive at rest parks (stops stepping, keeps broadcasting) after '
                      'this long without a command, at least command_timeout [s]'), False),
    'plant_kp': (("the simulated plant's real position gain [1/s]: empty = kp, one value or "
                  'one per joint; changed only at rest'), False),
    'plant_kv': (("the simulated plant's real velocity gain [1/s]: empty = kv, one value or "
                  'one per joint; changed only at rest'), False),
    'coulomb_friction': (('Coulomb friction Fc of the plant [rad/s^2]: empty = 0, one value or '
                          'one per joint; changed only at rest'), False),
    'viscous_friction': (('viscous friction b of the plant [1/s]: empty = 0, one value or one '
                          'per joint; changed only at rest'), False),
    'feedback_resolution': (('resolution of the measured (published, fed back) position [rad]; '
                             '0 = exact; changed only at rest'), False),
}
# Declared here with its own type (declare_config types every list as string[]).
_DOUBLE_ARRAYS = ('initial_positions', 'plant_kp', 'plant_kv', 'coulomb_friction',
                  'viscous_friction')

_DEFAULTS = ServoConfig()
_NS = 1_000_000_000


def _declare(node: Node) -> None:
    declare_config(node, _DEFAULTS, {k: v for k, v in _PARAMS.items()
                                     if k not in _DOUBLE_ARRAYS})
    for name in _DOUBLE_ARRAYS:
        description, read_only = _PARAMS[name]
        descriptor = ParameterDescriptor(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                                         description=description, read_only=read_only,
                                         dynamic_typing=True)   # [0, 0, 0] is accepted too
        node.declare_parameter(name, list(getattr(_DEFAULTS, name)), descriptor)


def _plant_text(cfg: ServoConfig) -> str:
    """', plant: ...' naming the plant options that differ from the model, or ''."""
    rows = [f'{name}={list(getattr(cfg, name))}' for name in
            ('plant_kp', 'plant_kv', 'coulomb_friction', 'viscous_friction')
            if getattr(cfg, name)]
    if cfg.feedback_resolution:
        rows.append(f'feedback_resolution={cfg.feedback_resolution} rad')
    return f'; plant: {" ".join(rows)}' if rows else ''


class ServoSimNode(Node):  # type: ignore[misc]  # rclpy ships no type information
    """Simulated joint drives with control-input saturation (see the module docstring).

    Parameters
    ----------
    node_name : str
        Default ``'servo_sim'``.
    **kwargs
        Passed to :class:`rclpy.node.Node`.

    Attributes
    ----------
    drive : Drive
        The simulated drive, ``joint_names`` order (exists from start-up).
    rejected, holds, skipped, timeouts, commands : int
        Rejected commands; wall_clock ticks that held the last command
        mid-stream; wall_clock commands overwritten before a tick; streams
        that stopped mid-motion; command messages received.
    """

    def __init__(self, node_name: str = 'servo_sim', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        _declare(self)
        self.cfg = validate(ServoConfig(**read_config_values(self, _DEFAULTS, _PARAMS)))
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._lock = threading.Lock()
        self.joint_names: list[str] = list(self.cfg.joint_names)
        self._index = {name: i for i, name in enumerate(self.joint_names)}
        cfg = self.cfg
        self.drive = Drive(cfg.kp, cfg.kv, cfg.period, cfg.w_max, list(cfg.initial_positions),
                           plant=plant(cfg))
        self._clear()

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
        self._drive_clock = self._start_clock(self.cfg.period)
        self.get_logger().info(
            f'ready ({cfg.mode}): joints {self.joint_names} at rest on '
            f'{list(cfg.initial_positions)} rad, Kp={cfg.kp} Kv={cfg.kv} '
            f'w_max={cfg.w_max} rad/s T={cfg.period} s{_plant_text(cfg)}')

    def _clear(self) -> None:
        """Drive at rest on initial_positions' command, counters and stream state cleared."""
        self.rejected = 0
        self.holds = 0
        self.skipped = 0
        self.timeouts = 0
        self.commands = 0
        self._pending_holds = 0
        rest = np.asarray(self.cfg.initial_positions, dtype=float)
        self._command = rest                 # the command the drive holds
        self._previous = rest                # the one before it
        self._latest: tuple[NDArray[np.float64], int] | None = None
        self._fresh = False                  # wall_clock: _latest not applied yet
        self._last_arrival_ns: int | None = None   # monotonic
        self._streaming = False              # commands arriving (seen by the clock)
        self._moving = False                 # moving when the last command was applied
        self._stopped_mid_motion = False     # the ERROR, until commands resume
        self._parked = True                  # at rest, no model steps

    @property
    def activity(self) -> str:
        """'streaming' (commands arriving), 'holding' (stream ended, the drive settles on
        the last command) or 'at rest' (parked: no steps, joint_states broadcast only)."""
        return ('streaming' if self._streaming else 'at rest' if self._parked
                else 'holding')

    def _start_clock(self, period: float) -> DeadlineStreamer:
        clocks: list[DeadlineStreamer] = []
        clock = DeadlineStreamer(period, 2**62, self._tick, record_lateness=False,
                                 on_done=lambda stats: self._on_clock_done(clocks[0]))
        clocks.append(clock)
        clock.start()
        return clock

    def _on_clock_done(self, clock: DeadlineStreamer) -> None:
        if clock.error is not None:
            self.get_logger().error(
                f'drive clock stopped: {type(clock.error).__name__}: {clock.error}')

    # -- parameters -------------------------------------------------------------
    def _on_set_parameters(self, params: list[rclpy.Parameter]) -> SetParametersResult:
        changes = changed_values(params, _DEFAULTS, _PARAMS)
        if not changes:
            return SetParametersResult(successful=True)
        try:
            cfg = validate(replace(self.cfg, **changes))
        except (ServoConfigError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        model = [n for n in MODEL_FIELDS if getattr(cfg, n) != getattr(self.cfg, n)]
        with self._lock:
            if model:
                moving = self._why_moving(time.monotonic_ns())
                if moving:
                    reason = (f'{", ".join(model)} not changed: the drive is moving ({moving}); '
                              f'model parameters change only at rest, at least '
                              f'command_timeout after the last command')
                    return SetParametersResult(successful=False, reason=reason)
                # At rest: the new loop continues from the current state (no jump).
                self.drive.reconfigure(cfg.kp, cfg.kv, cfg.period, cfg.w_max, plant(cfg))
            old_period, self.cfg = self.cfg.period, cfg
        if cfg.period != old_period:
            self._drive_clock.stop()
            self._drive_clock.join(1.0)
            self._drive_clock = self._start_clock(cfg.period)
        return SetParametersResult(successful=True)

    def _arrival_age(self, now_ns: int) -> float | None:
        """Seconds since the last command, None before the first one (or after a reset)."""
        return None if self._last_arrival_ns is None else (now_ns - self._last_arrival_ns) / _NS

    def _why_moving(self, now_ns: int) -> str:
        """'' when the drive is at rest and no command arrived within command_timeout."""
        age = self._arrival_age(now_ns)
        if age is not None and age <= self.cfg.command_timeout:
            return (f'commands arriving: the last one {age:.3f} s ago, within '
                    f'command_timeout {self.cfg.command_timeout} s')
        if not self.drive.at_rest(self._command):
            speed = float(np.max(np.abs(self.drive.state.velocity)))
            return (f"settling on the held command: |y'| = {speed:.3g} rad/s "
                    f'(at rest: <= {REST_VELOCITY} rad/s)')
        return ''

    # -- commands ---------------------------------------------------------------
    def _match(self, msg: JointState) -> NDArray[np.float64] | None:
        """The command in ``joint_names`` order, or None (rejected, counted, warned)."""
        names = list(msg.name)
        position = np.asarray(msg.position, dtype=float)
        unknown = [n for n in names if n not in self._index]
        missing = [n for n in self.joint_names if n not in names]
        problem = ''
        if len(names) != position.size:
            problem = f'command has {len(names)} names and {position.size} positions'
        elif len(set(names)) != len(names):
            problem = f'command names {names} repeat a joint'
        elif unknown or missing:
            problem = (f'command names {names} do not match the drive joints '
                       f'{self.joint_names}: unknown {unknown}, missing {missing}')
        elif not np.all(np.isfinite(position)):
            values = dict(zip(names, position.tolist(), strict=True))
            problem = f'command position is not finite: {values}'
        if problem:
            self.rejected += 1
            self.get_logger().warn(f'{problem}; holding the last command',
                                   throttle_duration_sec=1.0)
            return None
        command = np.empty(len(self.joint_names))
        command[[self._index[n] for n in names]] = position
        return command

    def _on_command(self, msg: JointState) -> None:
        with self._lock:
            self.commands += 1
            self._last_arrival_ns = time.monotonic_ns()
            self._streaming = True
            self._stopped_mid_motion = False
            self._parked = False
            matched = self._match(msg)
            command = self._command if matched is None else matched
            stamp_ns = ns_from_stamp(msg.header.stamp)
            if self.cfg.mode == 'lockstep':
                self._apply(command, stamp_ns)
            else:
                if self._fresh:
                    self.skipped += 1
                self._latest = (command, stamp_ns)
                self._fresh = True

    def _apply(self, command: NDArray[np.float64], stamp_ns: int) -> None:
        """Make ``command`` the held one, step once, answer, and note whether it moves."""
        self._previous, self._command = self._command, command
        self._step(stamp_ns)
        self._moving = (commands_differ(self._previous, command, self.cfg.period)
                        or float(np.max(np.abs(self.drive.state.velocity))) > REST_VELOCITY)

    def _step(self, stamp_ns: int) -> None:
        """One model step with the held command; publish y(nT), y'(nT) and w[n]."""
        out = self.drive.step(self._command)
        stamp = stamp_from_ns(stamp_ns)
        state = JointState(name=self.joint_names, position=out.position.tolist(),
                           velocity=out.velocity.tolist())
        state.header.stamp = stamp
        w = JointState(name=self.joint_names, velocity=out.control_input.tolist())
        w.header.stamp = stamp
        self.state_pub.publish(state)
        self.input_pub.publish(w)

    def _broadcast(self, stamp_ns: int) -> None:
        """Publish the current state without stepping (a parked drive)."""
        state = JointState(name=self.joint_names,
                           position=self.drive.measured_position.tolist(),
                           velocity=self.drive.state.velocity.tolist())
        state.header.stamp = stamp_from_ns(stamp_ns)
        self.state_pub.publish(state)

    # -- the drive clock ----------------------------------------------------------
    def _tick(self, n: int, due_ns: int) -> None:
        alarm = False
        with self._lock:
            now = time.monotonic_ns()
            if self._fresh:
                self._take_latest(due_ns)
                return
            ended = self._streaming and self._stream_ended(now)
            if self._streaming:
                if self.cfg.mode == 'wall_clock':
                    self._pending_holds += 1     # counted if the stream goes on
                    self._step(due_ns)
                return                           # lockstep: each command is answered
            self._hold_or_park(due_ns, now)
            alarm = ended and self._stopped_mid_motion
        if alarm:
            self._publish_diagnostics()          # at once, not only at 1 Hz

    def _take_latest(self, due_ns: int) -> None:
        """wall_clock: apply the newest command at this tick."""
        assert self._latest is not None
        self._fresh = False
        self.holds += self._pending_holds
        self._pending_holds = 0
        self._apply(self._latest[0], due_ns)

    def _stream_ended(self, now_ns: int) -> bool:
        """End the stream once command_timeout has passed; True when it just ended."""
        age = self._arrival_age(now_ns)
        if age is None or age <= self.cfg.command_timeout:
            return False
        self._streaming = False
        self._pending_holds = 0              # the end of a stream, not missed commands
        if self._moving:
            self._stopped_mid_motion = True
            self.timeouts += 1
            self.get_logger().error(
                f'commands stopped mid-motion: none for {age:.3f} s (command_timeout '
                f'{self.cfg.command_timeout} s); holding the last command')
        return True

    def _hold_or_park(self, due_ns: int, now_ns: int) -> None:
        """No stream: step holding the last command until at rest and idle, then broadcast."""
        if self._parked:
            self._broadcast(due_ns)
            return
        self._step(due_ns)
        age = self._arrival_age(now_ns)
        idle = age is None or age >= max(self.cfg.idle_timeout, self.cfg.command_timeout)
        if idle and self.drive.at_rest(self._command):
            self._parked = True

    # -- services and diagnostics ---------------------------------------------------
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            age = self._arrival_age(time.monotonic_ns())
            if age is not None and age <= self.cfg.command_timeout:
                response.success = False
                response.message = (f'reset refused: commands are arriving (the last one '
                                    f'{age:.3f} s ago, command_timeout '
                                    f'{self.cfg.command_timeout} s)')
                return response
            rest = list(self.cfg.initial_positions)
            self.drive.reset(rest)
            self._clear()
        response.success = True
        response.message = f'drive at rest on initial_positions {rest} rad; counters cleared'
        return response

    def _diagnostics(self) -> DiagnosticArray:
        with self._lock:
            counts = self.drive.saturated_counts.tolist()
            steps = self.drive.steps
            age = self._arrival_age(time.monotonic_ns())
            values = [('mode', self.cfg.mode), ('state', self.activity), ('steps', str(steps)),
                      ('commands', str(self.commands)),
                      ('rejected commands', str(self.rejected)),
                      ('mid-motion command timeouts', str(self.timeouts)),
                      ('since last command [s]', 'none yet' if age is None else f'{age:.3f}')]
            values += [(f'saturated samples {n}', str(c))
                       for n, c in zip(self.joint_names, counts, strict=True)]
            if self.cfg.mode == 'wall_clock':
                values += [('held (late) ticks', str(self.holds)),
                           ('skipped commands', str(self.skipped))]
            stopped, rejected = self._stopped_mid_motion, self.rejected
        saturated = sum(counts)
        level = DiagnosticStatus.WARN if saturated or rejected else DiagnosticStatus.OK
        message = f'{saturated} saturated joint-samples in {steps} steps'
        if stopped:
            level = DiagnosticStatus.ERROR
            message = (f'commands stopped mid-motion {age or 0.0:.3f} s ago; holding the last '
                       f'command ({message})')
        elif age is None:
            message = f'at rest on initial_positions, waiting for commands ({message})'
        return diagnostic_array(self, level, 'drive', message, values)

    def _publish_diagnostics(self) -> None:
        self.diag_pub.publish(self._diagnostics())

    def destroy_node(self) -> None:
        """Stop the drive clock, publish the final counts, then destroy."""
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
