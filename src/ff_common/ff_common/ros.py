"""ROS wiring shared by the pipeline's nodes: parameters from a config dataclass,
stamps, diagnostics, and main().

The only module of ``ff_common`` that imports rclpy. One helper for every node
of the pipeline: each parameter's default and type come from the dataclass
field, its description and read-only flag from a spec dict, so the declaration
block, the dataclass and the README table cannot drift apart.

Floating-point parameters accept integers too (``-p kv:=150`` is what people
type); they are converted to float when read. A list given for a float
parameter (``-p kv:=[150.0,120.0,150.0]``, a per-joint value) is read as a
tuple of floats. A value of the wrong kind
(e.g. a string for a gain) is left to the config's validator, whose message
names the field and the value.
"""

from __future__ import annotations

import array
import collections
import dataclasses
import signal
import threading
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

__all__ = ['declare_config', 'read_config_values', 'changed_values', 'spin_node',
           'stamp_from_ns', 'ns_from_stamp', 'diagnostic_array', 'ExecutorCalls']

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


def _ros_value(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def declare_config(node: Node, defaults: Any, spec: Mapping[str, tuple[str, bool]]) -> None:
    """Declare one parameter per ``spec`` entry, defaulting to ``defaults``' field.

    Parameters
    ----------
    node : rclpy.node.Node
    defaults : dataclass instance
        Supplies each parameter's default value and type.
    spec : mapping
        ``name -> (description, read_only)``.
    """
    for name, (description, read_only) in spec.items():
        value = getattr(defaults, name)
        # Dynamically typed, so "kv:=150" (an integer), a string list for an empty
        # default (which rclpy would type as a byte array) and a wrong-kind value all
        # reach the config's validator, which names field and value.
        ptype = _TYPES[type(value)] if not isinstance(value, tuple) else (
            ParameterType.PARAMETER_DOUBLE_ARRAY if _is_float_tuple(value)
            else ParameterType.PARAMETER_STRING_ARRAY)
        descriptor = ParameterDescriptor(type=ptype, description=description,
                                         read_only=read_only, dynamic_typing=True)
        node.declare_parameter(name, _ros_value(value), descriptor)


def _is_float_tuple(value: tuple[Any, ...]) -> bool:
    """A tuple default of floats is a double array; any other (strings, empty) a string array."""
    return bool(value) and all(isinstance(v, float) for v in value)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _coerce(default: Any, value: Any) -> Any:
    if isinstance(default, tuple):
        items = tuple(value or ())
        if _is_float_tuple(default):   # "path_tolerance:=[1]" is what people type
            return tuple(float(v) if _is_int(v) else v for v in items)
        return items
    if isinstance(default, float) and _is_int(value):
        return float(value)
    if isinstance(default, float) and isinstance(value, (list, tuple, array.array)):
        # "kv:=[150.0, 120.0, 150.0]" (or "[150, 120, 150]"): one value per joint
        return tuple(float(v) if _is_int(v) else v for v in value)
    return value


def read_config_values(node: Node, defaults: Any, names: Iterable[str]) -> dict[str, Any]:
    """Current values of the named parameters, coerced to the dataclass field types."""
    return {n: _coerce(getattr(defaults, n), node.get_parameter(n).value) for n in names}


def changed_values(params: Iterable[Any], defaults: Any,
                   names: Iterable[str]) -> dict[str, Any]:
    """``{name: value}`` of the parameters in ``params`` that belong to ``names``."""
    known = set(names)
    return {p.name: _coerce(getattr(defaults, p.name), p.value)
            for p in params if p.name in known}


def config_fields(cls: type) -> tuple[str, ...]:
    """Field names of a config dataclass."""
    return tuple(f.name for f in dataclasses.fields(cls))


def stamp_from_ns(ns: int) -> Time:
    """builtin_interfaces/Time from integer nanoseconds (exact, no float rounding)."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def ns_from_stamp(stamp: Any) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def diagnostic_array(node: Node, level: bytes, topic: str, message: str,
                     rows: Iterable[tuple[str, str]]) -> DiagnosticArray:
    """One DiagnosticStatus named ``'<fully qualified node name>: <topic>'`` (e.g.
    ``'/cell1/ff_compensator: stream'``) with ``rows`` as key/value pairs,
    stamped now, ready for /diagnostics."""
    fqn = node.get_fully_qualified_name()     # pairs in namespaces stay apart
    status = DiagnosticStatus(level=level, name=f'{fqn}: {topic}', message=message,
                              hardware_id=fqn,
                              values=[KeyValue(key=k, value=v) for k, v in rows])
    arr = DiagnosticArray(status=[status])
    arr.header.stamp = node.get_clock().now().to_msg()
    return arr


def spin_node(factory: Callable[[], Node], *, args: list[str] | None = None,
              config_errors: tuple[type[BaseException], ...] = (ValueError,)) -> None:
    """The body of every node's ``main(args=None)`` (Jazzy shutdown conventions).

    Creates the node and spins it until SIGINT, SIGTERM or an external
    shutdown, then destroys it and calls ``rclpy.try_shutdown()``. Invalid
    start-up parameters (``config_errors``, or a wrong parameter type) are
    logged as one FATAL line naming the parameter and the value, and exit with
    code 2 instead of a traceback.

    Notes
    -----
    rclpy's own signal handler shuts the context down at once on Ctrl-C, so a
    node could no longer publish. Here SIGINT and SIGTERM only end the spin
    loop (within 0.1 s): ``destroy_node`` then runs with the context alive, so
    a node that commands a joint ends its stream with a controlled stop
    before it goes away, and nothing prints a traceback.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    executor = SingleThreadedExecutor()
    try:
        node = factory()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (*config_errors, InvalidParameterTypeException) as exc:
        rclpy.logging.get_logger('main').fatal(f'invalid parameters: {exc}')
        raise SystemExit(2) from None
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=0.5)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class ExecutorCalls:
    """Run callables on a node's executor from any thread.

    A thread (a deadline streamer, a worker) that must touch executor-owned
    state (set an rclpy Future an ``async`` callback awaits, create a timer)
    posts a callable; a guard condition wakes the executor, which runs the
    queued callables in order. (Setting an rclpy Future from another thread
    does not wake the executor: the awaiting task would not resume.)

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose executor runs the calls.
    """

    def __init__(self, node: Node) -> None:
        self._queue: collections.deque[Callable[[], None]] = collections.deque()
        self._guard = node.create_guard_condition(self._drain)

    def post(self, call: Callable[[], None]) -> None:
        """Queue ``call`` for the executor's thread and wake it (thread-safe)."""
        self._queue.append(call)
        self._guard.trigger()

    def _drain(self) -> None:
        while self._queue:
            self._queue.popleft()()
