"""Recover the messages of a bag whose recorder died (``ros2 run ff_bringup recover BAG``).

A recorder killed with SIGKILL leaves an ``.mcap`` without summary and
footer, and no ``metadata.yaml``: rosbag2 and rosbags cannot open it. The
recorder closes and flushes its open chunk every ``flush_period`` seconds
(default 1 s), so every message written before the last flush sits in a
complete, zstd-compressed chunk on disk. This tool reads the file record by
record with the ``mcap`` package's stream reader, stops at the first
truncated or corrupt record, and writes the messages it got into a new,
complete bag (metadata v9, MCAP, zstd chunks), with each channel's recorded
QoS and its type's Jazzy definition.

What is lost: the messages after the last flush (at most ``flush_period``
seconds of recording), and the run's ``custom_data`` (it is written when the
bag closes). The selection summary is also on the recorded ``/diagnostics``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

from .bag import TYPESTORE, BagError
from .cli import command_line, strip_ros_args

__all__ = ['RecoveryResult', 'recover', 'main']


@dataclass(frozen=True)
class RecoveryResult:
    """What :func:`recover` salvaged."""

    output: Path
    messages: int
    per_topic: dict[str, int]
    stopped_at: str


def _qos_list(text: str) -> list[Qos]:
    """Parse rosbag2's offered_qos_profiles YAML (v9 names) into rosbags Qos."""
    def when(d: dict[str, Any]) -> QosTime:
        return QosTime(sec=int(d.get('sec', 0)), nsec=int(d.get('nsec', 0)))

    out = []
    for q in yaml.safe_load(text) or []:
        out.append(Qos(
            history=QosHistory[str(q['history']).upper()], depth=int(q['depth']),
            reliability=QosReliability[str(q['reliability']).upper()],
            durability=QosDurability[str(q['durability']).upper()],
            deadline=when(q['deadline']), lifespan=when(q['lifespan']),
            liveliness=QosLiveliness[str(q['liveliness']).upper()],
            liveliness_lease_duration=when(q['liveliness_lease_duration']),
            avoid_ros_namespace_conventions=bool(q['avoid_ros_namespace_conventions'])))
    return out


def _mcap_file(bag: Path) -> Path:
    if bag.is_file():
        return bag
    files = sorted(bag.glob('*.mcap'))
    if not files:
        raise BagError(f'no .mcap file in {bag}')
    return files[0]


def recover(bag: str | Path, output: str | Path) -> RecoveryResult:
    """Copy every complete message of ``bag`` into a new bag at ``output``.

    Parameters
    ----------
    bag : path
        The damaged bag directory (or its ``.mcap`` file).
    output : path
        Bag directory to create (must not exist).

    Raises
    ------
    BagError
        No MCAP file, not an MCAP file at all, or nothing recoverable.
    """
    source, output = _mcap_file(Path(bag)), Path(output)
    if output.exists():
        raise BagError(f'output already exists: {output}')
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    stopped_at = 'end of file'
    with source.open('rb') as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(record)
        except Exception as exc:  # McapError, EOFError, zstd errors, ...
            # Any failure inside the stream means "the rest is damaged": keep what we have.
            stopped_at = f'{type(exc).__name__}: {exc}'
    if not channels:
        raise BagError(f'nothing recoverable in {source}: {stopped_at}')
    writer = Writer(output, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    per_topic: dict[str, int] = {}
    with writer:
        conns = {}
        for cid, ch in channels.items():
            msgtype = schemas[ch.schema_id].name if ch.schema_id in schemas else ''
            qos = _qos_list(ch.metadata.get('offered_qos_profiles', '')) \
                if ch.metadata.get('offered_qos_profiles') else []
            conns[cid] = writer.add_connection(ch.topic, msgtype, typestore=TYPESTORE,
                                               offered_qos_profiles=qos)
            per_topic[ch.topic] = 0
        for msg in sorted(messages, key=lambda m: (m.log_time, m.sequence)):
            if msg.channel_id in conns:
                writer.write(conns[msg.channel_id], msg.log_time, msg.data)
                per_topic[channels[msg.channel_id].topic] += 1
        writer.set_custom_data('ff_pipeline.recovered_from', str(source))
    return RecoveryResult(output, sum(per_topic.values()), per_topic, stopped_at)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run ff_bringup recover``."""
    parser = argparse.ArgumentParser(
        prog='ros2 run ff_bringup recover',
        description='Salvage the complete chunks of a bag whose recorder was killed '
                    'into a new bag.')
    parser.add_argument('bag', help='damaged bag directory (or its .mcap file)')
    parser.add_argument('output', nargs='?', default=None,
                        help='new bag directory (default: <bag>_recovered)')
    args = parser.parse_args(strip_ros_args(command_line(argv)))
    output = args.output or f'{str(args.bag).rstrip("/")}_recovered'
    try:
        result = recover(args.bag, output)
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(f'recovered {result.messages} messages into {result.output} '
          f'(stopped at: {result.stopped_at})')
    for topic, count in sorted(result.per_topic.items()):
        print(f'  {topic}: {count}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
