"""ROS-free numpy decoder (and encoder) of serialized ``trajectory_msgs/msg/JointTrajectory``.

The bytes are what :func:`rclpy.serialization.serialize_message` returns and
what a ``raw=True`` subscription delivers: plain CDR (XCDR1, as Fast DDS
serializes ROS 2 messages). rclpy's own deserializer holds the GIL for
seconds on a 10^6-point trajectory and builds one Python object per point;
this module decodes the same bytes into (N, J) arrays with numpy strided
views over the buffer, so a node can decode in a worker thread.

* :func:`peek_point_count` -- joint_names and the number of points, from the
  header only, so a node can reject an oversized trajectory before decoding;
* :func:`decode_joint_trajectory` -- the whole message as a
  :class:`DecodedTrajectory`;
* :func:`encode_joint_trajectory` -- the inverse: arrays to the CDR_LE bytes
  a publisher sends as they are (``Publisher.publish(bytes)``), written with
  the same strided views; :func:`encode_path` does the same for the
  ``nav_msgs/msg/Path`` of a sampled Cartesian reference.

Layout (XCDR1): a 4-byte encapsulation header (``00 01`` CDR_LE or ``00 00``
CDR_BE, then 2 option bytes), after which every primitive is aligned to its
size relative to the byte that follows the header; a string is a uint32
length that counts its NUL terminator, then its bytes and the NUL; a sequence
is a uint32 count, then its elements (an empty sequence of doubles has no
padding after its count). A message::

    header: stamp (int32 sec, uint32 nanosec), frame_id (string)
    joint_names: sequence<string>
    points: sequence<JointTrajectoryPoint>
        positions, velocities, accelerations, effort: sequence<double>
        time_from_start: (int32 sec, uint32 nanosec)

Bytes after the last point are ignored (rclpy's serialized buffers may carry
some). Every defect raises: :class:`CdrError` when the bytes are not such a
message (truncated, unknown encapsulation, a count larger than the bytes left,
a string that is not UTF-8), :class:`CdrLayoutError` when they are but the
per-point lengths do not make (N, J) arrays. A decoder never returns a
partially or wrongly decoded array.
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numpy.typing import NDArray

__all__ = ['CdrError', 'CdrLayoutError', 'DecodedTrajectory', 'peek_point_count',
           'decode_joint_trajectory', 'encode_joint_trajectory', 'encode_path', 'POINT_FIELDS',
           'peek_stamp']

#: The double sequences of a JointTrajectoryPoint, in serialization order.
POINT_FIELDS = ('positions', 'velocities', 'accelerations', 'effort')

#: Encapsulation identifiers (RTPS 9.4.2.12, always big endian) this module decodes.
_BYTE_ORDERS = {0x0000: '>', 0x0001: '<'}

#: Names of the identifiers it does not, for the error message.
_OTHER_ENCAPSULATIONS = {0x0002: 'PL_CDR_BE', 0x0003: 'PL_CDR_LE', 0x0006: 'CDR2_BE',
                         0x0007: 'CDR2_LE', 0x0008: 'PL_CDR2_BE', 0x0009: 'PL_CDR2_LE',
                         0x000a: 'D_CDR2_BE', 0x000b: 'D_CDR2_LE', 0x0010: 'XML'}

_HEADER_SIZE = 4          # bytes of the encapsulation header; alignment origin
_MIN_POINT_SIZE = 24      # 4 empty sequences (4 x uint32) + time_from_start (8)
_NS_PER_S = 1_000_000_000
_BLOCK_BYTES = 1 << 20    # bytes of points the fast path copies field by field at a time


class CdrError(ValueError):
    """The bytes are not a CDR-serialized JointTrajectory this module can decode."""


class CdrLayoutError(ValueError):
    """A well-formed JointTrajectory whose per-point lengths do not make (N, J) arrays.

    Attributes
    ----------
    field : str
        ``'positions'``, ``'velocities'``, ``'accelerations'`` or ``'effort'``.
    index : int
        The first point i whose length is wrong.
    length : int
        ``len(points[i].<field>)``.
    n_joints : int
        ``len(joint_names)``.
    """

    def __init__(self, field: str, index: int, length: int, n_joints: int) -> None:
        optional = '' if field == 'positions' else ' (or empty in every point)'
        super().__init__(f'points[{index}].{field} has {length} values, joint_names has '
                         f'{n_joints}{optional}')
        self.field = field
        self.index = index
        self.length = length
        self.n_joints = n_joints


@dataclass(frozen=True)
class DecodedTrajectory:
    """A decoded JointTrajectory: N points of J joints.

    Attributes
    ----------
    stamp_ns : int
        header.stamp in ns since the epoch of its clock (sec * 10^9 + nanosec).
    frame_id : str
        header.frame_id.
    joint_names : tuple of str
        The J joint names, the column order of the arrays.
    positions : ndarray of float64, shape (N, J)
        points[i].positions in rad (m for a prismatic joint).
    velocities : ndarray of float64, shape (N, J) or (N, 0)
        points[i].velocities in rad/s; (N, 0) if every point has none.
    accelerations : ndarray of float64, shape (N, J) or (N, 0)
        points[i].accelerations in rad/s^2; (N, 0) if every point has none.
    effort : ndarray of float64, shape (N, J) or (N, 0)
        points[i].effort in N m (N); (N, 0) if every point has none.
    times_ns : ndarray of int64, shape (N,)
        points[i].time_from_start in ns (sec * 10^9 + nanosec; sec may be negative).
    """

    stamp_ns: int
    frame_id: str
    joint_names: tuple[str, ...]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    accelerations: NDArray[np.float64]
    effort: NDArray[np.float64]
    times_ns: NDArray[np.int64]

    @property
    def n_points(self) -> int:
        """Number of points N."""
        return int(self.times_ns.shape[0])


class _Reader:
    """Sequential reader of a CDR buffer with bounds checks."""

    __slots__ = ('buf', 'order', 'pos', 'size')

    def __init__(self, buf: memoryview, order: str, pos: int = _HEADER_SIZE) -> None:
        self.buf = buf
        self.order = order
        self.pos = pos
        self.size = len(buf)

    def need(self, nbytes: int, what: str) -> None:
        """Raise CdrError unless ``nbytes`` bytes are left at the current position."""
        if self.pos + nbytes > self.size:
            msg = (f'truncated message: {what} needs {nbytes} bytes at offset {self.pos}, '
                   f'the message has {self.size}')
            raise CdrError(msg)

    def align(self, size: int) -> None:
        """Skip the padding before a primitive of ``size`` bytes."""
        self.pos += -(self.pos - _HEADER_SIZE) % size

    def uint32(self, what: str) -> int:
        """Read an aligned uint32."""
        self.align(4)
        self.need(4, what)
        (value,) = struct.unpack_from(self.order + 'I', self.buf, self.pos)
        self.pos += 4
        return int(value)

    def count(self, what: str, min_element_size: int) -> int:
        """Read a sequence count, checking the bytes left can hold that many elements."""
        n = self.uint32(f'{what} count')
        if n * min_element_size > self.size - self.pos:
            msg = (f'{what} count {n} needs at least {n * min_element_size} bytes, '
                   f'{self.size - self.pos} left')
            raise CdrError(msg)
        return n

    def time_ns(self, what: str) -> int:
        """Read a builtin_interfaces Time/Duration (int32 sec, uint32 nanosec) as ns."""
        self.align(4)
        self.need(8, what)
        sec, nanosec = struct.unpack_from(self.order + 'iI', self.buf, self.pos)
        self.pos += 8
        return int(sec) * _NS_PER_S + int(nanosec)

    def string(self, what: str) -> str:
        """Read a string (uint32 length with the NUL, bytes, NUL)."""
        n = self.uint32(f'{what} length')
        self.need(n, what)
        raw = bytes(self.buf[self.pos:self.pos + n])
        self.pos += n
        if raw.endswith(b'\0'):
            raw = raw[:-1]
        try:
            return raw.decode('utf-8')
        except UnicodeDecodeError as exc:
            raise CdrError(f'{what} is not UTF-8: {raw[:40]!r}') from exc

    def doubles(self, what: str) -> tuple[int, bytes]:
        """Read a sequence<double>: its count and its raw bytes (in the message's order)."""
        n = self.count(what, 8)
        if n == 0:
            return 0, b''
        self.align(8)
        self.need(8 * n, what)
        raw = bytes(self.buf[self.pos:self.pos + 8 * n])
        self.pos += 8 * n
        return n, raw

    def skip_doubles(self, what: str) -> int:
        """Skip a sequence<double>; return its count."""
        n = self.count(what, 8)
        if n:
            self.align(8)
            self.need(8 * n, what)
            self.pos += 8 * n
        return n


@dataclass(frozen=True)
class _Header:
    """Everything before the first point."""

    order: str
    stamp_ns: int
    frame_id: str
    joint_names: tuple[str, ...]
    n_points: int
    points_offset: int


def _as_buffer(data: bytes | bytearray | memoryview) -> memoryview:
    try:
        buf = memoryview(data)
        if buf.ndim != 1 or buf.itemsize != 1:
            buf = buf.cast('B')
    except (TypeError, ValueError) as exc:
        raise CdrError(f'cannot read {type(data).__name__} as contiguous bytes: {exc}') from exc
    return buf


def _read_header(buf: memoryview) -> _Header:
    if len(buf) < _HEADER_SIZE:
        raise CdrError(f'truncated message: {len(buf)} bytes, shorter than the '
                       f'{_HEADER_SIZE}-byte encapsulation header')
    kind = (buf[0] << 8) | buf[1]
    if kind not in _BYTE_ORDERS:
        name = _OTHER_ENCAPSULATIONS.get(kind, 'unknown')
        raise CdrError(f'encapsulation 0x{kind:04x} ({name}) is not supported: only CDR_LE '
                       f'(0x0001) and CDR_BE (0x0000), plain XCDR1')
    r = _Reader(buf, _BYTE_ORDERS[kind])
    stamp_ns = r.time_ns('header.stamp')
    frame_id = r.string('header.frame_id')
    n_names = r.count('joint_names', 4)
    names = tuple(r.string(f'joint_names[{i}]') for i in range(n_names))
    n_points = r.count('points', _MIN_POINT_SIZE)
    return _Header(r.order, stamp_ns, frame_id, names, n_points, r.pos)


def peek_point_count(data: bytes | memoryview) -> tuple[list[str], int]:
    """Joint names and number of points of a serialized JointTrajectory, from its header.

    Reads only the header (O(len(joint_names))), so a node can reject a
    trajectory above its limit before decoding any point.

    Parameters
    ----------
    data : bytes or memoryview
        The CDR-serialized message.

    Returns
    -------
    joint_names : list of str
        The J joint names.
    n_points : int
        The number of points N (checked against the bytes left: at least
        24 bytes per point).

    Raises
    ------
    CdrError
        Unsupported encapsulation or the header is truncated.
    """
    header = _read_header(_as_buffer(data))
    return list(header.joint_names), header.n_points


def peek_stamp(data: bytes | memoryview) -> int:
    """header.stamp [ns] of a serialized JointTrajectory, read from its header only.

    Raises
    ------
    CdrError
        Unsupported encapsulation or the header is truncated.
    """
    return _read_header(_as_buffer(data)).stamp_ns


@dataclass(frozen=True)
class _PointLayout:
    """Byte offsets inside a point, relative to its first byte, for fixed counts."""

    count_offsets: tuple[int, ...]
    data_offsets: tuple[int, ...]
    time_offset: int
    size: int


def _point_layout(phase: int, counts: tuple[int, ...]) -> _PointLayout:
    """Layout of a point with ``counts`` starting ``phase`` (0 or 4) bytes past 8-alignment."""
    off = 0
    count_offsets = []
    data_offsets = []
    for n in counts:
        count_offsets.append(off)
        off += 4
        if n:
            off += -(phase + off) % 8
        data_offsets.append(off)
        off += 8 * n
    return _PointLayout(tuple(count_offsets), tuple(data_offsets), off, off + 8)


@dataclass(frozen=True)
class _Points:
    """The decoded points: one (N, k) array per field of POINT_FIELDS, and times."""

    fields: tuple[NDArray[np.float64], ...]
    times_ns: NDArray[np.int64]


def _check_layout(counts: NDArray[np.int64], n_joints: int) -> None:
    """Raise CdrLayoutError unless each field's lengths (row of ``counts``) fit (N, J)."""
    for f, field in enumerate(POINT_FIELDS):
        row = counts[f]
        if f and not np.any(row):
            continue
        bad = np.flatnonzero(row != n_joints)
        if bad.size:
            i = int(bad[0])
            raise CdrLayoutError(field, i, int(row[i]), n_joints)


def _scan_counts(r: _Reader, start: int, n_points: int) -> NDArray[np.int64]:
    """Counts (4, n_points - start) of points start.. (data skipped); CdrError if truncated."""
    counts = np.empty((len(POINT_FIELDS), n_points - start), dtype=np.int64)
    for i in range(start, n_points):
        for f, field in enumerate(POINT_FIELDS):
            counts[f, i - start] = r.skip_doubles(f'points[{i}].{field}')
        r.align(4)
        r.need(8, f'points[{i}].time_from_start')
        r.pos += 8
    return counts


def _decode_loop(r: _Reader, n_points: int, n_joints: int) -> _Points:
    """Per-point decoder: reads each point in turn (the reference the fast path must match)."""
    counts = np.empty((len(POINT_FIELDS), n_points), dtype=np.int64)
    chunks: list[list[bytes]] = [[] for _ in POINT_FIELDS]
    times = np.empty(n_points, dtype=np.int64)
    for i in range(n_points):
        for f, field in enumerate(POINT_FIELDS):
            counts[f, i], raw = r.doubles(f'points[{i}].{field}')
            chunks[f].append(raw)
        times[i] = r.time_ns(f'points[{i}].time_from_start')
    _check_layout(counts, n_joints)
    dtype = np.dtype(r.order + 'u8')     # bit patterns, as the fast path copies them
    fields = []
    for f in range(len(POINT_FIELDS)):
        width = int(counts[f, 0]) if n_points else (n_joints if f == 0 else 0)
        bits = np.frombuffer(b''.join(chunks[f]), dtype=dtype).astype(np.uint64)
        fields.append(bits.view(np.float64).reshape(n_points, width))
    return _Points(tuple(fields), times)


def _strided(buf: memoryview, dtype: np.dtype[np.generic], offset: int, rows: int,
             stride: int, width: int | None = None) -> NDArray[np.generic]:
    """View of ``rows`` records ``stride`` bytes apart (each ``width`` items, or a scalar)."""
    if rows == 0:   # the offset may then lie past the end of the buffer
        return np.empty((0,) if width is None else (0, width), dtype=dtype)
    if width is None:
        return np.ndarray((rows,), dtype=dtype, buffer=buf, offset=offset, strides=(stride,))
    return np.ndarray((rows, width), dtype=dtype, buffer=buf, offset=offset,
                      strides=(stride, dtype.itemsize))


class _UniformLayout:
    """Points that all have point 0's counts, at their offsets under that assumption.

    Only point 0's padding may differ from the others': a point with at least
    one double ends at the same phase (offset past 8-alignment) whatever its
    start, so points 1.. all start at that phase, ``stride`` bytes apart.
    """

    def __init__(self, base: int, counts: tuple[int, ...], n_points: int, size: int) -> None:
        phase = (base - _HEADER_SIZE) % 8
        head = _point_layout(phase, counts)
        tail_phase = (phase + head.size) % 8
        tail = _point_layout(tail_phase, counts)
        self.counts = counts
        # (layout, offset of the group's first point, index of that point)
        self.groups = ((head, base, 0), (tail, base + head.size, 1))
        self.stride = tail.size
        # Always true (see above; a point of empty sequences is 24 bytes): checked, since
        # the strided views rely on it.
        self.uniform = (tail_phase + tail.size) % 8 == tail_phase
        fit = 0 if size - base < head.size else 1 + (size - base - head.size) // tail.size
        self.n_fit = min(n_points, fit)

    def blocks(self, n_points: int) -> list[tuple[_PointLayout, int, int, int]]:
        """(layout, byte offset, first point, number of points) covering points 0..n_points-1.

        Point 0, then points 1.. in blocks of about :data:`_BLOCK_BYTES`, so that every
        field of a block is copied while its bytes are still in the cache.
        """
        (head, base, _), (tail, start, _) = self.groups
        out = [(head, base, 0, min(n_points, 1))]
        step = max(1, _BLOCK_BYTES // self.stride)
        for first in range(1, n_points, step):
            out.append((tail, start + (first - 1) * self.stride, first,
                        min(step, n_points - first)))
        return out

    def first_mismatch(self, buf: memoryview, order: str) -> int:
        """First point (of those that fit) whose counts differ from point 0's; n_fit if none."""
        u32 = np.dtype(order + 'u4')
        for layout, start, first, rows in self.blocks(self.n_fit)[1:]:
            ok = np.ones(rows, dtype=bool)
            for count, off in zip(self.counts, layout.count_offsets, strict=True):
                ok &= _strided(buf, u32, start + off, rows, self.stride) == count
            if not ok.all():
                return first + int(np.argmin(ok))
        return self.n_fit

    def point_offset(self, i: int) -> int:
        """Byte offset of point i."""
        return self.groups[0][1] if i == 0 else self.groups[1][1] + (i - 1) * self.stride

    def decode(self, buf: memoryview, order: str, n_points: int) -> _Points:
        """The arrays, from strided views over the buffer (all points must fit)."""
        # Doubles are copied as uint64 bit patterns (byte-swapped if big endian): bit-exact
        # for every NaN, and faster than a float64 strided copy.
        u8, i4, u4 = (np.dtype(order + code) for code in ('u8', 'i4', 'u4'))
        fields = tuple(np.empty((n_points, width), dtype=np.float64) for width in self.counts)
        bits = [out.view(np.uint64) for out in fields]
        times = np.empty(n_points, dtype=np.int64)
        for layout, start, first, rows in self.blocks(n_points):
            for f, width in enumerate(self.counts):
                if width:
                    bits[f][first:first + rows] = _strided(
                        buf, u8, start + layout.data_offsets[f], rows, self.stride, width)
            sec = _strided(buf, i4, start + layout.time_offset, rows, self.stride)
            nanosec = _strided(buf, u4, start + layout.time_offset + 4, rows, self.stride)
            times[first:first + rows] = sec.astype(np.int64) * _NS_PER_S + nanosec.astype(np.int64)
        return _Points(fields, times)


def _decode_points(buf: memoryview, header: _Header) -> _Points:
    """Fast path when every point has point 0's counts; else the per-point loop."""
    n, j = header.n_points, len(header.joint_names)
    if n == 0:
        empty = np.empty((0, j), dtype=np.float64)
        none = np.empty((0, 0), dtype=np.float64)
        return _Points((empty, none, none, none), np.empty(0, dtype=np.int64))
    first = _Reader(buf, header.order, header.points_offset)
    counts = tuple(first.skip_doubles(f'points[0].{field}') for field in POINT_FIELDS)
    if counts[0] == j and all(c in (0, j) for c in counts[1:]):
        points = _UniformLayout(header.points_offset, counts, n, len(buf))
        if points.uniform:
            k = points.first_mismatch(buf, header.order)
            if k == n:
                return points.decode(buf, header.order, n)
            # Points 0..k-1 have point 0's counts; point k differs or is cut short, so
            # a CdrError or a CdrLayoutError follows: scan the rest for which one.
            tail = _scan_counts(_Reader(buf, header.order, points.point_offset(k)), k, n)
            prefix = np.repeat(np.asarray(counts, dtype=np.int64)[:, None], k, axis=1)
            _check_layout(np.concatenate([prefix, tail], axis=1), j)
    return _decode_loop(_Reader(buf, header.order, header.points_offset), n, j)


def decode_joint_trajectory(data: bytes | memoryview) -> DecodedTrajectory:
    """Decode a CDR-serialized ``trajectory_msgs/msg/JointTrajectory`` into arrays.

    When every point has the same lengths (the common case) the points are
    read with numpy strided views over ``data``, without a Python object per
    point; otherwise each point is read in turn (same result, same errors).
    The arrays are copies: they do not keep ``data`` alive.

    Parameters
    ----------
    data : bytes or memoryview
        The message as ``rclpy.serialization.serialize_message`` returns it
        or a ``raw=True`` subscription delivers it (CDR_LE or CDR_BE).

    Returns
    -------
    DecodedTrajectory
        Positions (N, J) [rad], velocities, accelerations and effort (N, J)
        or (N, 0), times_ns (N,) [ns], the header's stamp [ns] and frame_id.

    Raises
    ------
    CdrError
        Unsupported encapsulation, truncated bytes, a count larger than the
        bytes left, or a string that is not UTF-8.
    CdrLayoutError
        A point whose positions length differs from ``len(joint_names)``, or
        velocities, accelerations or effort neither empty in every point nor
        of that length: names the field, the first such point and its length
        (checked on the whole message, field by field: a truncated message
        raises CdrError instead).
    """
    buf = _as_buffer(data)
    header = _read_header(buf)
    points = _decode_points(buf, header)
    positions, velocities, accelerations, effort = points.fields
    return DecodedTrajectory(header.stamp_ns, header.frame_id, header.joint_names, positions,
                             velocities, accelerations, effort, points.times_ns)


# --------------------------------------------------------------------------- encoder

_CDR_LE_HEADER = b'\x00\x01\x00\x00'
_INT32_RANGE = (-2**31, 2**31)


class _Writer:
    """Sequential little-endian CDR writer of the (short) parts before the points.

    Padding bytes are zero (rclpy leaves them as they were in its buffer).
    """

    __slots__ = ('out',)

    def __init__(self) -> None:
        self.out = bytearray(_CDR_LE_HEADER)

    def align(self, size: int) -> None:
        """Pad with zeros up to the alignment of a primitive of ``size`` bytes."""
        self.out += bytes(-(len(self.out) - _HEADER_SIZE) % size)

    def uint32(self, value: int) -> None:
        """An aligned uint32."""
        self.align(4)
        self.out += struct.pack('<I', value)

    def time_ns(self, ns: int, what: str) -> None:
        """A builtin_interfaces Time/Duration (int32 sec, uint32 nanosec) from ns."""
        sec, nanosec = divmod(int(ns), _NS_PER_S)
        if not _INT32_RANGE[0] <= sec < _INT32_RANGE[1]:
            raise ValueError(f'{what} = {ns} ns is outside the int32 seconds of a Time')
        self.align(4)
        self.out += struct.pack('<iI', sec, nanosec)

    def string(self, value: str, what: str) -> None:
        """A string: uint32 length counting the NUL, the UTF-8 bytes, the NUL."""
        raw = _string_bytes(value, what)
        self.uint32(len(raw))
        self.out += raw


def _string_bytes(value: str, what: str) -> bytes:
    """UTF-8 bytes of ``value`` with the NUL terminator; ValueError if it holds a NUL."""
    raw = str(value).encode('utf-8')
    if b'\0' in raw:
        raise ValueError(f'{what} {value!r} contains a NUL character')
    return raw + b'\0'


def _field_bits(field: str, values: npt.ArrayLike | None, n_points: int, n_joints: int,
                *, optional: bool) -> NDArray[np.uint64]:
    """(N, J) or, for an optional field not given or (N, 0), (N, 0) float64 bit patterns."""
    if values is None and optional:
        return np.empty((n_points, 0), dtype=np.uint64)
    arr = np.ascontiguousarray(values, dtype=np.float64)
    if optional and arr.shape == (n_points, 0):
        return arr.view(np.uint64)
    if arr.shape != (n_points, n_joints):
        empty = ' or (N, 0)' if optional else ''
        raise ValueError(f'{field} must have shape (N, J) = ({n_points}, {n_joints}){empty}, '
                         f'got {arr.shape}')
    return arr.view(np.uint64)


def _split_times(times_ns: npt.ArrayLike, what: str) -> tuple[NDArray[np.int64],
                                                                 NDArray[np.int64]]:
    """(sec, nanosec) of integer ns, nanosec in [0, 10^9); ValueError outside int32 seconds."""
    t = np.asarray(times_ns)
    if t.ndim != 1 or (t.size and t.dtype.kind not in 'iu'):
        raise ValueError(f'{what} must be a 1-D array of integer ns, got {t.dtype} {t.shape}')
    if t.size:
        lo, hi = int(t.min()), int(t.max())
        if lo < _INT32_RANGE[0] * _NS_PER_S or hi >= _INT32_RANGE[1] * _NS_PER_S:
            raise ValueError(f'{what} spans [{lo}, {hi}] ns, outside the int32 seconds of a '
                             f'Duration')
    sec, nanosec = np.divmod(t.astype(np.int64), _NS_PER_S)
    return sec, nanosec


def _write_points(out: NDArray[np.uint8], base: int, bits: tuple[NDArray[np.uint64], ...],
                  sec: NDArray[np.int64], nanosec: NDArray[np.int64]) -> None:
    """Write N points of uniform counts at ``out[base:]`` (zeroed) with strided views.

    The inverse of :meth:`_UniformLayout.decode`, block by block so that every field
    of a block is written while its bytes are still in the cache.
    """
    n = int(sec.shape[0])
    counts = tuple(int(b.shape[1]) for b in bits)
    layout = _UniformLayout(base, counts, n, sys.maxsize)
    buf = out.data
    u8, i4, u4 = (np.dtype('<' + code) for code in ('u8', 'i4', 'u4'))
    for lay, start, first, rows in layout.blocks(n):
        stop = first + rows
        for f, width in enumerate(counts):
            _strided(buf, u4, start + lay.count_offsets[f], rows, layout.stride)[...] = width
            if width:
                _strided(buf, u8, start + lay.data_offsets[f], rows, layout.stride,
                         width)[...] = bits[f][first:stop]
        _strided(buf, i4, start + lay.time_offset, rows, layout.stride)[...] = sec[first:stop]
        _strided(buf, u4, start + lay.time_offset + 4, rows,
                 layout.stride)[...] = nanosec[first:stop]


def encode_joint_trajectory(joint_names: Sequence[str], positions: npt.ArrayLike,
                            times_ns: npt.ArrayLike, *, stamp_ns: int = 0, frame_id: str = '',
                            velocities: npt.ArrayLike | None = None,
                            accelerations: npt.ArrayLike | None = None,
                            effort: npt.ArrayLike | None = None) -> bytes:
    """Serialize a ``trajectory_msgs/msg/JointTrajectory`` from arrays (CDR_LE, XCDR1).

    The inverse of :func:`decode_joint_trajectory`: the bytes are those of
    ``rclpy.serialization.serialize_message`` for the same message, except that
    padding bytes are zero (rclpy leaves whatever its buffer held) and there is
    nothing after the last point (rclpy's buffer may be longer). A publisher of
    JointTrajectory sends them as they are (``Publisher.publish(data)``). The
    points are written with numpy strided views, without a Python object per point.

    Parameters
    ----------
    joint_names : sequence of str
        The J joint names (no NUL character).
    positions : array_like, shape (N, J)
        points[i].positions; doubles are copied bit for bit (NaN payloads, -0.0).
    times_ns : array_like of int, shape (N,)
        points[i].time_from_start in ns (may be negative; whole seconds within int32).
    stamp_ns : int, optional
        header.stamp in ns (sec = floor(stamp_ns / 10^9), nanosec the rest).
    frame_id : str, optional
        header.frame_id.
    velocities, accelerations, effort : array_like, shape (N, J) or (N, 0), optional
        None or (N, 0): empty in every point.

    Returns
    -------
    bytes
        The serialized message, starting with the CDR_LE encapsulation header.

    Raises
    ------
    ValueError
        A shape that is not (N, J) (or (N, 0) for an optional field), times that are
        not integers or whose seconds do not fit int32, a string holding a NUL.
    """
    names = [str(name) for name in joint_names]
    sec, nanosec = _split_times(times_ns, 'times_ns')
    n, j = int(sec.shape[0]), len(names)
    bits = (_field_bits('positions', positions, n, j, optional=False),
            _field_bits('velocities', velocities, n, j, optional=True),
            _field_bits('accelerations', accelerations, n, j, optional=True),
            _field_bits('effort', effort, n, j, optional=True))
    w = _Writer()
    w.time_ns(stamp_ns, 'stamp_ns')
    w.string(frame_id, 'frame_id')
    w.uint32(j)
    for i, name in enumerate(names):
        w.string(name, f'joint_names[{i}]')
    w.uint32(n)
    base = len(w.out)
    counts = tuple(int(b.shape[1]) for b in bits)
    head = _point_layout((base - _HEADER_SIZE) % 8, counts)
    tail = _point_layout((base - _HEADER_SIZE + head.size) % 8, counts)
    size = base + (head.size + (n - 1) * tail.size if n else 0)
    out = np.zeros(size, dtype=np.uint8)
    out[:base] = np.frombuffer(bytes(w.out), dtype=np.uint8)
    _write_points(out, base, bits, sec, nanosec)
    return out.tobytes()


def _pose_data_offset(phase: int, frame_bytes: int) -> int:
    """Offset of pose.position.x inside a PoseStamped starting ``phase`` past 8-alignment."""
    off = 12 + frame_bytes            # stamp (8), frame_id length (4), frame_id bytes + NUL
    return off + -(phase + off) % 8


def encode_path(positions: npt.ArrayLike, stamps_ns: npt.ArrayLike, *, stamp_ns: int = 0,
                frame_id: str = '', orientations: npt.ArrayLike | None = None) -> bytes:
    """Serialize a ``nav_msgs/msg/Path`` of N poses sharing ``frame_id`` (CDR_LE, XCDR1).

    Bytes as :func:`encode_joint_trajectory` makes them (zero padding, nothing
    after the last pose). Every pose is a ``geometry_msgs/PoseStamped`` whose
    header carries ``stamps_ns[i]`` and ``frame_id``.

    Parameters
    ----------
    positions : array_like, shape (N, 3)
        poses[i].pose.position x, y, z (copied bit for bit).
    stamps_ns : array_like of int, shape (N,)
        poses[i].header.stamp in ns.
    stamp_ns : int, optional
        The Path's header.stamp in ns.
    frame_id : str, optional
        The frame of the Path and of every pose.
    orientations : array_like, shape (N, 4), optional
        poses[i].pose.orientation x, y, z, w; None: the identity (0, 0, 0, 1).

    Raises
    ------
    ValueError
        Wrong shapes, stamps outside int32 seconds, a frame_id holding a NUL.
    """
    sec, nanosec = _split_times(stamps_ns, 'stamps_ns')
    n = int(sec.shape[0])
    xyz = _field_bits('positions', positions, n, 3, optional=False)
    quat = (np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (n, 1)) if orientations is None
            else np.asarray(orientations, dtype=np.float64))
    xyzw = _field_bits('orientations', quat, n, 4, optional=False)
    w = _Writer()
    w.time_ns(stamp_ns, 'stamp_ns')
    w.string(frame_id, 'frame_id')
    w.uint32(n)
    base = len(w.out)
    frame = np.frombuffer(_string_bytes(frame_id, 'frame_id'), dtype=np.uint8)
    # A pose ends 8-aligned (on a double), so every pose after the first starts at phase 0.
    head = _pose_data_offset((base - _HEADER_SIZE) % 8, frame.size) + 56
    stride = _pose_data_offset(0, frame.size) + 56
    out = np.zeros(base + (head + (n - 1) * stride if n else 0), dtype=np.uint8)
    out[:base] = np.frombuffer(bytes(w.out), dtype=np.uint8)
    buf = out.data
    u8, i4, u4, b1 = (np.dtype(code) for code in ('<u8', '<i4', '<u4', 'u1'))
    for start, first, rows, data in ((base, 0, min(n, 1), head - 56),
                                     (base + head, 1, n - 1, stride - 56)):
        if rows <= 0:
            continue
        stop = first + rows
        _strided(buf, i4, start, rows, stride)[...] = sec[first:stop]
        _strided(buf, u4, start + 4, rows, stride)[...] = nanosec[first:stop]
        _strided(buf, u4, start + 8, rows, stride)[...] = frame.size
        _strided(buf, b1, start + 12, rows, stride, frame.size)[...] = frame
        _strided(buf, u8, start + data, rows, stride, 3)[...] = xyz[first:stop]
        _strided(buf, u8, start + data + 24, rows, stride, 4)[...] = xyzw[first:stop]
    return out.tobytes()
