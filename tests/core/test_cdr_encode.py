"""ff_common.cdr's encoders (JointTrajectory, Path) against rclpy: what rclpy's
deserialize_message reads from our bytes, our bytes beside rclpy's serialize_message
(padding masked: rclpy leaves it uninitialized), and decode(encode(x)) == x bit for bit.

The padding mask comes from a per-element reference encoder below, run twice with
different padding bytes: the bytes that differ are padding.
"""

from __future__ import annotations

import array
import struct
from dataclasses import dataclass
from functools import partial

import numpy as np
import pytest
from ff_common.cdr import decode_joint_trajectory, encode_joint_trajectory, encode_path
from test_cdr import random_bits

try:
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
except ImportError:  # pragma: no cover - the ROS 2 wheels are part of the venv
    JointTrajectory = None

needs_rclpy = pytest.mark.skipif(JointTrajectory is None, reason='rclpy is not available')

NS = 1_000_000_000
FIELDS = ('positions', 'velocities', 'accelerations', 'effort')
#: NaNs with payloads (quiet, signalling, negative), +-inf, +-0.0, the smallest
#: subnormal, the largest finite double.
@dataclass
class Case:
    """A JointTrajectory as encode_joint_trajectory's arguments; fields[f] is (N, J) or None."""

    names: list[str]
    fields: list[np.ndarray | None]
    times_ns: np.ndarray
    stamp_ns: int = 0
    frame_id: str = ''

    def encode(self) -> bytes:
        positions, velocities, accelerations, effort = self.fields
        return encode_joint_trajectory(self.names, positions, self.times_ns,
                                       stamp_ns=self.stamp_ns, frame_id=self.frame_id,
                                       velocities=velocities, accelerations=accelerations,
                                       effort=effort)

    def widths(self) -> list[int]:
        return [0 if a is None else a.shape[1] for a in self.fields]


def random_doubles(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """float64 values with random bit patterns and the special ones mixed in."""
    return random_bits(rng, shape).view(np.float64)


def random_case(rng: np.random.Generator, n_joints: int, n_points: int,
                full: tuple[bool, bool, bool]) -> Case:
    letters = 'abcdefghijklmnopqrstuvwxyz\u00e9\u03bc'
    names = [''.join(rng.choice(list(letters), size=int(rng.integers(0, 10))))
             for _ in range(n_joints)]
    fields = [random_doubles(rng, (n_points, n_joints))]
    fields += [random_doubles(rng, (n_points, n_joints)) if f else None for f in full]
    sec = rng.integers(-2**31, 2**31, size=n_points)
    sec[: n_points // 2] = rng.integers(-3, 4, size=n_points // 2)
    nsec = rng.integers(0, NS, size=n_points)
    if n_points:
        nsec[-1] = NS - 1
    return Case(names, fields, sec * NS + nsec,
                stamp_ns=int(rng.integers(-2**31, 2**31)) * NS + int(rng.integers(0, NS)),
                frame_id=''.join(rng.choice(list(letters), size=int(rng.integers(0, 12)))))


class ReferenceWriter:
    """Per-element XCDR1 little-endian writer; padding bytes = ``pad``."""

    def __init__(self, pad: int) -> None:
        self.pad = pad
        self.out = bytearray(b'\x00\x01\x00\x00')

    def align(self, size: int) -> None:
        self.out.extend(bytes([self.pad]) * (-(len(self.out) - 4) % size))

    def put(self, fmt: str, *values) -> None:
        self.align(struct.calcsize(fmt[0]))
        self.out.extend(struct.pack('<' + fmt, *values))

    def string(self, s: str) -> None:
        raw = s.encode()
        self.put('I', len(raw) + 1)
        self.out.extend(raw + b'\0')

    def doubles(self, values: np.ndarray) -> None:
        self.align(8)
        self.out.extend(values.astype('<f8').tobytes())


def reference_encode(case: Case, pad: int) -> bytes:
    """Per-element XCDR1 little-endian encoder of a JointTrajectory, padding bytes = ``pad``."""
    w = ReferenceWriter(pad)
    w.put('iI', *divmod(case.stamp_ns, NS))
    w.string(case.frame_id)
    w.put('I', len(case.names))
    for name in case.names:
        w.string(name)
    w.put('I', len(case.times_ns))
    for i, t in enumerate(case.times_ns.tolist()):
        for values in case.fields:
            w.put('I', 0 if values is None else values.shape[1])
            if values is not None and values.shape[1]:
                w.doubles(values[i])
        w.put('iI', *divmod(t, NS))
    return bytes(w.out)


def padding_mask(reference) -> np.ndarray:
    """True at the padding bytes: where two reference encodings with other pads differ."""
    a = np.frombuffer(reference(0x00), dtype=np.uint8)
    b = np.frombuffer(reference(0xFF), dtype=np.uint8)
    assert a.shape == b.shape
    return a != b


def to_msg(case: Case):
    """The rclpy message the case stands for."""
    msg = JointTrajectory()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(case.stamp_ns, NS)
    msg.header.frame_id = case.frame_id
    msg.joint_names = list(case.names)
    points = []
    for i, t in enumerate(case.times_ns.tolist()):
        pt = JointTrajectoryPoint()
        for name, values in zip(FIELDS, case.fields, strict=True):
            if values is not None:
                setattr(pt, name, array.array('d', values[i].tobytes()))
        pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(t, NS)
        points.append(pt)
    msg.points = points
    return msg


def bits_of(values) -> np.ndarray:
    return np.frombuffer(array.array('d', values).tobytes(), dtype=np.uint64)


def assert_message_is(msg, case: Case) -> None:
    """rclpy's message holds exactly the case (doubles compared as bit patterns)."""
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(case.stamp_ns, NS)
    assert msg.header.frame_id == case.frame_id
    assert list(msg.joint_names) == case.names
    assert len(msg.points) == len(case.times_ns)
    for i, (pt, t) in enumerate(zip(msg.points, case.times_ns.tolist(), strict=True)):
        assert (pt.time_from_start.sec, pt.time_from_start.nanosec) == divmod(t, NS)
        for name, values in zip(FIELDS, case.fields, strict=True):
            want = (np.empty(0, np.uint64) if values is None
                    else np.ascontiguousarray(values[i]).view(np.uint64))
            np.testing.assert_array_equal(bits_of(getattr(pt, name)), want,
                                          err_msg=f'points[{i}].{name}')


def assert_decodes_to(data: bytes, case: Case) -> None:
    decoded = decode_joint_trajectory(data)
    assert decoded.stamp_ns == case.stamp_ns and decoded.frame_id == case.frame_id
    assert decoded.joint_names == tuple(case.names)
    np.testing.assert_array_equal(decoded.times_ns, case.times_ns)
    n = len(case.times_ns)
    for name, values in zip(FIELDS, case.fields, strict=True):
        got = getattr(decoded, name)
        # Without points an optional field has no width to carry: (0, 0).
        empty = values is None or (n == 0 and name != 'positions')
        want = np.empty((n, 0)) if empty else values
        assert got.shape == want.shape, name
        np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64), err_msg=name)


def check_against_rclpy(case: Case) -> None:
    data = case.encode()
    assert isinstance(data, bytes)
    # Exactly the reference bytes with zero padding.
    assert data == reference_encode(case, 0x00)
    assert_decodes_to(data, case)
    # rclpy reads our bytes to exactly the message we meant ...
    assert_message_is(deserialize_message(data, JointTrajectory), case)
    # ... and writes the same bytes but for its (uninitialized) padding and trailing bytes.
    theirs = np.frombuffer(serialize_message(to_msg(case)), dtype=np.uint8)
    ours = np.frombuffer(data, dtype=np.uint8)
    assert theirs.size >= ours.size
    keep = ~padding_mask(partial(reference_encode, case))
    np.testing.assert_array_equal(ours[keep], theirs[:ours.size][keep])


# --------------------------------------------------------------------------- JointTrajectory

@needs_rclpy
@pytest.mark.parametrize('n_points', [0, 1, 2, 1000])
@pytest.mark.parametrize('n_joints', [0, 1, 2, 3, 6])
def test_random_trajectories_match_rclpy(n_points, n_joints):
    rng = np.random.default_rng(1000 * n_points + n_joints)
    for full in [(False, False, False), (True, False, False), (True, True, False),
                 (False, True, True), (True, True, True)]:
        check_against_rclpy(random_case(rng, n_joints, n_points, full))


@needs_rclpy
def test_edge_cases_match_rclpy():
    nan_bits = np.array([[0x7FF8000000000000, 0x8000000000000000],
                         [0x7FF0000000000001, 0xFFF8000000000123]], dtype=np.uint64)
    cases = [
        Case([], [np.empty((0, 0)), None, None, None], np.empty(0, dtype=np.int64)),
        Case([], [np.empty((3, 0)), None, None, None], np.arange(3) * 2_000_000),
        Case(['', ''], [nan_bits.view(np.float64), None, None, nan_bits.view(np.float64)],
             np.array([-1, -NS - 1]), stamp_ns=-1, frame_id='x'),
        Case(['j'], [np.array([[-0.0]]), np.array([[0.0]]), None, None],
             np.array([(2**31 - 1) * NS + NS - 1]), stamp_ns=-2**31 * NS, frame_id='\u00e9t\u00e9'),
        Case(['a' * 300], [np.ones((2, 1)), None, None, None], np.array([-2**31 * NS, 0])),
    ]
    for case in cases:
        check_against_rclpy(case)


@needs_rclpy
def test_every_header_phase_matches_rclpy():
    """frame_id and name lengths that put the first point at both phases of 8-alignment."""
    rng = np.random.default_rng(7)
    for length in range(9):
        case = random_case(rng, 2, 3, (True, False, True))
        case.frame_id = 'f' * length
        check_against_rclpy(case)


def test_decode_of_encode_is_the_input_bitwise():
    rng = np.random.default_rng(3)
    for n_joints, n_points in [(0, 0), (1, 1), (6, 1000), (7, 2), (3, 5000)]:
        for full in [(False, False, False), (True, True, True), (False, True, False)]:
            case = random_case(rng, n_joints, n_points, full)
            assert_decodes_to(case.encode(), case)


def test_inputs_are_accepted_as_array_likes():
    data = encode_joint_trajectory(('a', 'b'), [[1.0, 2.0], [3.0, 4.0]], [0, 2_000_000],
                                   velocities=np.zeros((2, 0)))
    decoded = decode_joint_trajectory(data)
    np.testing.assert_array_equal(decoded.positions, [[1.0, 2.0], [3.0, 4.0]])
    assert decoded.velocities.shape == (2, 0)
    np.testing.assert_array_equal(decoded.times_ns, [0, 2_000_000])
    # A Fortran-ordered or strided array is copied into point order.
    pos = np.asfortranarray(np.arange(12.0).reshape(6, 2))[::2]
    decoded = decode_joint_trajectory(encode_joint_trajectory(['a', 'b'], pos, [0, 1, 2]))
    np.testing.assert_array_equal(decoded.positions, pos)


@pytest.mark.parametrize('kwargs, message', [
    ({'positions': np.zeros((2, 3))}, r'positions must have shape \(N, J\) = \(2, 2\)'),
    ({'velocities': np.zeros((2, 1))}, r'velocities must have shape .* or \(N, 0\)'),
    ({'times_ns': np.array([0.0, 1.0])}, 'integer ns'),
    ({'times_ns': np.array([0, 2**31 * NS])}, 'outside the int32 seconds'),
    ({'stamp_ns': -2**31 * NS - 1}, 'stamp_ns .* outside the int32 seconds'),
    ({'joint_names': ['a', 'b\0']}, r'joint_names\[1\] .* contains a NUL'),
    ({'frame_id': 'a\0'}, 'frame_id .* contains a NUL'),
])
def test_bad_inputs_raise(kwargs, message):
    args = {'joint_names': ['a', 'b'], 'positions': np.zeros((2, 2)),
            'times_ns': np.array([0, 1])}
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        encode_joint_trajectory(args.pop('joint_names'), args.pop('positions'),
                                args.pop('times_ns'), **args)


# --------------------------------------------------------------------------- Path

def reference_path(xyz, xyzw, stamps, stamp_ns, frame_id, pad) -> bytes:
    w = ReferenceWriter(pad)

    def header(ns: int) -> None:
        w.put('iI', *divmod(ns, NS))
        w.string(frame_id)

    header(stamp_ns)
    w.put('I', len(stamps))
    for i, ns in enumerate(stamps.tolist()):
        header(ns)
        w.doubles(np.concatenate([xyz[i], xyzw[i]]))
    return bytes(w.out)


@needs_rclpy
@pytest.mark.parametrize('n_poses', [0, 1, 2, 100])
def test_path_matches_rclpy(n_poses):
    rng = np.random.default_rng(n_poses)
    for length in range(10):
        frame_id = 'b' * length
        xyz = random_doubles(rng, (n_poses, 3))
        xyzw = random_doubles(rng, (n_poses, 4))
        stamps = rng.integers(-2 * NS, 2**31 * NS, size=n_poses)
        stamp_ns = int(rng.integers(-NS, NS))
        for orientations in (None, xyzw):
            quat = np.tile([0.0, 0.0, 0.0, 1.0], (n_poses, 1)) if orientations is None else xyzw
            data = encode_path(xyz, stamps, stamp_ns=stamp_ns, frame_id=frame_id,
                               orientations=orientations)
            assert data == reference_path(xyz, quat, stamps, stamp_ns, frame_id, 0)
            msg = deserialize_message(data, Path)
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(stamp_ns, NS)
            assert msg.header.frame_id == frame_id and len(msg.poses) == n_poses
            for i, pose in enumerate(msg.poses):
                assert pose.header.frame_id == frame_id
                assert (pose.header.stamp.sec, pose.header.stamp.nanosec) == divmod(
                    int(stamps[i]), NS)
                p, q = pose.pose.position, pose.pose.orientation
                np.testing.assert_array_equal(bits_of([p.x, p.y, p.z, q.x, q.y, q.z, q.w]),
                                              np.concatenate([xyz[i], quat[i]]).view(np.uint64))
            theirs = np.frombuffer(serialize_message(_path_msg(msg)), dtype=np.uint8)
            ours = np.frombuffer(data, dtype=np.uint8)
            keep = ~padding_mask(partial(reference_path, xyz, quat, stamps, stamp_ns, frame_id))
            assert theirs.size >= ours.size
            np.testing.assert_array_equal(ours[keep], theirs[:ours.size][keep])


def _path_msg(decoded):
    """A fresh rclpy Path with the values of ``decoded`` (rclpy serializes it itself)."""
    msg = Path(header=decoded.header)
    msg.poses = [PoseStamped(header=p.header, pose=p.pose) for p in decoded.poses]
    return msg


def test_path_bad_inputs_raise():
    with pytest.raises(ValueError, match=r'positions must have shape \(N, J\) = \(2, 3\)'):
        encode_path(np.zeros((2, 2)), [0, 1])
    with pytest.raises(ValueError, match=r'orientations must have shape \(N, J\) = \(2, 4\)'):
        encode_path(np.zeros((2, 3)), [0, 1], orientations=np.zeros((2, 3)))
    with pytest.raises(ValueError, match='frame_id .* contains a NUL'):
        encode_path(np.zeros((2, 3)), [0, 1], frame_id='\0')
