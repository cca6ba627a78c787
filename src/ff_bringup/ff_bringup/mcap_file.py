"""The MCAP file of a pipeline bag: written with CRCs, checked before it is read (no rclpy).

MCAP (https://mcap.dev/spec) protects a file with three CRC32s: each chunk's
(over its uncompressed records), the data section's (in the DataEnd record: every
byte from the file's start, magic included, to DataEnd) and the summary's (in the
Footer: from the summary's start through the Footer's ``summary_offset_start``). A
CRC of 0 means "not computed". rosbags 0.11's writer computes none of them;
Jazzy's rosbag2 (the C++ mcap writer's defaults) computes the chunk and summary
CRCs, not the data section's.

* :class:`BagWriter` -- rosbags' rosbag2 :class:`~rosbags.rosbag2.Writer`
  (metadata.yaml, connections, QoS, custom_data: unchanged) whose MCAP storage
  plugin is :class:`McapStorage`, ours: the same layout as rosbags' (schemas and
  channels inside the chunks and repeated in the summary, zstd chunks of at most
  1 MiB, message indexes, rosbag2's metadata record) with every CRC computed.
  Each chunk goes to the file in one write; a write that fails (ENOSPC) is cut
  back to the last whole chunk, so what is on disk is always a valid data
  section, and the bag can still be closed: with a ``reserve``, the storage
  keeps that much disk space in a file of the bag directory and frees it to
  write the summary and metadata.yaml.
* :func:`check_bag` -- every CRC of every ``.mcap`` of a bag, before anything
  reads it (``report``, ``replay``, ``identify``): a mismatch, a truncated file
  or garbage raises :class:`~ff_bringup.bag.BagError` naming the file, the byte
  and what failed.
* :func:`salvage` -- the schemas, channels and messages of a damaged file
  (``recover``): chunks whose CRC fails are skipped and counted, the scan stops
  at the first truncated or unreadable record.
* :func:`add_crcs` -- writes the CRCs a file lacks, in place and nothing else
  (the committed reference bags); ``python -m ff_bringup.mcap_file add-crcs
  BAG...`` and ``... check BAG...`` on the command line.
"""

# rosbags ships no type information, so its Writer is Any to mypy: subclassing it is the
# point of BagWriter.
# mypy: allow-subclassing-any

from __future__ import annotations

import argparse
import io
import os
import struct
import sys
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any, BinaryIO, ClassVar

from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

from .bag import BagError

__all__ = ['MAGIC', 'McapError', 'McapStorage', 'BagWriter', 'Checked', 'check_file',
           'check_bag', 'Salvage', 'salvage', 'add_crcs', 'mcap_files', 'main']

MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F

#: A chunk is closed once its records exceed this many bytes (as rosbags' writer does).
CHUNK_SIZE = 2**20
#: The bag directory's file that holds the close reserve (rosbag2 ignores other files).
RESERVE_NAME = '.close_reserve'
#: A record longer than this is garbage (a flipped length), not a record.
_MAX_RECORD = 2**32
_NO_TIME = 2**63 - 1
#: Room kept beyond the summary for rosbag2's metadata, in the file and in metadata.yaml.
_TAIL_MARGIN = 256 * 1024
_MSG_HEAD = struct.Struct('<BQHIQQ')        # opcode, length, channel, sequence, log, publish
_LIBRARY = f'ff_bringup mcap_file (rosbags-{version("rosbags")} layout, CRC32)'


class McapError(ValueError):
    """An MCAP file is damaged: ``kind`` is 'corrupt', 'truncated' or 'not mcap'."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


# --- serialization ---------------------------------------------------------------------

def _string(text: str | bytes) -> bytes:
    data = text.encode() if isinstance(text, str) else text
    return struct.pack('<I', len(data)) + data


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack('<BQ', opcode, len(body)) + body


def _pairs(fmt: str, items: Sequence[tuple[int, int]]) -> bytes:
    """An MCAP map or array of fixed-size pairs: its byte length, then the pairs."""
    packed = b''.join(struct.pack(fmt, a, b) for a, b in items)
    return struct.pack('<I', len(packed)) + packed


def _compress(compression: str, data: bytes) -> bytes:
    if compression == 'zstd':
        from backports import zstd   # what rosbags compresses with (Python 3.11)

        out: bytes = zstd.compress(data)
        return out
    return data


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == '':
        return data
    if compression == 'zstd':
        from backports import zstd

        out: bytes = zstd.decompress(data)
        return out
    if compression == 'lz4':
        import lz4.frame  # type: ignore[import-untyped]

        out = lz4.frame.decompress(data)
        return out
    raise McapError('corrupt', f'unknown chunk compression {compression!r}')


@dataclass
class _Chunk:
    """The open chunk: its records, time span and message index, per channel."""

    records: io.BytesIO = field(default_factory=io.BytesIO)
    start: int = _NO_TIME
    end: int = 0
    index: dict[int, list[tuple[int, int]]] = field(default_factory=dict)

    @property
    def messages(self) -> int:
        return sum(len(v) for v in self.index.values())


@dataclass
class _Committed:
    """What the file holds so far: size and data CRC, chunk indexes, message counts."""

    size: int = 0
    crc: int = 0
    chunk_indexes: list[bytes] = field(default_factory=list)
    counts: dict[int, int] = field(default_factory=dict)
    start: int = _NO_TIME
    end: int = 0

    def copy(self) -> _Committed:
        return _Committed(self.size, self.crc, list(self.chunk_indexes), dict(self.counts),
                          self.start, self.end)


# --- writing ---------------------------------------------------------------------------

class McapStorage:
    """rosbags' MCAP storage plugin, with CRCs and whole-chunk writes.

    Implements rosbags' ``StorageWriter`` protocol (``add_msgtype``,
    ``add_connection``, ``write``, ``close``, ``abort``), so :class:`BagWriter`
    plugs it in without touching rosbags. A chunk is written when its records pass
    :data:`CHUNK_SIZE` bytes and on :meth:`flush`, in one write of the chunk and
    its message indexes: a failed write (``OSError``, e.g. ENOSPC) is cut back to
    the end of the last chunk written, kept in memory, set as :attr:`failure` and
    retried on close. :meth:`write` never raises for the disk: the caller reads
    :attr:`failure`.

    Parameters
    ----------
    path : Path
        The bag directory (the file is ``<path>/<path.name>.mcap``, as rosbags names it).
    compression : CompressionMode
        ``STORAGE``: zstd chunks; anything else: uncompressed chunks.
    """

    def __init__(self, path: Path, compression: Any) -> None:
        self.path = path / f'{path.name}.mcap'
        self._compression = 'zstd' if compression == CompressionMode.STORAGE else ''
        self._file = open(self.path, 'xb', buffering=0)    # noqa: SIM115 (closed by close)
        self._done = _Committed()
        self._schemas: dict[str, tuple[int, bytes]] = {}
        self._channels: list[tuple[int, bytes]] = []
        self._chunk = _Chunk()
        self._unwritten: list[_Chunk] = []
        #: The first write that failed (the disk is full, or gone); None while all is well.
        self.failure: OSError | None = None
        #: Messages that never reached the file (their chunk could not be written), per
        #: connection id.
        self.dropped_by_connection: dict[int, int] = {}
        self._reserve: Path | None = None
        self._reserved = 0
        self._reserve_base = 0
        try:
            self._commit(MAGIC + _record(OP_HEADER, _string('ros2') + _string(_LIBRARY)))
        except OSError:
            self._file.close()
            raise

    # -- what the file holds ------------------------------------------------------------
    @property
    def counts(self) -> dict[int, int]:
        """Messages written to the file, per connection id."""
        return dict(self._done.counts)

    @property
    def dropped(self) -> int:
        """Messages that never reached the file (their chunk could not be written)."""
        return sum(self.dropped_by_connection.values())

    @property
    def time_span(self) -> tuple[int, int]:
        """(first, last) log time [ns] of the messages written to the file."""
        return self._done.start, self._done.end

    # -- rosbags' StorageWriter protocol ------------------------------------------------
    def add_msgtype(self, connection: Any) -> None:
        """A schema for ``connection.msgtype`` (ros2msg or ros2idl), in the open chunk."""
        sid = len(self._schemas) + 1
        fmt = 'ros2msg' if connection.msgdef.format == MessageDefinitionFormat.MSG else 'ros2idl'
        rec = _record(OP_SCHEMA, struct.pack('<H', sid) + _string(connection.msgtype)
                      + _string(fmt) + _string(connection.msgdef.data))
        self._schemas[connection.msgtype] = (sid, rec)
        self._chunk.records.write(rec)

    def add_connection(self, connection: Any, offered_qos_profiles: str) -> None:
        """A channel (topic, cdr, the offered QoS as rosbag2 stores them), in the open chunk."""
        metadata = _string('offered_qos_profiles') + _string(offered_qos_profiles)
        rec = _record(OP_CHANNEL, struct.pack('<HH', connection.id,
                                              self._schemas[connection.msgtype][0])
                      + _string(connection.topic)
                      + _string(connection.ext.serialization_format) + _string(metadata))
        self._channels.append((connection.id, rec))
        self._done.counts.setdefault(connection.id, 0)
        self._chunk.records.write(rec)

    def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
        """Add a message (log and publish time ``timestamp`` [ns]) to the open chunk."""
        chunk = self._chunk
        records = chunk.records
        chunk.index.setdefault(connection.id, []).append((timestamp, records.tell()))
        records.write(_MSG_HEAD.pack(OP_MESSAGE, 22 + len(data), connection.id, 0,
                                     timestamp, timestamp))
        records.write(data)
        chunk.start = min(chunk.start, timestamp)
        chunk.end = max(chunk.end, timestamp)
        if records.tell() > CHUNK_SIZE:
            self._close_chunk()

    def flush(self) -> None:
        """Write the open chunk if it holds a message (a killed writer loses no more)."""
        if self._chunk.index:
            self._close_chunk()

    def close(self, version: int, metadata: str) -> None:
        """Write what is pending, rosbag2's metadata record, DataEnd, the summary and
        the Footer; free the reserve. Raises ``OSError`` if the summary cannot be
        written (the file then ends with its last whole chunk: ``recover`` reads it)."""
        _ = version
        try:
            self.commit_pending()
            self._commit(self._tail(metadata))
        finally:
            self._file.close()
            self._release_reserve()

    def abort(self) -> None:
        """Close the file as it is (no summary) and free the reserve."""
        self._file.close()
        self._release_reserve()

    # -- the close reserve ----------------------------------------------------------------
    def reserve(self, nbytes: int) -> None:
        """Hold ``nbytes`` (and room for the summary as it grows) of the file system in
        :data:`RESERVE_NAME` beside the file, freed on close. Raises ``OSError`` when
        the space is not there."""
        self._reserve = self.path.with_name(RESERVE_NAME)
        self._reserve_base = int(nbytes)
        self._grow_reserve()

    def _grow_reserve(self) -> None:
        if self._reserve is None:
            return
        need = self._reserve_base + 4 * sum(len(c) for c in self._done.chunk_indexes)
        if need <= self._reserved:
            return
        need += 2**20 if self._reserved else 0     # grown in steps of 1 MiB, not per chunk
        fd = os.open(self._reserve, os.O_WRONLY | os.O_CREAT, 0o600)
        try:
            os.posix_fallocate(fd, 0, need)
        finally:
            os.close(fd)
        self._reserved = need

    def _release_reserve(self) -> None:
        if self._reserve is not None:
            self._reserve.unlink(missing_ok=True)
            self._reserve, self._reserved = None, 0

    # -- chunks -----------------------------------------------------------------------------
    def _commit(self, data: bytes) -> None:
        """Append ``data`` to the file, all of it or (cut back) none of it."""
        view = memoryview(data)
        try:
            while view:
                view = view[self._file.write(view) or 0:]
        except OSError:
            self._file.truncate(self._done.size)
            self._file.seek(self._done.size)
            raise
        self._done.crc = zlib.crc32(data, self._done.crc)
        self._done.size += len(data)

    def _close_chunk(self) -> None:
        chunk, self._chunk = self._chunk, _Chunk()
        if self.failure is not None:
            self._unwritten.append(chunk)
            return
        try:
            self._commit_chunk(chunk)
        except OSError as exc:
            self.failure = exc
            self._unwritten.append(chunk)
            return
        try:
            self._grow_reserve()
        except OSError as exc:    # the disk is (nearly) full: stop while the reserve holds
            self.failure = exc

    def _commit_chunk(self, chunk: _Chunk) -> None:
        """The chunk record (CRC of its records) and its message indexes, in one write."""
        raw = chunk.records.getvalue()
        data = _compress(self._compression, raw)
        rec = _record(OP_CHUNK, struct.pack('<QQQI', chunk.start, chunk.end, len(raw),
                                            zlib.crc32(raw))
                      + _string(self._compression) + struct.pack('<Q', len(data)) + data)
        start = self._done.size
        offsets, indexes = [], b''
        for cid, entries in chunk.index.items():
            offsets.append((cid, start + len(rec) + len(indexes)))
            indexes += _record(OP_MESSAGE_INDEX,
                               struct.pack('<H', cid) + _pairs('<QQ', entries))
        self._commit(rec + indexes)
        done = self._done
        done.chunk_indexes.append(
            struct.pack('<QQQQ', chunk.start, chunk.end, start, len(rec))
            + _pairs('<HQ', offsets) + struct.pack('<Q', len(indexes))
            + _string(self._compression) + struct.pack('<QQ', len(data), len(raw)))
        for cid, entries in chunk.index.items():
            done.counts[cid] = done.counts.get(cid, 0) + len(entries)
        if chunk.index:
            done.start, done.end = min(done.start, chunk.start), max(done.end, chunk.end)

    def commit_pending(self) -> None:
        """Write the open chunk and those a failed write left in memory, in order.

        After a failure the reserve is freed first. A chunk that still does not fit
        is dropped with every later one (counted in :attr:`dropped`), and so are the
        retried ones if the summary would then not fit: the summary comes first.
        """
        if self._chunk.records.tell():
            self._close_chunk()
        if self.failure is None:
            return
        self._release_reserve()            # the room for what follows
        if not self._unwritten:
            return
        before, retried = self._done.copy(), 0
        for chunk in self._unwritten:
            try:
                self._commit_chunk(chunk)
            except OSError:
                break
            retried += 1
        if retried and not self._fits(len(self._tail('')) + _TAIL_MARGIN):
            self._file.truncate(before.size)
            self._file.seek(before.size)
            self._done, retried = before, 0
        for chunk in self._unwritten[retried:]:
            for cid, entries in chunk.index.items():
                self.dropped_by_connection[cid] = \
                    self.dropped_by_connection.get(cid, 0) + len(entries)
        self._unwritten = []

    def _fits(self, nbytes: int) -> bool:
        """Whether the file system has ``nbytes`` free (True if it cannot tell)."""
        try:
            stat = os.statvfs(self.path.parent)
        except OSError:
            return True
        return stat.f_bavail * stat.f_frsize >= nbytes

    # -- the end of the file ------------------------------------------------------------
    def _tail(self, metadata: str) -> bytes:
        """rosbag2's metadata record, DataEnd, the summary, the Footer and the magic."""
        done = self._done
        meta = _record(OP_METADATA, _string('rosbag2') + _string(
            _string('serialized_metadata') + _string(metadata)))
        data_end = _record(OP_DATA_END, struct.pack('<I', zlib.crc32(meta, done.crc)))
        meta_start = done.size
        summary_start = meta_start + len(meta) + len(data_end)
        groups: list[tuple[int, bytes]] = [
            (OP_SCHEMA, b''.join(rec for _, rec in self._schemas.values())),
            (OP_CHANNEL, b''.join(rec for _, rec in self._channels)),
            (OP_CHUNK_INDEX, b''.join(_record(OP_CHUNK_INDEX, c) for c in done.chunk_indexes)),
            (OP_METADATA_INDEX, _record(OP_METADATA_INDEX, struct.pack(
                '<QQ', meta_start, len(meta)) + _string('rosbag2'))),
            (OP_STATISTICS, _record(OP_STATISTICS, self._statistics())),
        ]
        summary, offsets = b'', b''
        for opcode, group in groups:
            if group:
                offsets += _record(OP_SUMMARY_OFFSET, struct.pack(
                    '<BQQ', opcode, summary_start + len(summary), len(group)))
                summary += group
        offset_start = summary_start + len(summary)
        summary += offsets
        head = struct.pack('<BQQQ', OP_FOOTER, 20, summary_start, offset_start)
        footer = head + struct.pack('<I', zlib.crc32(head, zlib.crc32(summary)))
        return meta + data_end + summary + footer + MAGIC

    def _statistics(self) -> bytes:
        done = self._done
        counts = sorted(done.counts.items())
        return (struct.pack('<QHIIIIQQ', sum(done.counts.values()), len(self._schemas),
                            len(self._channels), 0, 1, len(done.chunk_indexes),
                            done.start, done.end)
                + _pairs('<HQ', counts))


class BagWriter(Writer):
    """rosbags' rosbag2 Writer (metadata v9, MCAP, zstd chunks) on :class:`McapStorage`.

    Parameters
    ----------
    path : str or Path
        The bag directory to create (must not exist).
    reserve : int
        Bytes of disk to hold for closing the bag (:meth:`McapStorage.reserve`);
        0: none.
    compress : bool
        zstd chunks (default) or uncompressed ones.
    """

    STORAGE_PLUGINS: ClassVar[dict[Any, Any]] = {**Writer.STORAGE_PLUGINS,
                                                  StoragePlugin.MCAP: McapStorage}
    # rosbags' attributes this class reads and corrects (rosbags is untyped here).
    storage: Any
    counts: dict[int, int]
    min_timestamp: int
    max_timestamp: int

    def __init__(self, path: str | Path, *, reserve: int = 0, compress: bool = True) -> None:
        super().__init__(path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._reserve_bytes = reserve

    def open(self) -> None:
        """Create the bag directory and the MCAP file; hold the reserve."""
        super().open()
        if self._reserve_bytes:
            try:
                self.storage.reserve(self._reserve_bytes)
            except OSError:
                self.abort()
                raise

    @property
    def failure(self) -> OSError | None:
        """The first write to the file that failed, or None."""
        return None if self.storage is None else self.storage.failure

    @property
    def dropped(self) -> int:
        """Messages written to the writer that are not in the file (after a failure)."""
        return 0 if self.storage is None else self.storage.dropped

    def flush(self) -> None:
        """Write the open chunk to the file (see :meth:`McapStorage.flush`)."""
        if self.storage is not None:
            self.storage.flush()

    def commit(self) -> dict[int, int]:
        """Write every pending chunk (after a failure: into the freed reserve); return
        the messages that did not fit, per connection id (empty when all did). Custom
        data set afterwards still goes into metadata.yaml."""
        if self.storage is None:
            return {}
        self.storage.commit_pending()
        return dict(self.storage.dropped_by_connection)

    def close(self) -> None:
        """Write what is pending, then close as rosbags does: metadata.yaml counts only
        the messages the file holds."""
        storage: McapStorage = self.storage
        storage.commit_pending()
        if storage.failure is not None:
            written = storage.counts
            self.counts = {cid: written.get(cid, 0) for cid in self.counts}
            self.min_timestamp, self.max_timestamp = storage.time_span
        super().close()


# --- reading ---------------------------------------------------------------------------

def _records(f: BinaryIO, size: int) -> Iterator[tuple[int, int, bytes]]:
    """(offset, opcode, body) of every record after the leading magic, through the
    Footer. Raises :class:`McapError` at a record that runs past the end of the file or
    whose opcode no MCAP writer uses."""
    pos = 8
    while True:
        head = f.read(9)
        if len(head) < 9:
            raise McapError('truncated', f'truncated at byte {pos}: no Footer (the writer '
                                         f'did not close the file)')
        opcode, length = struct.unpack('<BQ', head)
        if opcode == 0 or 0x11 <= opcode < 0x80 or length > _MAX_RECORD:
            raise McapError('corrupt', f'garbage at byte {pos}: opcode 0x{opcode:02x}, '
                                       f'length {length}')
        body = f.read(length)
        if len(body) < length:
            raise McapError('truncated', f'truncated at byte {pos}: a record of {length} '
                                         f'bytes with {len(body)} left in the file')
        yield pos, opcode, body
        if opcode == OP_FOOTER:
            return
        pos += 9 + length


def _chunk(body: bytes, pos: int) -> tuple[bytes, int]:
    """A chunk's uncompressed records, its stored CRC; raises if they do not match."""
    try:
        _, _, size, crc, clen = struct.unpack_from('<QQQII', body)
        compression = body[32:32 + clen].decode()
        (rlen,) = struct.unpack_from('<Q', body, 32 + clen)
        stored = body[40 + clen:40 + clen + rlen]
        raw = _decompress(compression, stored, size)
    except McapError:
        raise
    except Exception as exc:  # struct, unicode, zstd, lz4: the chunk is garbage
        raise McapError('corrupt', f'chunk at byte {pos} does not decompress '
                                   f'({type(exc).__name__}: {exc})') from exc
    if len(raw) != size:
        raise McapError('corrupt', f'chunk at byte {pos}: {len(raw)} bytes uncompressed, '
                                   f'the chunk says {size}')
    if crc and zlib.crc32(raw) != crc:
        raise McapError('corrupt', f'chunk at byte {pos}: CRC mismatch (stored 0x{crc:08x}, '
                                   f'computed 0x{zlib.crc32(raw):08x} over its records)')
    return raw, crc


@dataclass(frozen=True)
class Checked:
    """What :func:`check_file` verified: chunks, and how many CRCs were there to check."""

    chunks: int
    chunk_crcs: int
    data_crc: bool
    summary_crc: bool


def _summary_crc(f: BinaryIO, body: bytes, pos: int) -> int:
    """Check the Footer's summary CRC; return it (0: not computed)."""
    summary_start, offset_start, crc = struct.unpack('<QQI', body)
    if crc:
        start = summary_start or pos
        f.seek(start)
        data = f.read(pos + 9 + 16 - start)
        if zlib.crc32(data) != crc:
            raise McapError('corrupt', f'summary CRC mismatch (stored 0x{crc:08x}, computed '
                                       f'0x{zlib.crc32(data):08x} over bytes {start} to '
                                       f'{pos + 25})')
    f.seek(pos + 9 + len(body))
    if f.read(8) != MAGIC:
        raise McapError('truncated', f'no closing magic after the Footer at byte {pos}')
    return int(crc)


def check_file(path: str | Path) -> Checked:
    """Verify every CRC of an MCAP file (those stored as 0 are not computed, and pass).

    Raises
    ------
    McapError
        Not an MCAP file, truncated (no Footer), garbage, or a CRC mismatch: the
        message names the byte and what failed.
    OSError
        The file cannot be read.
    """
    chunks = chunk_crcs = 0
    data_crc = False
    with open(path, 'rb') as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(0)
        head = f.read(8)
        if head != MAGIC:
            raise McapError('not mcap', 'not an MCAP file (it does not start with the '
                                        'MCAP magic)')
        crc, in_data = zlib.crc32(head), True
        for pos, opcode, body in _records(f, size):
            if opcode == OP_DATA_END:
                (stored,) = struct.unpack_from('<I', body)
                if stored and stored != crc:
                    raise McapError('corrupt', f'data section CRC mismatch (stored '
                                               f'0x{stored:08x}, computed 0x{crc:08x} over '
                                               f'bytes 0 to {pos})')
                data_crc, in_data = bool(stored), False
            elif in_data:
                crc = zlib.crc32(body, zlib.crc32(struct.pack('<BQ', opcode, len(body)), crc))
            if opcode == OP_CHUNK:
                chunks += 1
                chunk_crcs += bool(_chunk(body, pos)[1])
            elif opcode == OP_FOOTER:
                return Checked(chunks, chunk_crcs, data_crc, bool(_summary_crc(f, body, pos)))
    raise AssertionError('unreachable: _records ends at the Footer or raises')


def mcap_files(path: str | Path) -> list[Path]:
    """The ``.mcap`` files of a bag directory, or ``[path]`` for a file; [] otherwise."""
    path = Path(path)
    if path.is_dir():
        return sorted(path.glob('*.mcap'))
    return [path] if path.is_file() and path.suffix == '.mcap' else []


def check_bag(path: str | Path) -> None:
    """Verify every CRC of a bag's MCAP files before it is read.

    A path that does not exist, or a bag of other storage (``.db3``), passes: the
    reader names what is wrong with it.

    Raises
    ------
    BagError
        One line: ``bag <file> is corrupt: chunk at byte N: CRC mismatch (...)``,
        ``... is truncated at byte N ...`` or ``... is not an MCAP file ...``.
    """
    for file in mcap_files(path):
        try:
            check_file(file)
        except McapError as exc:
            if exc.kind == 'truncated':
                raise BagError(f'bag {file} is {exc} (a recorder that was killed? '
                               f'`ros2 run ff_bringup recover` salvages it)') from None
            what = 'is corrupt' if exc.kind == 'corrupt' else 'is'
            raise BagError(f'bag {file} {what}: {exc}') from None
        except OSError as exc:
            raise BagError(f'cannot read bag {file}: {exc.strerror or exc}') from None


@dataclass
class Salvage:
    """The readable records of a damaged MCAP file (:func:`salvage`)."""

    schemas: dict[int, Any] = field(default_factory=dict)
    channels: dict[int, Any] = field(default_factory=dict)
    messages: list[Any] = field(default_factory=list)
    corrupt_chunks: int = 0
    stopped_at: str = 'end of file'


def _inner(records: bytes, found: Salvage) -> None:
    """Schemas, channels and messages of a chunk's records (or raise McapError)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Message, Schema

    got: Salvage = Salvage()
    pos = 0
    while pos < len(records):
        if pos + 9 > len(records):
            raise McapError('corrupt', 'a record cut short inside a chunk')
        opcode, length = struct.unpack_from('<BQ', records, pos)
        body = records[pos + 9:pos + 9 + length]
        if len(body) < length:
            raise McapError('corrupt', 'a record cut short inside a chunk')
        _one(opcode, body, got, ReadDataStream, (Schema, Channel, Message))
        pos += 9 + length
    found.schemas |= got.schemas
    found.channels |= got.channels
    found.messages += got.messages


def _one(opcode: int, body: bytes, found: Salvage, stream: Any, kinds: tuple[Any, ...]) -> None:
    schema, channel, message = kinds
    try:
        if opcode == OP_SCHEMA:
            rec = schema.read(stream(io.BytesIO(body)))
            found.schemas.setdefault(rec.id, rec)
        elif opcode == OP_CHANNEL:
            rec = channel.read(stream(io.BytesIO(body)))
            found.channels.setdefault(rec.id, rec)
        elif opcode == OP_MESSAGE:
            found.messages.append(message.read(stream(io.BytesIO(body)), len(body)))
    except Exception as exc:  # mcap's readers raise struct, unicode and EOF errors
        raise McapError('corrupt', f'unreadable record 0x{opcode:02x} '
                                   f'({type(exc).__name__})') from exc


def salvage(path: str | Path) -> Salvage:
    """Every schema, channel and message an MCAP file still holds.

    Reads record by record from the start: a chunk that does not decompress or whose
    CRC fails is skipped and counted; the scan stops at the first truncated or
    garbage record (``stopped_at`` says where and why). Schemas and channels come
    from the chunks and from the summary, if the file has one.

    Raises
    ------
    McapError
        Not an MCAP file.
    OSError
        The file cannot be read.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Message, Schema

    found = Salvage()
    with open(path, 'rb') as f:
        size = os.fstat(f.fileno()).st_size
        if f.read(8) != MAGIC:
            raise McapError('not mcap', 'not an MCAP file (it does not start with the '
                                        'MCAP magic)')
        try:
            for pos, opcode, body in _records(f, size):
                if opcode == OP_CHUNK:
                    try:
                        _inner(_chunk(body, pos)[0], found)
                    except McapError:
                        found.corrupt_chunks += 1
                elif opcode in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                    _one(opcode, body, found, ReadDataStream, (Schema, Channel, Message))
        except McapError as exc:
            found.stopped_at = str(exc)
    return found


# --- writing CRCs into an existing file ------------------------------------------------

def add_crcs(path: str | Path) -> int:
    """Write the CRCs an MCAP file stores as 0, in place; change nothing else.

    Returns
    -------
    int
        How many CRCs were written (0: the file had them all).

    Raises
    ------
    McapError
        The file is damaged, or a CRC it stores is wrong (nothing is written then).
    """
    path = Path(path)
    data = bytearray(path.read_bytes())
    f = io.BytesIO(bytes(data))
    if f.read(8) != MAGIC:
        raise McapError('not mcap', 'not an MCAP file (it does not start with the MCAP magic)')
    patches, data_end = 0, -1
    for pos, opcode, body in _records(f, len(data)):
        if opcode == OP_CHUNK:
            raw, crc = _chunk(body, pos)
            if not crc:
                data[pos + 9 + 24:pos + 9 + 28] = struct.pack('<I', zlib.crc32(raw))
                patches += 1
        elif opcode == OP_DATA_END:
            data_end = pos
        elif opcode == OP_FOOTER:
            patches += _patch_tail(data, data_end, pos)
    if patches:
        tmp = path.with_name(path.name + '.crc-tmp')
        tmp.write_bytes(bytes(data))
        try:
            check_file(tmp)
        except McapError:
            tmp.unlink()
            raise
        os.chmod(tmp, path.stat().st_mode & 0o7777)
        tmp.replace(path)
    return patches


def _patch_tail(data: bytearray, data_end: int, footer: int) -> int:
    """The DataEnd and Footer CRCs of ``data`` where they are 0; how many were written."""
    patches = 0
    if data_end >= 0:
        patches += _patch_crc(data, data_end + 9, zlib.crc32(data[:data_end]), 'data section')
    start = struct.unpack_from('<Q', data, footer + 9)[0]
    patches += _patch_crc(data, footer + 25, zlib.crc32(data[start or footer:footer + 25]),
                          'summary')
    return patches


def _patch_crc(data: bytearray, at: int, crc: int, what: str) -> int:
    """Write ``crc`` at byte ``at`` if the stored one is 0 (1: written); refuse a mismatch."""
    (stored,) = struct.unpack_from('<I', data, at)
    if stored and stored != crc:
        raise McapError('corrupt', f'{what} CRC mismatch (stored 0x{stored:08x}, '
                                   f'computed 0x{crc:08x})')
    if stored:
        return 0
    data[at:at + 4] = struct.pack('<I', crc)
    return 1


# --- the command line ------------------------------------------------------------------

def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ff_bringup.mcap_file {check,add-crcs} BAG...``: 0 if all is well, 1 if not."""
    parser = argparse.ArgumentParser(
        prog='python -m ff_bringup.mcap_file',
        description='Check the CRCs of bags (MCAP), or write those they lack (stored as 0) '
                    'in place, changing nothing else.')
    parser.add_argument('action', choices=('check', 'add-crcs'))
    parser.add_argument('bags', nargs='+', metavar='BAG', help='bag directory or .mcap file')
    args = parser.parse_args(argv)
    status = 0
    for bag in args.bags:
        files = mcap_files(bag)
        if not files:
            print(f'error: no .mcap file in {bag}', file=sys.stderr)
            status = 1
        for file in files:
            try:
                if args.action == 'add-crcs':
                    print(f'{file}: wrote {add_crcs(file)} CRCs')
                got = check_file(file)
            except (McapError, OSError) as exc:
                print(f'error: {file}: {exc}', file=sys.stderr)
                status = 1
                continue
            print(f'{file}: ok, {got.chunks} chunks ({got.chunk_crcs} with a CRC), data '
                  f'section CRC {"checked" if got.data_crc else "not stored"}, summary CRC '
                  f'{"checked" if got.summary_crc else "not stored"}')
    return status


if __name__ == '__main__':
    sys.exit(main())
