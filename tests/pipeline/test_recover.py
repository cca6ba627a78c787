"""A recorder killed with SIGKILL leaves a recoverable bag (issue 5, Robustness).

The recorder closes and flushes its MCAP chunk every ``flush_period`` (1 s),
so after a SIGKILL every message received before the last flush is in a
complete chunk; ``ff_bringup recover`` copies them into a complete bag.
Bound checked here: of the messages published up to the kill, at most
``flush_period`` seconds' worth (500 at 2 ms) plus 50 in flight are lost,
and what is recovered is an unbroken prefix of what was published.
"""

from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import JointState

from ros_helpers import Graph, wait_for

from ff_bringup.bag import TYPESTORE
from ff_bringup.pipeline import executable, ros_args
from ff_bringup.recover import main as recover_main
from ff_bringup.recover import recover
from ff_common.deadline import DeadlineStreamer

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_sigkilled_recorder_loses_at_most_one_flush_period(tmp_path):
    bag = tmp_path / 'killed'
    graph = Graph()
    rec = subprocess.Popen([executable('ff_bringup', 'record'),
                            *ros_args({'output': str(bag), 'topics': ['/kill_test']})],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        node = graph.node('kill_test_publisher')
        pub = node.create_publisher(JointState, '/kill_test',
                                    QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        wait_for(lambda: pub.get_subscription_count() >= 1, timeout=20, what='the recorder')
        time.sleep(0.3)
        stream = DeadlineStreamer(0.002, 100_000, lambda n, ns: pub.publish(
            JointState(name=['j'], position=[float(n)])))
        stream.start()
        time.sleep(3.3)
        published = stream.stats.published
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
        stream.stop()
        stream.join(2.0)
    finally:
        if rec.poll() is None:
            rec.kill()
        graph.close()
    assert not (bag / 'metadata.yaml').exists()     # the bag was never closed
    with pytest.raises(FileNotFoundError, match='metadata'):
        Reader(bag).open()                         # and cannot be opened as it is

    result = recover(bag, tmp_path / 'recovered')
    assert result.per_topic['/kill_test'] >= published - 500 - 50, (result, published)
    with Reader(tmp_path / 'recovered') as reader:
        values = [TYPESTORE.deserialize_cdr(raw, c.msgtype).position[0]
                  for c, _, raw in reader.messages()]
        assert reader.connections[0].ext.offered_qos_profiles[0].reliability.name == 'RELIABLE'
    np.testing.assert_array_equal(values, np.arange(len(values)))   # an unbroken prefix


def test_recover_cli_errors_cleanly(tmp_path, capsys):
    (tmp_path / 'empty').mkdir()
    assert recover_main([str(tmp_path / 'empty')]) == 1
    assert 'no .mcap file' in capsys.readouterr().err
    junk = tmp_path / 'junk'
    junk.mkdir()
    (junk / 'junk.mcap').write_bytes(b'not an mcap file at all')
    assert recover_main([str(junk)]) == 1
    assert 'is not an MCAP file' in capsys.readouterr().err
