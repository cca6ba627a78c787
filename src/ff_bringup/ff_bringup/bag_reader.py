"""What a replay publishes: a bag's messages, topics, recorded QoS and timing (no rclpy).

The pure half of ``ros2 run ff_bringup replay``: :func:`load_selection`
reads the messages that :class:`ReplayOptions` select from any rosbag2 bag
the ``rosbags`` Reader opens (ours, and those of Jazzy's own ``ros2 bag
record``: MCAP, metadata version 9; also sqlite3 ``.db3`` and a bare
``.mcap`` file) into a :class:`BagSelection` held in memory, and
:func:`schedule_ns` turns its timestamps into due offsets. The node that
publishes them is :class:`ff_bringup.replay_node.ReplayNode`; the command
line is :mod:`ff_bringup.replay`.

Timestamps are the bag's receive timestamps in ns; the recorded CDR bytes are
kept unchanged (no deserialize/serialize round trip). The bag's MCAP CRCs are
checked before anything is read, so a corrupt bag publishes nothing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader

from .bag import BagError
from .mcap_file import check_bag

__all__ = ['ReplayOptions', 'BagTopic', 'BagSelection', 'load_selection', 'schedule_ns',
           'parse_remap', 'absolute_topic']


def _one_line(text: str) -> str:
    return ' '.join(str(text).split())


def absolute_topic(name: str) -> str:
    """``name`` with a leading ``/`` (topics in a bag are absolute).

    Examples
    --------
    >>> absolute_topic('taught_data')
    '/taught_data'
    """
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
    return absolute_topic(src.strip()), absolute_topic(dst.strip())


def schedule_ns(stamps_ns: Sequence[int] | NDArray[np.int64],
                rate: float = 1.0) -> NDArray[np.int64]:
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

    Raises
    ------
    ValueError
        ``rate`` is not a finite number > 0 (the message names it and its value).

    Examples
    --------
    >>> schedule_ns([10, 12, 20], rate=2.0).tolist()
    [0, 1, 5]
    """
    if not (math.isfinite(rate) and rate > 0):
        msg = f'rate must be a finite number > 0, got {rate!r}'
        raise ValueError(msg)
    ts: NDArray[np.int64] = np.asarray(stamps_ns, dtype=np.int64)
    if ts.size == 0:
        return ts
    offsets: NDArray[np.int64] = np.round((ts - ts[0]) / rate).astype(np.int64)
    return offsets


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

    Raises
    ------
    ValueError
        On construction, for a value out of range; the message names the
        command-line option and the value (``--rate must be ..., got -2.0``).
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
    """One replayed topic: where it is published, as what, with which recorded QoS.

    Attributes
    ----------
    bag_topic : str
        The topic's name in the bag.
    topic : str
        The name it is published under (after ``--remap``).
    msgtype : str
        ``package/msg/Name``.
    recorded_qos : rosbags.interfaces.Qos or None
        The first of the topic's ``offered_qos_profiles`` in the bag; None
        when the bag recorded none
        (:func:`ff_bringup.replay_node.qos_profile_from_bag` turns it into
        the publisher's profile).
    """

    bag_topic: str
    topic: str
    msgtype: str
    recorded_qos: Qos | None


@dataclass
class BagSelection:
    """The messages to replay, in bag order, kept in memory.

    Attributes
    ----------
    path : Path
    topics : list of BagTopic
    index : ndarray of int64
        Per message, its index into ``topics``.
    stamps : ndarray of int64
        Per message, the recorded timestamp in ns.
    data : list of bytes
        Per message, the recorded CDR bytes.
    """

    path: Path
    topics: list[BagTopic]
    index: NDArray[np.int64]
    stamps: NDArray[np.int64]
    data: list[bytes]

    @property
    def duration(self) -> float:
        """Recorded time from the first to the last message, in seconds."""
        return float(self.stamps[-1] - self.stamps[0]) * 1e-9 if len(self.data) else 0.0


def _check_bag_path(path: Path) -> None:
    if not path.exists():
        msg = f'bag {path} does not exist'
        raise BagError(msg)
    if path.is_dir() and not (path / 'metadata.yaml').is_file():
        msg = f'bag {path} has no metadata.yaml (not a rosbag2 bag directory)'
        raise BagError(msg)


def _topics(path: Path, conns: list[Any], options: ReplayOptions
            ) -> tuple[list[BagTopic], dict[int, int]]:
    """The replayed topics and, per selected connection id, its index into them."""
    available = sorted({c.topic for c in conns})
    wanted = [absolute_topic(t) for t in options.topics] or available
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
        topics.append(BagTopic(name, remap.get(name, name), group[0].msgtype, profiles[0]))
    return topics, slot


def load_selection(path: str | Path, options: ReplayOptions | None = None) -> BagSelection:
    """Read the messages ``options`` selects from a bag.

    Parameters
    ----------
    path : str or Path
        Bag directory (``metadata.yaml`` + ``.mcap``/``.db3``) or a single
        ``.mcap``/``.db3`` file.
    options : ReplayOptions, optional
        Topics, remapping and start offset; default every topic from the start.

    Returns
    -------
    BagSelection
        Sorted by recorded timestamp (stable: bag order among equal stamps).

    Raises
    ------
    BagError
        The bag is missing, truncated or corrupt (a CRC of its MCAP file fails:
        :func:`ff_bringup.mcap_file.check_bag`), or holds no message to replay.
    ValueError
        ``options`` names a topic (``--topics``, ``--remap``) the bag does not
        have; the message names the option.
    """
    path = Path(path)
    options = ReplayOptions() if options is None else options
    _check_bag_path(path)
    check_bag(path)
    index: list[int] = []
    stamps: list[int] = []
    data: list[bytes] = []
    try:
        with Reader(path) as reader:
            conns = list(reader.connections)
            topics, slot = _topics(path, conns, options)
            start = reader.start_time + round(options.start_offset * 1e9)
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
