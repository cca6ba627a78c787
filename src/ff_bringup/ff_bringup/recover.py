"""Recover the messages of a bag whose recorder died (``ros2 run ff_bringup recover BAG``).

A recorder killed with SIGKILL leaves an ``.mcap`` without summary and
footer, and no ``metadata.yaml``: rosbag2 and rosbags cannot open it. The
recorder writes its open chunk every ``flush_period`` seconds (default 1 s),
so every message written before the last flush sits in a complete,
zstd-compressed chunk on disk. This tool reads the file record by record
(:func:`ff_bringup.mcap_file.salvage`): a chunk whose CRC fails, or that does not
decompress, is skipped and counted; the scan stops at the first truncated or
unreadable record. The messages it got go into a new, complete bag
(:class:`ff_bringup.mcap_file.BagWriter`: metadata v9, MCAP, zstd chunks, every
CRC), with each channel's recorded QoS and its type's Jazzy definition.

What is lost: the messages after the last flush (at most ``flush_period``
seconds of recording), those of corrupt chunks, and the run's ``custom_data``
(it is written when the bag closes; a ``metadata.yaml`` beside the file gives
it back). The selection summary is also on the recorded ``/diagnostics``.

Every failure (a missing input, a file that is not MCAP, an output that exists
or cannot be written) is one ``error:`` line and exit code 1.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2.writer import WriterError

from .bag import TYPESTORE, BagError
from .cli import command_line, strip_ros_args
from .mcap_file import BagWriter, McapError, Salvage, salvage

__all__ = ['RecoveryResult', 'recover', 'main']


@dataclass(frozen=True)
class RecoveryResult:
    """What :func:`recover` salvaged.

    Attributes
    ----------
    output : Path
        The new bag.
    messages : int
        Messages written into it.
    per_topic : dict
        Messages per topic.
    stopped_at : str
        Where and why the scan ended ('end of file' for an intact file).
    corrupt_chunks : int
        Chunks skipped because their CRC failed or they did not decompress.
    skipped : tuple of str
        Topics left out, with the reason (a type without a Jazzy definition).
    """

    output: Path
    messages: int
    per_topic: dict[str, int]
    stopped_at: str
    corrupt_chunks: int = 0
    skipped: tuple[str, ...] = ()


def _qos_list(text: str) -> list[Qos]:
    """Parse rosbag2's offered_qos_profiles YAML (v9 names) into rosbags Qos ([] if it
    cannot be read: the topic is still recovered, without its QoS)."""
    def when(d: dict[str, Any]) -> QosTime:
        return QosTime(sec=int(d.get('sec', 0)), nsec=int(d.get('nsec', 0)))

    out = []
    try:
        for q in yaml.safe_load(text) or []:
            out.append(Qos(
                history=QosHistory[str(q['history']).upper()], depth=int(q['depth']),
                reliability=QosReliability[str(q['reliability']).upper()],
                durability=QosDurability[str(q['durability']).upper()],
                deadline=when(q['deadline']), lifespan=when(q['lifespan']),
                liveliness=QosLiveliness[str(q['liveliness']).upper()],
                liveliness_lease_duration=when(q['liveliness_lease_duration']),
                avoid_ros_namespace_conventions=bool(q['avoid_ros_namespace_conventions'])))
    except (yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError):
        return []
    return out


def _mcap_file(bag: Path) -> Path:
    if not bag.exists():
        raise BagError(f'bag {bag} does not exist')
    if bag.is_file():
        return bag
    files = sorted(bag.glob('*.mcap'))
    if not files:
        raise BagError(f'no .mcap file in {bag}')
    return files[0]


def _custom_data(source: Path) -> dict[str, str]:
    """custom_data of a metadata.yaml beside the file ({} if none can be read)."""
    try:
        info = yaml.safe_load(source.with_name('metadata.yaml').read_text(encoding='utf-8'))
        custom = info['rosbag2_bagfile_information'].get('custom_data') or {}
        return {str(k): str(v) for k, v in custom.items()}
    except Exception:  # no metadata.yaml, or one that is damaged too: nothing to keep
        return {}


def _write(found: Salvage, source: Path, output: Path
           ) -> tuple[dict[str, int], tuple[str, ...]]:
    """The salvaged messages into a new bag; (messages per topic, topics skipped)."""
    per_topic: dict[str, int] = {}
    skipped: list[str] = []
    with BagWriter(output) as writer:
        conns = {}
        for cid, ch in found.channels.items():
            schema = found.schemas.get(ch.schema_id)
            msgtype = schema.name if schema is not None else ''
            try:
                conns[cid] = writer.add_connection(
                    ch.topic, msgtype, typestore=TYPESTORE,
                    offered_qos_profiles=_qos_list(ch.metadata.get('offered_qos_profiles', '')))
            except (KeyError, ValueError, WriterError) as exc:
                skipped.append(f'{ch.topic} ({msgtype or "no schema"}: {exc})')
                continue
            per_topic[ch.topic] = 0
        for msg in sorted(found.messages, key=lambda m: (m.log_time, m.sequence)):
            if msg.channel_id in conns:
                writer.write(conns[msg.channel_id], msg.log_time, msg.data)
                per_topic[found.channels[msg.channel_id].topic] += 1
        for key, value in _custom_data(source).items():
            writer.set_custom_data(key, value)
        writer.set_custom_data('ff_pipeline.recovered_from', str(source))
    return per_topic, tuple(skipped)


def recover(bag: str | Path, output: str | Path) -> RecoveryResult:
    """Copy every intact message of ``bag`` into a new bag at ``output``.

    Parameters
    ----------
    bag : path
        The damaged bag directory (or its ``.mcap`` file).
    output : path
        Bag directory to create (must not exist).

    Raises
    ------
    BagError
        A missing input, no MCAP file, not an MCAP file at all, nothing recoverable,
        an output that exists or cannot be written (the message names the path).
    """
    source, output = _mcap_file(Path(bag)), Path(output)
    if output.exists():
        raise BagError(f'output {output} already exists (recover writes a new bag)')
    try:
        found = salvage(source)
    except McapError as exc:
        raise BagError(f'{source} is {exc}') from None
    except OSError as exc:
        raise BagError(f'cannot read {source}: {exc.strerror or exc}') from None
    if not found.channels:
        raise BagError(f'nothing recoverable in {source}: {found.stopped_at}')
    try:
        per_topic, skipped = _write(found, source, output)
    except (OSError, WriterError) as exc:
        if output.is_dir():
            shutil.rmtree(output, ignore_errors=True)
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise BagError(f'cannot write {output}: {reason}') from None
    return RecoveryResult(output, sum(per_topic.values()), per_topic, found.stopped_at,
                          found.corrupt_chunks, skipped)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run ff_bringup recover``; 0 on success, 1 on any error."""
    parser = argparse.ArgumentParser(
        prog='ros2 run ff_bringup recover',
        description='Salvage the complete chunks of a bag whose recorder was killed '
                    '(or whose file is damaged) into a new bag.')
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
    except Exception as exc:  # never a traceback: one line naming the bag
        print(f'error: cannot recover {args.bag}: {type(exc).__name__}: {exc}',
              file=sys.stderr)
        return 1
    print(f'recovered {result.messages} messages into {result.output} '
          f'(stopped at: {result.stopped_at})')
    if result.corrupt_chunks:
        plural = 's' if result.corrupt_chunks > 1 else ''
        print(f'skipped {result.corrupt_chunks} corrupt chunk{plural} (CRC mismatch or not '
              f'decompressible): their messages are lost')
    for topic in result.skipped:
        print(f'skipped topic {topic}')
    for topic, count in sorted(result.per_topic.items()):
        print(f'  {topic}: {count}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
