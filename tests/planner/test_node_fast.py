"""The planner's fast path: taught_data and reference_path published as CDR bytes built with
numpy are the messages taught_data_message and reference_path_message build, field by field
(directly through rclpy's deserialization, and as a subscriber of the running node gets them).
"""

from __future__ import annotations

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from ff_common.cdr import decode_joint_trajectory  # noqa: E402
from ff_common.ros import stamp_from_ns  # noqa: E402
from ff_common.taught import TaughtData  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from ros_helpers import wait_for  # noqa: E402
from trajectory_planner.node import (  # noqa: E402
    LATCHED_QOS,
    TrajectoryPlannerNode,
    reference_path_bytes,
    reference_path_message,
    taught_data_bytes,
    taught_data_message,
)
from trajectory_planner.planning import plan  # noqa: E402
from trajectory_planner.scenario import default_scenario_path, load_scenario  # noqa: E402

STAMPS_NS = [0, 1_765_432_109_876_543_210, 123, -1_500_000_000]


@pytest.fixture(scope='module')
def reference_plan():
    return plan(load_scenario(default_scenario_path()))


@pytest.mark.parametrize('stamp_ns', STAMPS_NS)
def test_bytes_are_the_messages(reference_plan, stamp_ns):
    stamp = stamp_from_ns(stamp_ns)
    got = deserialize_message(taught_data_bytes(reference_plan.taught, stamp_ns), JointTrajectory)
    assert got == taught_data_message(reference_plan.taught, stamp)
    got_path = deserialize_message(reference_path_bytes(reference_plan, 'base_link', stamp_ns),
                                   Path)
    assert got_path == reference_path_message(reference_plan, 'base_link', stamp)


def test_bytes_of_an_offset_grid_are_the_message():
    """t_start and T not whole ms, seconds rolling over, -0.0 and tiny values kept."""
    rng = np.random.default_rng(5)
    positions = rng.standard_normal((2500, 6)) * 1e-3
    positions[0, 0], positions[1, 1] = -0.0, 5e-324
    taught = TaughtData(tuple(f'joint_{k}' for k in range(6)), 0.0010000003, positions,
                        t_start=0.7654321)
    got = deserialize_message(taught_data_bytes(taught, 42), JointTrajectory)
    want = taught_data_message(taught, stamp_from_ns(42))
    assert got == want
    bits = np.array([np.asarray(p.positions) for p in got.points]).view(np.uint64)
    np.testing.assert_array_equal(bits, positions.view(np.uint64))


@pytest.mark.ros
def test_a_subscriber_receives_the_messages_of_the_old_path(graph, reference_plan):
    probe = graph.node('planner_fast_probe')
    trajectories: list[JointTrajectory] = []
    paths: list[Path] = []
    raw: list[bytes] = []
    probe.create_subscription(JointTrajectory, 'taught_data', trajectories.append, LATCHED_QOS)
    probe.create_subscription(JointTrajectory, 'taught_data', raw.append, LATCHED_QOS, raw=True)
    probe.create_subscription(Path, 'reference_path', paths.append, LATCHED_QOS)
    node = graph.add(TrajectoryPlannerNode(context=graph.context))
    wait_for(lambda: trajectories and paths and raw, timeout=10.0,
             what='taught_data (object and raw) and reference_path')
    msg, path = trajectories[-1], paths[-1]
    assert node.planned is not None
    np.testing.assert_array_equal(node.planned.taught.positions, reference_plan.taught.positions)
    # Field by field (rclpy's __eq__ compares every field, the doubles by value; the
    # reference plan has no NaN), against the old builders given the received stamp.
    assert msg == taught_data_message(node.planned.taught, msg.header.stamp)
    assert path == reference_path_message(node.planned, 'base_link', path.header.stamp)
    assert path.header.stamp == msg.header.stamp
    decoded = decode_joint_trajectory(raw[-1])
    np.testing.assert_array_equal(decoded.positions.view(np.uint64),
                                  reference_plan.taught.positions.view(np.uint64))
