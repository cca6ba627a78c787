"""ff_common.cdr: the numpy decoder of serialized JointTrajectory messages, checked bit for
bit against rclpy's own deserialization (reference bytes from rclpy's serialize_message)
and against a small CDR encoder below (big endian, exact lengths, malformed bytes)."""

from __future__ import annotations

import array
import os
import struct
import subprocess
import sys
from dataclasses import dataclass, field

import numpy as np
import pytest
from ff_common import cdr
from ff_common.cdr import (
    CdrError,
    CdrLayoutError,
    DecodedTrajectory,
    decode_joint_trajectory,
    peek_point_count,
)

try:
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
except ImportError:  # pragma: no cover - the ROS 2 wheels are part of the venv
    JointTrajectory = None

needs_rclpy = pytest.mark.skipif(JointTrajectory is None, reason='rclpy is not available')

FIELDS = cdr.POINT_FIELDS
#: Bit patterns every random array includes: NaNs with payloads (quiet, signalling,
#: negative), +-inf, +-0.0, the smallest subnormal, the largest finite double.
SPECIAL_BITS = np.array([0x7FF8000000000000, 0x7FF0000000000001, 0xFFF8000000000123,
                         0x7FF0000000000000, 0xFFF0000000000000, 0x8000000000000000, 0,
                         1, 0x7FEFFFFFFFFFFFFF], dtype=np.uint64)


# --------------------------------------------------------------------------- messages

@dataclass
class Spec:
    """A JointTrajectory as plain data; per-point field lists may be ragged."""

    stamp: tuple[int, int] = (0, 0)
    frame_id: str = ''
    joint_names: list[str] = field(default_factory=list)
    # points[i][f] is the list of float64 bits (uint64) of FIELDS[f]; times[i] = (sec, nsec)
    points: list[list[np.ndarray]] = field(default_factory=list)
    times: list[tuple[int, int]] = field(default_factory=list)


def random_bits(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """float64 bit patterns: normal values, random bit patterns and the special ones."""
    values = rng.standard_normal(shape).view(np.uint64)
    flat = values.reshape(-1)
    if flat.size:
        k = rng.integers(0, flat.size, size=min(flat.size, 16))
        flat[k] = rng.integers(0, 2**64, size=k.size, dtype=np.uint64)
        k = rng.integers(0, flat.size, size=min(flat.size, len(SPECIAL_BITS)))
        flat[k] = SPECIAL_BITS[:k.size]
    return values


def random_name(rng: np.random.Generator, length: int) -> str:
    return ''.join(chr(c) for c in rng.integers(ord('a'), ord('z') + 1, size=length))


def random_spec(rng: np.random.Generator, n_joints: int, n_points: int,
                full: tuple[bool, bool, bool]) -> Spec:
    """Random message: names of lengths 0..9, the optional fields empty or full."""
    names = [f'{random_name(rng, int(rng.integers(0, 10)))}{i}'[-9:] if rng.random() < 0.8
             else random_name(rng, int(rng.integers(0, 10))) for i in range(n_joints)]
    widths = [n_joints] + [n_joints if f else 0 for f in full]
    arrays = [random_bits(rng, (n_points, w)) for w in widths]
    secs = rng.integers(-2**31, 2**31, size=n_points)
    secs[: n_points // 2] = rng.integers(-3, 4, size=n_points // 2)
    nsecs = rng.integers(0, 1_000_000_000, size=n_points)
    if n_points:
        nsecs[-1] = 2**32 - 1
    return Spec(stamp=(int(rng.integers(-2**31, 2**31)), int(rng.integers(0, 2**32))),
                frame_id=random_name(rng, int(rng.integers(0, 12))),
                joint_names=names,
                points=[[a[i] for a in arrays] for i in range(n_points)],
                times=[(int(s), int(n)) for s, n in zip(secs, nsecs, strict=True)])


def to_msg(spec: Spec):
    msg = JointTrajectory()
    msg.header.stamp.sec, msg.header.stamp.nanosec = spec.stamp
    msg.header.frame_id = spec.frame_id
    msg.joint_names = list(spec.joint_names)
    points = []
    for values, (sec, nsec) in zip(spec.points, spec.times, strict=True):
        pt = JointTrajectoryPoint()
        for name, bits in zip(FIELDS, values, strict=True):
            setattr(pt, name, array.array('d', np.ascontiguousarray(bits).tobytes()))
        pt.time_from_start.sec = sec
        pt.time_from_start.nanosec = nsec
        points.append(pt)
    msg.points = points
    return msg


def encode(spec: Spec, order: str = '<', pad: int = 0xA5) -> bytes:
    """Our own XCDR1 encoder (exact length, padding bytes = ``pad``)."""
    out = bytearray(b'\x00\x01\x00\x00' if order == '<' else b'\x00\x00\x00\x00')

    def align(n):
        out.extend(bytes([pad]) * (-(len(out) - 4) % n))

    def put(fmt, *values):
        align(struct.calcsize(fmt[0]))
        out.extend(struct.pack(order + fmt, *values))

    def string(s):
        raw = s.encode() if isinstance(s, str) else s
        put('I', len(raw) + 1)
        out.extend(raw + b'\0')

    put('iI', *spec.stamp)
    string(spec.frame_id)
    put('I', len(spec.joint_names))
    for name in spec.joint_names:
        string(name)
    put('I', len(spec.points))
    for values, (sec, nsec) in zip(spec.points, spec.times, strict=True):
        for bits in values:
            put('I', len(bits))
            if len(bits):
                align(8)
                out.extend(np.asarray(bits, dtype=np.uint64).view(np.float64)
                           .astype(order + 'f8').tobytes())
        put('iI', sec, nsec)
    return bytes(out)


# --------------------------------------------------------------------------- expectations

def expected_from_spec(spec: Spec) -> DecodedTrajectory:
    n, j = len(spec.points), len(spec.joint_names)
    fields = []
    for f in range(len(FIELDS)):
        width = len(spec.points[0][f]) if n else (j if f == 0 else 0)
        bits = np.array([p[f] for p in spec.points], dtype=np.uint64).reshape(n, width)
        fields.append(bits.view(np.float64))
    times = np.array([s * 10**9 + ns for s, ns in spec.times], dtype=np.int64)
    return DecodedTrajectory(spec.stamp[0] * 10**9 + spec.stamp[1], spec.frame_id,
                             tuple(spec.joint_names), *fields, times_ns=times)


def expected_from_rclpy(data: bytes) -> DecodedTrajectory:
    """What rclpy's deserialize_message makes of the bytes, as arrays."""
    msg = deserialize_message(data, JointTrajectory)
    j = len(msg.joint_names)
    fields = []
    for name in FIELDS:
        rows = [np.frombuffer(getattr(p, name), dtype=np.float64) for p in msg.points]
        fields.append(np.stack(rows) if rows else np.empty((0, j if name == 'positions' else 0)))
    times = np.array([p.time_from_start.sec * 10**9 + p.time_from_start.nanosec
                      for p in msg.points], dtype=np.int64)
    stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
    return DecodedTrajectory(stamp, msg.header.frame_id, tuple(msg.joint_names), *fields,
                             times_ns=times)


def assert_same(got: DecodedTrajectory, want: DecodedTrajectory) -> None:
    """Bit-for-bit equality of every field (NaN payloads and -0.0 included)."""
    assert got.stamp_ns == want.stamp_ns
    assert got.frame_id == want.frame_id
    assert got.joint_names == want.joint_names
    assert isinstance(got.joint_names, tuple)
    for name in FIELDS:
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == np.float64, name
        assert a.shape == b.shape, (name, a.shape, b.shape)
        assert np.array_equal(a.view(np.uint64), b.view(np.uint64)), name
    assert got.times_ns.dtype == np.int64
    assert np.array_equal(got.times_ns, want.times_ns)
    assert got.n_points == want.positions.shape[0]


def decode_by_loop(data: bytes) -> DecodedTrajectory:
    """The per-point fallback on the whole message (what the fast path must equal)."""
    buf = memoryview(data)
    header = cdr._read_header(buf)
    points = cdr._decode_loop(cdr._Reader(buf, header.order, header.points_offset),
                              header.n_points, len(header.joint_names))
    return DecodedTrajectory(header.stamp_ns, header.frame_id, header.joint_names,
                             *points.fields, times_ns=points.times_ns)


def points_phase(data: bytes) -> tuple[int, int]:
    """(offset of point 0 past 8-alignment, size of point 0 mod 8): the alignment case."""
    header = cdr._read_header(memoryview(data))
    r = cdr._Reader(memoryview(data), header.order, header.points_offset)
    start = r.pos
    for name in FIELDS:
        r.skip_doubles(name)
    r.pos += 8
    return (start - 4) % 8, (r.pos - start) % 8


SHAPES = [(j, n, full) for j in (0, 1, 2, 7) for n in (0, 1, 2, 1000)
          for full in [(a, b, c) for a in (False, True) for b in (False, True)
                       for c in (False, True)]]


def specs():
    rng = np.random.default_rng(20240531)
    return [random_spec(rng, j, n, full) for j, n, full in SHAPES]


@pytest.fixture(scope='module')
def cases():
    """(spec, rclpy bytes) for every shape."""
    if JointTrajectory is None:
        pytest.skip('rclpy is not available')
    return [(s, serialize_message(to_msg(s))) for s in specs()]


# --------------------------------------------------------------------------- against rclpy

@pytest.fixture
def no_fallback(monkeypatch):
    """Fail if the per-point loop runs: well-formed messages take the strided fast path."""
    def fail(*args, **kwargs):
        raise AssertionError('the per-point fallback ran on a well-formed message')

    monkeypatch.setattr(cdr, '_decode_loop', fail)
    monkeypatch.setattr(cdr, '_scan_counts', fail)


@needs_rclpy
def test_matches_rclpy_bit_for_bit(cases):
    for spec, data in cases:
        want = expected_from_rclpy(data)
        assert_same(want, expected_from_spec(spec))       # the reference itself is right
        assert_same(decode_joint_trajectory(data), want)
        assert_same(decode_by_loop(data), want)
        assert peek_point_count(data) == (list(spec.joint_names), len(spec.points))


@needs_rclpy
def test_well_formed_messages_take_the_fast_path(cases, no_fallback):
    for _, data in cases:
        decode_joint_trajectory(data)
    rng = np.random.default_rng(15)
    for j, n, full in SHAPES[::3]:
        spec = random_spec(rng, j, n, full)
        decode_joint_trajectory(encode(spec, '>'))
        decode_joint_trajectory(encode(spec, '<') + bytes(100))


@needs_rclpy
@pytest.mark.parametrize('block_bytes', [1, 700, 5000])
def test_fast_path_in_small_blocks(cases, monkeypatch, block_bytes):
    """Points 1.. are copied in blocks: the block boundaries change nothing."""
    monkeypatch.setattr(cdr, '_BLOCK_BYTES', block_bytes)
    for spec, data in cases:
        if len(spec.points) > 2 or block_bytes == 1:
            assert_same(decode_joint_trajectory(data), expected_from_spec(spec))
    spec = ragged(np.random.default_rng(16), 7, 1000, {(900, 2): 3})
    with pytest.raises(CdrLayoutError, match=r'points\[900\]\.accelerations has 3 values'):
        decode_joint_trajectory(encode(spec))
    assert_rejected(encode(spec)[:-1])


@needs_rclpy
def test_cases_cover_both_alignments(cases):
    """Point 0 starts on and off 8-alignment, with point sizes of both parities mod 8."""
    seen = {points_phase(data) for spec, data in cases if spec.points}
    assert seen == {(0, 0), (0, 4), (4, 0), (4, 4)}


@needs_rclpy
def test_our_encoder_matches_rclpy(cases):
    """The test encoder writes what rclpy writes (up to padding and trailing bytes)."""
    for spec, data in cases:
        ours = encode(spec)
        assert len(data) >= len(ours)
        assert_same(decode_joint_trajectory(ours), expected_from_rclpy(data))


@needs_rclpy
def test_non_ascii_names():
    spec = Spec(stamp=(1, 2), frame_id='wörld', joint_names=['épaule', '肘', ''],
                points=[[np.zeros(3, np.uint64), np.ones(3, np.uint64), np.zeros(0, np.uint64),
                         np.zeros(0, np.uint64)]], times=[(-1, 999_999_999)])
    data = serialize_message(to_msg(spec))
    assert_same(decode_joint_trajectory(data), expected_from_rclpy(data))
    assert peek_point_count(data) == (['épaule', '肘', ''], 1)


@needs_rclpy
def test_empty_message():
    data = serialize_message(JointTrajectory())
    got = decode_joint_trajectory(data)
    assert_same(got, expected_from_rclpy(data))
    assert got.positions.shape == got.velocities.shape == (0, 0)
    assert got.times_ns.shape == (0,)
    assert peek_point_count(data) == ([], 0)


@needs_rclpy
def test_points_without_joint_names():
    msg = JointTrajectory()
    msg.points = [JointTrajectoryPoint() for _ in range(3)]
    msg.points[2].time_from_start.sec = 5
    data = serialize_message(msg)
    got = decode_joint_trajectory(data)
    assert got.positions.shape == (3, 0)
    assert got.times_ns.tolist() == [0, 0, 5 * 10**9]
    assert peek_point_count(data) == ([], 3)


def test_results_are_owned_copies():
    data = encode(random_spec(np.random.default_rng(1), 3, 10, (True, True, False)))
    got = decode_joint_trajectory(data)
    view = np.frombuffer(data, dtype=np.uint8)
    for name in (*FIELDS, 'times_ns'):
        arr = getattr(got, name)
        assert arr.flags.writeable and arr.flags.c_contiguous
        assert not np.shares_memory(arr, view)


def test_buffer_types():
    spec = random_spec(np.random.default_rng(2), 2, 9, (True, False, True))
    data = encode(spec)
    want = expected_from_spec(spec)
    assert_same(decode_joint_trajectory(memoryview(data)), want)
    assert_same(decode_joint_trajectory(bytearray(data)), want)
    assert_same(decode_joint_trajectory(memoryview(b'xyz' + data + b'tail')[3:]), want)
    assert_same(decode_joint_trajectory(memoryview(np.frombuffer(data, np.uint8))), want)
    assert peek_point_count(memoryview(data)) == (spec.joint_names, 9)


def test_big_endian_matches_little_endian():
    rng = np.random.default_rng(3)
    for j, n, full in SHAPES[::5]:
        spec = random_spec(rng, j, n, full)
        be, le = encode(spec, '>'), encode(spec, '<')
        assert be[:2] == b'\x00\x00'
        want = expected_from_spec(spec)
        assert_same(decode_joint_trajectory(be), want)
        assert_same(decode_joint_trajectory(le), want)
        assert_same(decode_by_loop(be), want)
        assert peek_point_count(be) == (spec.joint_names, n)


def test_padding_and_trailing_bytes_are_ignored():
    spec = random_spec(np.random.default_rng(4), 5, 7, (True, True, True))
    want = expected_from_spec(spec)
    for pad in (0x00, 0xFF):
        assert_same(decode_joint_trajectory(encode(spec, pad=pad) + b'\xff' * 13), want)


# --------------------------------------------------------------------------- layout errors

def ragged(rng, n_joints, n_points, changes):
    """A full message, then ``changes``: {(point, field): new length}."""
    spec = random_spec(rng, n_joints, n_points, (True, True, True))
    for (i, f), length in changes.items():
        spec.points[i][f] = random_bits(rng, (length,))
    return spec


LAYOUT_CASES = [
    # changes, (field, index, length) expected: the first point of the first field
    # (in POINT_FIELDS order) whose length is neither J nor, for an optional field,
    # empty in every point -- as ff_common.taught.from_joint_trajectory reports it.
    ({(3, 1): 5}, ('velocities', 3, 5)),
    ({(3, 1): 7}, ('velocities', 3, 7)),
    ({(0, 1): 0}, ('velocities', 0, 0)),
    ({(4, 2): 0}, ('accelerations', 4, 0)),
    ({(2, 0): 0}, ('positions', 2, 0)),
    ({(0, 0): 5}, ('positions', 0, 5)),
    ({(9, 0): 7}, ('positions', 9, 7)),
    ({(3, 1): 0, (7, 0): 3}, ('positions', 7, 3)),
    ({(1, 3): 2, (5, 2): 1}, ('accelerations', 5, 1)),
    ({(9, 3): 0}, ('effort', 9, 0)),
]


@pytest.mark.parametrize(('changes', 'expected'), LAYOUT_CASES)
def test_inconsistent_lengths_raise_layout_error(changes, expected):
    spec = ragged(np.random.default_rng(5), 6, 10, changes)
    for data in (encode(spec), encode(spec, '>')):
        with pytest.raises(CdrLayoutError) as info:
            decode_joint_trajectory(data)
        err = info.value
        assert (err.field, err.index, err.length, err.n_joints) == (*expected, 6)
        field_, i, k = expected
        assert str(err).startswith(f'points[{i}].{field_} has {k} values, joint_names has 6')
        assert isinstance(err, ValueError) and not isinstance(err, CdrError)
        with pytest.raises(CdrLayoutError, match=rf'points\[{i}\]\.{field_} has {k} '):
            decode_by_loop(data)
        assert peek_point_count(data) == (spec.joint_names, 10)


def test_optional_field_present_in_some_points_only():
    """velocities empty in point 0 and full later: named at point 0 (not empty everywhere)."""
    rng = np.random.default_rng(6)
    spec = random_spec(rng, 4, 6, (False, False, False))
    spec.points[5][1] = random_bits(rng, (4,))
    with pytest.raises(CdrLayoutError, match=r'points\[0\]\.velocities has 0 values, '
                                             r'joint_names has 4 \(or empty in every point\)'):
        decode_joint_trajectory(encode(spec))


@needs_rclpy
def test_layout_errors_word_like_taught():
    """Same message as ff_common.taught.from_joint_trajectory on the rclpy message."""
    from ff_common.taught import TrajectoryError, from_joint_trajectory

    for changes, _ in LAYOUT_CASES:
        spec = ragged(np.random.default_rng(7), 6, 10, changes)
        if any(f == 3 for _, f in changes):
            continue                                     # taught ignores effort
        data = serialize_message(to_msg(spec))
        with pytest.raises(CdrLayoutError) as ours:
            decode_joint_trajectory(data)
        with pytest.raises(TrajectoryError) as theirs:
            from_joint_trajectory(deserialize_message(data, JointTrajectory), 0.002)
        assert str(ours.value) == str(theirs.value)


@needs_rclpy
def test_ragged_message_from_rclpy():
    spec = ragged(np.random.default_rng(8), 7, 1000, {(500, 1): 6, (900, 0): 2})
    data = serialize_message(to_msg(spec))
    with pytest.raises(CdrLayoutError, match=r'points\[900\]\.positions has 2 values'):
        decode_joint_trajectory(data)


# --------------------------------------------------------------------------- malformed bytes

def assert_rejected(data: bytes) -> None:
    with pytest.raises(CdrError):
        decode_joint_trajectory(data)
    with pytest.raises(CdrError):
        decode_by_loop(data)


def assert_peek_truthful(data: bytes, spec: Spec) -> None:
    """peek_point_count either raises CdrError or tells the truth."""
    try:
        got = peek_point_count(data)
    except CdrError:
        return
    assert got == (spec.joint_names, len(spec.points))


@pytest.mark.parametrize('order', ['<', '>'])
def test_truncated_at_every_byte(order):
    rng = np.random.default_rng(9)
    for j, n, full in SHAPES:
        if n > 2:
            continue
        spec = random_spec(rng, j, n, full)
        data = encode(spec, order)
        for cut in range(len(data)):
            assert_rejected(data[:cut])
            assert_peek_truthful(data[:cut], spec)
        assert_same(decode_joint_trajectory(data), expected_from_spec(spec))


def test_truncated_long_messages():
    rng = np.random.default_rng(10)
    for full in [(True, True, False), (False, False, False), (True, False, True)]:
        spec = random_spec(rng, 7, 1000, full)
        data = encode(spec)
        cuts = {*rng.integers(0, len(data), size=25).tolist(),
                *range(len(data) - 12, len(data)), 4, 5, 100}
        for cut in sorted(cuts):
            assert_rejected(data[:cut])
            assert_peek_truthful(data[:cut], spec)


@needs_rclpy
def test_truncated_rclpy_bytes(cases):
    rng = np.random.default_rng(11)
    for spec, data in cases[::3]:
        exact = len(encode(spec))
        for cut in {*rng.integers(0, exact, size=20).tolist(), exact - 1}:
            assert_rejected(data[:cut])
        assert_same(decode_joint_trajectory(data[:exact]), expected_from_rclpy(data))


def test_truncated_ragged_message_is_a_cdr_error():
    """A layout defect before the cut does not hide the truncation (CdrError wins)."""
    spec = ragged(np.random.default_rng(12), 6, 10, {(2, 1): 3})
    data = encode(spec)
    with pytest.raises(CdrLayoutError):
        decode_joint_trajectory(data)
    for cut in range(len(data) - 60, len(data)):
        assert_rejected(data[:cut])


@pytest.mark.parametrize(('kind', 'name'), [(b'\x00\x07', 'CDR2_LE'), (b'\x00\x06', 'CDR2_BE'),
                                             (b'\x00\x03', 'PL_CDR_LE'),
                                             (b'\x01\x00', 'unknown')])
def test_unsupported_encapsulation(kind, name):
    data = kind + encode(random_spec(np.random.default_rng(13), 2, 3, (True, True, True)))[2:]
    with pytest.raises(CdrError, match=rf'encapsulation 0x{kind.hex()} \({name}\)'):
        decode_joint_trajectory(data)
    with pytest.raises(CdrError, match='encapsulation'):
        peek_point_count(data)


@pytest.mark.parametrize('data', [b'', b'\x00', b'\x00\x01\x00'])
def test_shorter_than_header(data):
    with pytest.raises(CdrError, match='truncated'):
        decode_joint_trajectory(data)
    with pytest.raises(CdrError, match='truncated'):
        peek_point_count(data)


def test_huge_counts_fail_fast():
    spec = random_spec(np.random.default_rng(14), 2, 3, (True, False, False))
    data = bytearray(encode(spec))
    header = cdr._read_header(memoryview(bytes(data)))
    # The points count, then point 0's positions count, set to 2^32 - 1.
    for offset in (header.points_offset - 4, header.points_offset):
        bad = bytearray(data)
        bad[offset:offset + 4] = b'\xff\xff\xff\xff'
        with pytest.raises(CdrError, match='count 4294967295'):
            decode_joint_trajectory(bytes(bad))
    bad = bytearray(data)
    bad[header.points_offset - 4:header.points_offset] = b'\xff\xff\xff\xff'
    with pytest.raises(CdrError, match='points count'):
        peek_point_count(bytes(bad))


def test_invalid_utf8_name():
    spec = Spec(joint_names=['a'], points=[[np.zeros(1, np.uint64)] + [np.zeros(0, np.uint64)] * 3],
                times=[(0, 0)])
    spec.joint_names = [b'\xff\xfe']  # type: ignore[list-item]
    with pytest.raises(CdrError, match=r'joint_names\[0\] is not UTF-8'):
        decode_joint_trajectory(encode(spec))


def test_module_imports_no_ros():
    code = 'import sys, ff_common.cdr; assert not [m for m in sys.modules if "rclpy" in m]'
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join(p for p in sys.path if p)}
    subprocess.run([sys.executable, '-c', code], check=True, env=env)
