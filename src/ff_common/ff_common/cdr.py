"""ROS-free numpy decoder of serialized ``trajectory_msgs/msg/JointTrajectory`` messages.

The bytes are what :func:`rclpy.serialization.serialize_message` returns and
what a ``raw=True`` subscription delivers: plain CDR (XCDR1, as Fast DDS
serializes ROS 2 messages). rclpy's own deserializer holds the GIL for
seconds on a 10^6-point trajectory and builds one Python object per point;
this module decodes the same bytes into (N, J) arrays with numpy strided
views over the buffer, so a node can decode in a worker thread.

* :func:`peek_point_count` -- joint_names and the number of points, from the
  header only, so a node can reject an oversized trajectory before decoding;
* :func:`decode_joint_trajectory` -- the whole message as a
  :class:`DecodedTrajectory`.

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
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ['CdrError', 'CdrLayoutError', 'DecodedTrajectory', 'peek_point_count',
           'decode_joint_trajectory', 'POINT_FIELDS']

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
