"""Replay a rosbag2 bag with its recorded timing and QoS (``ros2 run ff_bringup replay BAG``).

* Reads any rosbag2 bag the ``rosbags`` Reader opens: our recorder's, and
  those of Jazzy's own ``ros2 bag record`` (MCAP, metadata version 9; also
  sqlite3 ``.db3`` and a bare ``.mcap`` file).
* Republishes the recorded CDR bytes unchanged (no deserialize/serialize
  round trip), one publisher per topic, typed with the recorded message type.
* Each publisher offers the topic's *recorded* QoS (the first of the offered
  profiles in metadata.yaml): reliability, durability, history and depth, so
  ``taught_data`` is transient_local again and a compensator started after
  the replay still gets it. rmw reports no history/depth for remote
  publishers, so a recorded "unknown" history becomes keep-last with depth 1
  for transient_local topics (latched: the last message, as the planner
  offers) and 1000 otherwise (no loss in a burst after a stall).
* Timing: message ``i`` of the selection is due at
  ``t_start + (ts_i - ts_first) / rate`` on ``time.monotonic_ns``, from a
  thread of its own sleeping to absolute deadlines (rclpy timers bunch at
  500 Hz, DESIGN.md 3). A late message is published at once, in order;
  none is dropped. ``ts`` is the bag's receive timestamp.
* Without ``--loop`` the node waits until its reliable messages are
  acknowledged (at most ``--grace`` seconds), logs a one-line summary and
  exits with code 0. A bag that cannot be read exits with code 1 and one
  ``error:`` line on stderr; invalid options exit with code 2.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosReliability
from rosbags.rosbag2 import Reader

from ff_common.deadline import sleep_until
from ff_common.ros import spin_node

from .bag import BagError
from .record import _msg_class

__all__ = ['ReplayOptions', 'BagTopic', 'BagSelection', 'ReplayStats', 'ReplayNode',
           'qos_profile_from_bag', 'schedule_ns', 'parse_remap', 'split_ros_args', 'load_selection',
           'main', 'FALLBACK_DEPTH']

#: Depth of a keep-last publisher whose recorded history is unknown (volatile topics).
FALLBACK_DEPTH = 1000

_INFINITE_S = 0x7FFF_FFFF_FFFF_FFFF // 1_000_000_000


# -- pure helpers ---------------------------------------------------------------------
def _one_line(text: str) -> str:
    return ' '.join(str(text).split())


def _topic(name: str) -> str:
    return name if name.startswith('/') else '/' + name


def parse_remap(rule: str) -> tuple[str, str]:
    """Split a ``FROM:=TO`` rule into absolute topic names.

    Raises
    ------
    ValueError
        The rule has no ``:=`` or an empty side.

    Examples
    --------
    >>> parse_remap('modified_taught_data:=/cell/commands')
    ('/modified_taught_data', '/cell/commands')
    """
    src, sep, dst = rule.partition(':=')
    if not sep or not src.strip() or not dst.strip():
        msg = f'expected FROM:=TO, got {rule!r}'
        raise ValueError(msg)
    return _topic(src.strip()), _topic(dst.strip())


def _duration(t: Any) -> Duration | None:
    """rclpy Duration of a rosbags QosTime; None for unset (0) or infinite."""
    sec, nsec = int(t.sec), int(t.nsec)
    if (sec == 0 and nsec == 0) or sec >= _INFINITE_S:
        return None
    return Duration(seconds=sec, nanoseconds=nsec)


def qos_profile_from_bag(qos: Qos | None) -> QoSProfile:
    """The rclpy QoSProfile a replay publisher offers for a recorded profile.

    Parameters
    ----------
    qos : rosbags.interfaces.Qos or None
        The first of a connection's ``offered_qos_profiles``; None when the
        bag recorded none.

    Returns
    -------
    QoSProfile
        Reliability, durability, history and depth as recorded (deadline
        and lifespan too when finite). An unknown or system-default history
        or a depth of 0 (rmw does not report them for remote publishers)
        becomes keep-last with depth 1 when transient_local, else
        :data:`FALLBACK_DEPTH`. An unknown reliability or durability becomes
        reliable / volatile. No recorded profile: reliable, volatile,
        keep-last :data:`FALLBACK_DEPTH`.
    """
    if qos is None:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=FALLBACK_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    reliability = (ReliabilityPolicy.RELIABLE if qos.reliability == QosReliability.UNKNOWN
                   else ReliabilityPolicy(qos.reliability.value))
    durability = (DurabilityPolicy.VOLATILE if qos.durability == QosDurability.UNKNOWN
                  else DurabilityPolicy(qos.durability.value))
    latched = durability == DurabilityPolicy.TRANSIENT_LOCAL
    if qos.history == QosHistory.KEEP_ALL:
        history, depth = HistoryPolicy.KEEP_ALL, max(int(qos.depth), 1)
    elif qos.history == QosHistory.KEEP_LAST and int(qos.depth) > 0:
        history, depth = HistoryPolicy.KEEP_LAST, int(qos.depth)
    else:
        history, depth = HistoryPolicy.KEEP_LAST, 1 if latched else FALLBACK_DEPTH
    profile = QoSProfile(history=history, depth=depth, reliability=reliability,
                         durability=durability)
    deadline, lifespan = _duration(qos.deadline), _duration(qos.lifespan)
    if deadline is not None:
        profile.deadline = deadline
    if lifespan is not None:
        profile.lifespan = lifespan
    return profile


def schedule_ns(stamps_ns: Sequence[int] | np.ndarray, rate: float = 1.0) -> np.ndarray:
    """Due offsets of the messages from the first one, in nanoseconds of wall time.

    Parameters
    ----------
    stamps_ns : sequence of int
        Recorded timestamps in ns, in replay order (non-decreasing).
    rate : float
        Replay speed factor (> 0): 2 plays twice as fast.

    Returns
    -------
    ndarray of int64
        ``round((ts_i - ts_0) / rate)``; empty for no stamps.

    Examples
    --------
    >>> schedule_ns([10, 12, 20], rate=2.0).tolist()
    [0, 1, 5]
    """
    if not (math.isfinite(rate) and rate > 0):
        msg = f'rate must be a finite number > 0, got {rate!r}'
        raise ValueError(msg)
    ts = np.asarray(stamps_ns, dtype=np.int64)
    if ts.size == 0:
        return ts
    return np.round((ts - ts[0]) / rate).astype(np.int64)


@dataclass(frozen=True)
class ReplayOptions:
    """What to replay and how (the command-line options, validated).

    Attributes
    ----------
    rate : float
        Speed factor, > 0 (default 1.0).
    start_offset : float
        Skip the first ``start_offset`` seconds of the bag (>= 0).
    topics : tuple of str
        Topics to replay; empty = every topic of the bag.
    remap : tuple of (str, str)
        ``(bag topic, published topic)`` pairs, applied before ROS remapping.
    loop : bool
        Repeat the selection until shut down.
    delay : float
        Wait this many seconds before the first message, so subscribers
        match (>= 0, after ``wait_for_subscribers``).
    wait_for_subscribers : int
        Before starting, wait until every replayed topic has this many
        matched subscriptions (0 = do not wait).
    grace : float
        After the last message, wait at most this many seconds for reliable
        subscribers to acknowledge, then exit.
    """

    rate: float = 1.0
    start_offset: float = 0.0
    topics: tuple[str, ...] = ()
    remap: tuple[tuple[str, str], ...] = ()
    loop: bool = False
    delay: float = 0.5
    wait_for_subscribers: int = 0
    grace: float = 0.5

    def __post_init__(self) -> None:
        checks = (('--rate', self.rate, math.isfinite(self.rate) and self.rate > 0,
                   'a finite number > 0'),
                  ('--start-offset', self.start_offset,
                   math.isfinite(self.start_offset) and self.start_offset >= 0,
                   'a finite number >= 0 s'),
                  ('--delay', self.delay, math.isfinite(self.delay) and self.delay >= 0,
                   'a finite number >= 0 s'),
                  ('--grace', self.grace, math.isfinite(self.grace) and self.grace >= 0,
                   'a finite number >= 0 s'),
                  ('--wait-for-subscribers', self.wait_for_subscribers,
                   self.wait_for_subscribers >= 0, 'an integer >= 0'))
        for name, value, ok, what in checks:
            if not ok:
                msg = f'{name} must be {what}, got {value!r}'
                raise ValueError(msg)


@dataclass(frozen=True)
class BagTopic:
    """One replayed topic: where it is published, as what, with which QoS."""

    bag_topic: str
    topic: str
    msgtype: str
    qos: QoSProfile


@dataclass
class BagSelection:
    """The messages to replay, in bag order, kept in memory.

    Attributes
    ----------
    path : Path
    topics : list of BagTopic
    index : ndarray of int
        Per message, its index into ``topics``.
    stamps : ndarray of int64
        Per message, the recorded timestamp in ns.
    data : list of bytes
        Per message, the recorded CDR bytes.
    """

    path: Path
    topics: list[BagTopic]
    index: np.ndarray
    stamps: np.ndarray
    data: list[bytes]

    @property
    def duration(self) -> float:
        """Recorded time from the first to the last message, in seconds."""
        return float(self.stamps[-1] - self.stamps[0]) * 1e-9 if len(self.data) else 0.0


def load_selection(path: str | Path, options: ReplayOptions = ReplayOptions()) -> BagSelection:
    """Read the messages ``options`` selects from a bag.

    Raises
    ------
    BagError
        The bag is missing, truncated or corrupt, or holds no message to replay.
    ValueError
        ``options`` names a topic (``--topics``, ``--remap``) the bag does not
        have; the message names the option.
    """
    path = Path(path)
    if not path.exists():
        msg = f'bag {path} does not exist'
        raise BagError(msg)
    if path.is_dir() and not (path / 'metadata.yaml').is_file():
        msg = f'bag {path} has no metadata.yaml (not a rosbag2 bag directory)'
        raise BagError(msg)
    try:
        with Reader(path) as reader:
            conns = list(reader.connections)
            available = sorted({c.topic for c in conns})
            wanted = [_topic(t) for t in options.topics] or available
            for option, names in (('--topics', wanted), ('--remap', [s for s, _ in options.remap])):
                missing = [t for t in names if t not in available]
                if missing:
                    msg = (f'{option}: {", ".join(missing)} not in bag {path} '
                           f'(topics: {", ".join(available)})')
                    raise ValueError(msg)
            remap = dict(options.remap)
            topics: list[BagTopic] = []
            slot: dict[int, int] = {}
            for name in dict.fromkeys(wanted):
                group = [c for c in conns if c.topic == name]
                types = {c.msgtype for c in group}
                if len(types) > 1:
                    msg = f'bag {path}: topic {name} has several types ({", ".join(sorted(types))})'
                    raise BagError(msg)
                profiles = getattr(group[0].ext, 'offered_qos_profiles', None) or [None]
                for c in group:
                    slot[c.id] = len(topics)
                topics.append(BagTopic(name, remap.get(name, name), group[0].msgtype,
                                       qos_profile_from_bag(profiles[0])))
            start = reader.start_time + round(options.start_offset * 1e9)
            index, stamps, data = [], [], []
            selected = [c for c in conns if c.id in slot]
            for conn, ts, raw in reader.messages(connections=selected, start=start):
                index.append(slot[conn.id])
                stamps.append(ts)
                data.append(bytes(raw))
    except (BagError, ValueError):
        raise
    except Exception as exc:  # rosbags raises several types for missing/truncated/corrupt bags
        msg = (f'cannot read bag {path} (truncated or corrupt?): '
               f'{type(exc).__name__}: {_one_line(str(exc))}')
        raise BagError(msg) from exc
    if not data:
        msg = (f'bag {path}: no message to replay on {", ".join(t.bag_topic for t in topics)}'
               f' after {options.start_offset:g} s')
        raise BagError(msg)
    order = np.argsort(np.asarray(stamps, dtype=np.int64), kind='stable')
    return BagSelection(path, topics, np.asarray(index, dtype=np.int64)[order],
                        np.asarray(stamps, dtype=np.int64)[order], [data[i] for i in order])


@dataclass
class ReplayStats:
    """What one replay did.

    Attributes
    ----------
    counts : dict
        Messages published per published topic name.
    passes : int
        Complete passes over the selection.
    worst_lateness : float
        Largest publish time minus due time, in seconds.
    late : int
        Messages published more than 1 ms after their due time.
    duration : float
        Wall time from the first to the last publish, in seconds.
    """

    counts: dict[str, int] = field(default_factory=dict)
    passes: int = 0
    worst_lateness: float = 0.0
    late: int = 0
    duration: float = 0.0

    def summary(self) -> str:
        """One line: messages per topic, duration, worst lateness."""
        total = sum(self.counts.values())
        per_topic = ', '.join(f'{t} {n}' for t, n in self.counts.items())
        return (f'replayed {total} messages in {self.duration:.3f} s'
                f' ({self.passes} pass{"es" if self.passes != 1 else ""}): {per_topic};'
                f' worst lateness {self.worst_lateness * 1e3:.1f} ms, {self.late} late > 1 ms')


# -- the node -------------------------------------------------------------------------
class ReplayNode(Node):
    """Publish a :class:`BagSelection` with its recorded timing, from a thread of its own.

    Parameters
    ----------
    selection : BagSelection
        The messages to replay (see :func:`load_selection`).
    options : ReplayOptions
        Rate, loop, delay, subscriber wait and grace.
    exit_when_done : bool
        Shut the node's context down after the last message (what ``main``
        does, so ``ros2 run`` exits); False in tests that share a context.
    node_name : str
        Default ``'replay'``.
    **kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``context``).

    Attributes
    ----------
    finished : threading.Event
        Set once the replay has ended (completed, or stopped).
    stats : ReplayStats
    """

    def __init__(self, selection: BagSelection, options: ReplayOptions = ReplayOptions(), *,
                 exit_when_done: bool = False, node_name: str = 'replay', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.selection = selection
        self.options = options
        self._exit_when_done = exit_when_done
        # Recorded QoS per topic (see qos_profile_from_bag); raw bytes are published as is.
        self._pubs = [self.create_publisher(_msg_class(t.msgtype), t.topic, t.qos)
                      for t in selection.topics]
        self.stats = ReplayStats(counts={p.topic_name: 0 for p in self._pubs})
        self.finished = threading.Event()
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._offsets = schedule_ns(selection.stamps, options.rate)
        self._thread = threading.Thread(target=self._run, name='ff_replay', daemon=True)
        for t, pub in zip(selection.topics, self._pubs):
            self.get_logger().info(
                f'{t.bag_topic} -> {pub.topic_name} [{t.msgtype}] {t.qos.reliability.name.lower()}'
                f' {t.qos.durability.name.lower()} depth {t.qos.depth}')
        self.get_logger().info(
            f'replaying {len(selection.data)} messages ({selection.duration:.3f} s recorded)'
            f' from {selection.path} at rate {options.rate:g}'
            + (', looping' if options.loop else ''))
        self._thread.start()

    def stop(self) -> None:
        """End the replay after the message in progress."""
        self._stop.set()

    def _wait_for_subscribers(self) -> bool:
        want = self.options.wait_for_subscribers
        if want <= 0:
            return True
        self.get_logger().info(f'waiting for {want} subscriber(s) on every topic')
        while not self._stop.is_set():
            if all(p.get_subscription_count() >= want for p in self._pubs):
                return True
            self._stop.wait(0.02)
        return False

    def _run(self) -> None:
        stats, sel = self.stats, self.selection
        names = [p.topic_name for p in self._pubs]
        try:
            if not self._wait_for_subscribers():
                return
            start = time.monotonic_ns() + round(self.options.delay * 1e9)
            first: int | None = None
            last = start
            while not self._stop.is_set():
                for k, offset in enumerate(self._offsets):
                    due = start + int(offset)
                    if not sleep_until(due, self._stop):
                        break
                    now = time.monotonic_ns()
                    self._pubs[sel.index[k]].publish(sel.data[k])
                    lateness = max(now - due, 0) * 1e-9
                    stats.worst_lateness = max(stats.worst_lateness, lateness)
                    stats.late += lateness > 1e-3
                    stats.counts[names[sel.index[k]]] += 1
                    first = now if first is None else first
                    last = now
                else:
                    stats.passes += 1
                stats.duration = (last - first) * 1e-9 if first is not None else 0.0
                if not self.options.loop:
                    break
                # The next pass starts where this one ended (a stall shifts it, never bunches it).
                start = time.monotonic_ns()
            if not self._stop.is_set():
                self._drain()
        except BaseException as exc:  # reported by main / the test, never lost
            self.error = exc
        finally:
            if self.context.ok():
                self.get_logger().info(self.stats.summary())
            else:  # Ctrl-C: rclpy has shut the context down, /rosout is gone
                print(f'[replay] interrupted: {self.stats.summary()}', file=sys.stderr)
            self.finished.set()
            if self._exit_when_done:
                self.context.try_shutdown()

    def _drain(self) -> None:
        """Wait (at most ``grace`` s in all) for reliable subscribers to acknowledge."""
        end = time.monotonic() + self.options.grace
        for pub, t in zip(self._pubs, self.selection.topics):
            remaining = end - time.monotonic()
            if remaining <= 0:
                break
            if t.qos.reliability == ReliabilityPolicy.RELIABLE:
                pub.wait_for_all_acked(Duration(nanoseconds=round(remaining * 1e9)))
        # Let the last samples reach readers that acknowledge lazily.
        sleep_until(time.monotonic_ns() + round(max(end - time.monotonic(), 0) * 1e9), self._stop)

    def destroy_node(self) -> None:
        """Stop the replay thread, then destroy the node."""
        self.stop()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(2.0)
        super().destroy_node()


# -- command line ---------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='ros2 run ff_bringup replay',
        description='Republish a rosbag2 bag with its recorded timing and QoS. '
                    'ROS arguments (--ros-args -r FROM:=TO ...) are honoured too.')
    p.add_argument('bag', metavar='BAG', help='bag directory (metadata.yaml + .mcap/.db3) '
                   'or a single .mcap/.db3 file')
    p.add_argument('--rate', type=float, default=1.0, metavar='R',
                   help='speed factor, > 0 (default 1.0; 2 = twice as fast)')
    p.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                   help='skip the first S seconds of the bag (default 0)')
    p.add_argument('--topics', nargs='+', default=[], metavar='T',
                   help='topics to replay (default: every topic of the bag)')
    p.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                   help='publish bag topic FROM as TO (repeatable)')
    p.add_argument('--loop', action='store_true', help='repeat until Ctrl-C')
    p.add_argument('--delay', type=float, default=0.5, metavar='D',
                   help='wait D seconds before the first message so subscribers match '
                        '(default 0.5)')
    p.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                   help='first wait until every replayed topic has N subscribers (default 0)')
    p.add_argument('--grace', type=float, default=0.5, metavar='G',
                   help='after the last message, wait at most G seconds for reliable '
                        'subscribers to acknowledge (default 0.5)')
    return p


def _options(parser: argparse.ArgumentParser, argv: Sequence[str]) -> tuple[str, ReplayOptions]:
    ns = parser.parse_args(argv)
    remap = []
    for rule in ns.remap:
        try:
            remap.append(parse_remap(rule))
        except ValueError as exc:
            parser.error(f'--remap: {exc}')
    try:
        opts = ReplayOptions(rate=ns.rate, start_offset=ns.start_offset,
                             topics=tuple(_topic(t) for t in ns.topics), remap=tuple(remap),
                             loop=ns.loop, delay=ns.delay,
                             wait_for_subscribers=ns.wait_for_subscribers, grace=ns.grace)
    except ValueError as exc:
        parser.error(str(exc))
    return ns.bag, opts


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split a command line into (our arguments, ROS arguments).

    ROS arguments are the ``--ros-args ... [--]`` sections. Not
    ``rclpy.utilities.remove_ros_args``: rcl also takes any bare
    ``FROM:=TO`` outside those sections for a (deprecated) remap rule, so it
    would swallow the value of ``--remap FROM:=TO`` and apply it to every topic
    of the node besides.

    Examples
    --------
    >>> split_ros_args(['b', '--remap', 'a:=c', '--ros-args', '-r', 'x:=y', '--', '--loop'])
    (['b', '--remap', 'a:=c', '--loop'], ['--ros-args', '-r', 'x:=y', '--'])
    """
    own: list[str] = []
    ros: list[str] = []
    in_ros = False
    for arg in argv:
        if arg == '--ros-args':
            in_ros = True
            ros.append(arg)
        elif in_ros and arg == '--':
            in_ros = False
            ros.append(arg)
        else:
            (ros if in_ros else own).append(arg)
    return own, ros


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run ff_bringup replay BAG [options] [--ros-args ...]``.

    Parameters
    ----------
    args : sequence of str, optional
        Command line without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 after a complete replay (or Ctrl-C), 1 for a bag that cannot be
        read, 2 for invalid options (argparse exits with 2 itself).
    """
    own, ros = split_ros_args(list(sys.argv[1:] if args is None else args))
    parser = _parser()
    bag, opts = _options(parser, own)
    try:
        selection = load_selection(bag, opts)
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    except ValueError as exc:
        parser.error(str(exc))
    for t in selection.topics:
        try:
            _msg_class(t.msgtype)
        except (ImportError, AttributeError, ValueError) as exc:
            print(f'error: bag {bag}: {t.bag_topic} has type {t.msgtype}, which is not installed'
                  f' ({type(exc).__name__}: {_one_line(str(exc))})', file=sys.stderr)
            return 1
    nodes: list[ReplayNode] = []

    def factory() -> ReplayNode:
        nodes.append(ReplayNode(selection, opts, exit_when_done=True))
        return nodes[-1]

    spin_node(factory, args=ros)
    if nodes and nodes[0].error is not None:
        print(f'error: replay failed: {type(nodes[0].error).__name__}: {nodes[0].error}',
              file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
