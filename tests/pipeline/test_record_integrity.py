"""The recorder loses nothing it could keep, counts what it lost, and fails in one line
(issue 18, items 8 and 9).

* Its subscriptions hold a 3 s stall of a 500 Hz topic (RECORD_DEPTH): a recorder that
  takes nothing while 1800 messages arrive writes all of them.
* What overflows is counted from the publisher's sequence numbers: per topic in
  custom_data ``ff_pipeline.lost``, where in ``ff_pipeline.gaps``; the bag carries
  every MCAP CRC.
* An output folder that cannot be created: one FATAL line naming it, exit code 1, no
  traceback. A disk that fills up (ENOSPC): one FATAL line, the bag closed with what was
  received (metadata.yaml included: the close reserve holds its room), exit code 1; in
  process with a file system of limited size, and for real on a small tmpfs (root only).
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import JointState

from ros_helpers import wait_for

from ff_bringup.bag import CUSTOM_KEYS, TYPESTORE
from ff_bringup.bag_reader import load_selection
from ff_bringup.pipeline import executable, ros_args
from ff_bringup.record import RecorderNode
from ff_bringup.record_config import CLOSE_RESERVE, RECORD_DEPTH
from ff_common.deadline import DeadlineStreamer
from mcap_spec import assert_real_crcs

pytestmark = pytest.mark.ros

TOPIC = '/record_integrity'
STALL = 1800           # 3.6 s at 500 Hz: more than the 3 s the queues must ride out


def _recorder(graph: Any, bag: Path) -> RecorderNode:
    """A recorder in this process that no executor spins: its timers never run, as if
    it stalled, until the test calls them."""
    rec = RecorderNode(context=graph.context, parameter_overrides=[
        Parameter('output', value=str(bag)), Parameter('topics', value=[TOPIC])])

    def subscribed() -> bool:
        rec._discover()
        return TOPIC in rec._taps
    wait_for(subscribed, timeout=20, what='the recorder subscribed')
    return rec


def _publisher(graph: Any, depth: int) -> Any:
    return graph.node('integrity_publisher').create_publisher(
        JointState, TOPIC, QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE))


def _matched(pub: Any) -> None:
    wait_for(lambda: pub.get_subscription_count() >= 1, timeout=20, what='matched')


def _burst(pub: Any, first: int, count: int) -> None:
    """Publish samples first .. first + count - 1 and wait until every one is acked
    (reliable: in the recorder's queue, or pushed out of it)."""
    for n in range(first, first + count):
        pub.publish(JointState(name=['j'], position=[float(n)]))
    assert pub.wait_for_all_acked(Duration(seconds=60)), 'not acknowledged'


def _positions(bag: Path) -> np.ndarray:
    with Reader(bag) as reader:
        return np.array([TYPESTORE.deserialize_cdr(raw, c.msgtype).position[0]
                         for c, _, raw in reader.messages()])


def _custom(bag: Path) -> dict[str, Any]:
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return {k: json.loads(v) for k, v in (info.get('custom_data') or {}).items()
            if k in (CUSTOM_KEYS['lost'], CUSTOM_KEYS['gaps'], CUSTOM_KEYS['recorder'])}


def test_recorder_rides_out_a_stall_and_counts_what_it_lost(graph, tmp_path):
    bag = tmp_path / 'bag'
    pub = _publisher(graph, 2 * RECORD_DEPTH + STALL)
    rec = _recorder(graph, bag)
    _matched(pub)
    try:
        _burst(pub, 0, STALL)                        # a 3.6 s stall: all of it is held
        rec._batch()                                 # takes all; the last 5 ms wait
        assert rec.counts[TOPIC] + len(rec._pending) == STALL
        assert rec._taps[TOPIC].sequence_lost == 0
        overflow = 300
        _burst(pub, STALL, RECORD_DEPTH + overflow)  # more than the queue holds
    finally:
        rec.destroy_node()
    values = _positions(bag)
    kept = np.concatenate([np.arange(STALL), np.arange(STALL + overflow,
                                                       STALL + overflow + RECORD_DEPTH)])
    np.testing.assert_array_equal(values, kept)      # the oldest were pushed out
    custom = _custom(bag)
    assert custom[CUSTOM_KEYS['lost']] == {TOPIC: overflow}
    with Reader(bag) as reader:
        after = [t for _, t, _ in reader.messages()][STALL]
    assert custom[CUSTOM_KEYS['gaps']] == {TOPIC: [[after, overflow]]}
    assert custom[CUSTOM_KEYS['recorder']]['depth'] == RECORD_DEPTH
    assert_real_crcs(next(bag.glob('*.mcap')))
    assert not (bag / '.close_reserve').exists()


def _run_recorder(output: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([executable('ff_bringup', 'record'),
                           *ros_args({'output': str(output), 'topics': [TOPIC]})],
                          capture_output=True, text=True, timeout=timeout, check=False)


def _problem_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if '[FATAL]' in line or '[ERROR]' in line]


@pytest.mark.parametrize('case', ['under a file', 'read-only folder'])
def test_unwritable_output_is_one_fatal_line_and_exit_1(tmp_path, case):
    if case == 'under a file':
        (tmp_path / 'file.txt').write_text('not a folder')
        output, says = tmp_path / 'file.txt' / 'bag', 'Not a directory (ENOTDIR)'
    else:
        if os.geteuid() == 0:
            pytest.skip('running as root: a folder of mode 0o500 is writable anyway')
        (tmp_path / 'ro').mkdir(mode=0o500)
        output, says = tmp_path / 'ro' / 'bag', 'Permission denied (EACCES)'
    proc = _run_recorder(output)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 1, text
    assert 'Traceback' not in text
    problems = _problem_lines(text)
    assert len(problems) == 1, text
    assert f'cannot create the bag {output}: {says}' in problems[0]
    assert not output.exists()


class _SmallDisk:
    """The bag's file on a file system of ``capacity`` bytes: a write that does not fit
    beside the file and the close reserve raises ENOSPC, as a full disk does."""

    def __init__(self, storage: Any, capacity: int) -> None:
        self._storage, self._file, self.capacity = storage, storage._file, capacity

    def _used(self) -> int:
        reserve = self._storage.path.with_name('.close_reserve')
        return self._storage.path.stat().st_size + (
            reserve.stat().st_size if reserve.exists() else 0)

    def write(self, data: Any) -> int:
        if self._used() + len(data) > self.capacity:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return int(self._file.write(data))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._file, name)


def test_a_full_disk_closes_the_bag_with_what_it_has(graph, tmp_path):
    bag = tmp_path / 'bag'
    pub = _publisher(graph, 4000)
    rec = _recorder(graph, bag)
    _matched(pub)
    try:
        _burst(pub, 0, 500)
        rec._flush()                                   # a whole chunk on disk
        storage = rec.writer.storage
        disk = _SmallDisk(storage, 0)
        disk.capacity = disk._used() + 200              # the disk is full but for 200 bytes
        storage._file = disk
        _burst(pub, 500, 1500)
        rec._flush()                                   # its chunk does not fit
        assert rec.failure is not None and 'No space left on device (ENOSPC)' in rec.failure
        _burst(pub, 2000, 10)                          # after the failure: not taken
    finally:
        rec.destroy_node()
    # Closing frees the reserve: the chunk that failed, the summary and metadata.yaml fit.
    assert (bag / 'metadata.yaml').is_file() and not (bag / '.close_reserve').exists()
    assert disk._used() <= disk.capacity                # the reserve made the room
    assert disk.capacity > CLOSE_RESERVE
    np.testing.assert_array_equal(_positions(bag), np.arange(2000))
    assert_real_crcs(next(bag.glob('*.mcap')))
    custom = _custom(bag)
    assert custom[CUSTOM_KEYS['lost']] == {TOPIC: 0}
    assert 'ENOSPC' in custom[CUSTOM_KEYS['recorder']]['failure']
    assert len(load_selection(bag).data) == 2000


@pytest.fixture
def tmpfs(tmp_path):
    """A tmpfs of 8 MiB (root only: skipped where it cannot be mounted)."""
    if os.geteuid() != 0:
        pytest.skip('mounting a tmpfs needs root')
    mount = tmp_path / 'disk'
    mount.mkdir()
    proc = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=8m', 'tmpfs', str(mount)],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs: {proc.stderr.strip()}')
    try:
        yield mount
    finally:
        subprocess.run(['umount', '-l', str(mount)], check=False)


def _fill(path: Path) -> None:
    """Fill the file system of ``path`` to the last byte."""
    with open(path, 'wb', buffering=0) as f:
        for block in (1 << 16, 1 << 10, 1):
            try:
                while True:
                    f.write(b'\0' * block)
            except OSError as exc:
                assert exc.errno == errno.ENOSPC, exc


@pytest.mark.slow
def test_enospc_on_a_real_tmpfs(graph, tmpfs):
    bag = tmpfs / 'bag'
    proc = subprocess.Popen([executable('ff_bringup', 'record'),
                             *ros_args({'output': str(bag), 'topics': [TOPIC]})],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        pub = _publisher(graph, 4000)
        _matched(pub)
        _burst(pub, 0, 200)
        _fill(tmpfs / 'filler')               # the reserve is held: the rest is now full
        stream = DeadlineStreamer(0.002, 100_000, lambda n, ns: pub.publish(
            JointState(name=['j'], position=[float(200 + n)])))
        stream.start()
        out, _ = proc.communicate(timeout=120)  # the recorder ends itself
        stream.stop()
        stream.join(2.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, out
    assert 'Traceback' not in out
    problems = _problem_lines(out)
    assert len(problems) == 1 and '[FATAL]' in problems[0], out
    assert f'cannot write the bag {bag}: No space left on device (ENOSPC)' in problems[0]
    assert (bag / 'metadata.yaml').is_file(), out
    values = _positions(bag)
    assert values.size >= 200
    np.testing.assert_array_equal(values, np.arange(values.size))   # an unbroken prefix
    assert_real_crcs(next(bag.glob('*.mcap')))
