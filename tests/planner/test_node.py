"""The trajectory_planner node in-process: latched outputs, parameters, replan, bad input."""

import time

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip('rclpy')

from nav_msgs.msg import Path  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from trajectory_planner.node import LATCHED_QOS, TrajectoryPlannerNode  # noqa: E402
from trajectory_planner.planning import plan  # noqa: E402
from trajectory_planner.scenario import default_scenario_path, load_scenario, scenario_to_dict  # noqa: E402

pytestmark = pytest.mark.ros


class Harness:
    """A private context, an executor and a listener node."""

    def __init__(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.listener = rclpy.create_node('planner_test_listener', context=self.context)
        self.executor.add_node(self.listener)
        self.trajectories: list[JointTrajectory] = []
        self.paths: list[Path] = []
        self.listener.create_subscription(JointTrajectory, 'taught_data', self.trajectories.append, LATCHED_QOS)
        self.listener.create_subscription(Path, 'reference_path', self.paths.append, LATCHED_QOS)
        self.nodes = []

    def start(self, **overrides) -> TrajectoryPlannerNode:
        params = [Parameter(k, value=v) for k, v in overrides.items()]
        node = TrajectoryPlannerNode(context=self.context, parameter_overrides=params)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, predicate, timeout=5.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return predicate()

    def replan(self, node) -> Trigger.Response:
        client = self.listener.create_client(Trigger, f'/{node.get_name()}/replan')
        assert client.wait_for_service(timeout_sec=5.0)
        future = client.call_async(Trigger.Request())
        assert self.spin_until(future.done)
        self.listener.destroy_client(client)
        return future.result()

    def close(self):
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        self.listener.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros():
    harness = Harness()
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture(scope='module')
def reference_plan():
    return plan(load_scenario(default_scenario_path()))


def test_publishes_the_plan_latched(ros, reference_plan):
    node = ros.start()
    assert ros.spin_until(lambda: ros.trajectories and ros.paths)
    msg = ros.trajectories[-1]
    n = reference_plan.n_samples
    assert msg.joint_names == ['joint1', 'joint2', 'joint3']
    assert len(msg.points) == n
    ns = np.array([p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec for p in msg.points])
    np.testing.assert_array_equal(ns, np.arange(n) * 2_000_000)  # n T exactly, T = 2 ms
    positions = np.array([p.positions for p in msg.points])
    np.testing.assert_array_equal(positions, reference_plan.positions)
    path = ros.paths[-1]
    assert path.header.frame_id == 'base_link' and len(path.poses) == n
    xyz = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path.poses])
    np.testing.assert_array_equal(xyz, reference_plan.cartesian)
    assert node.taught_data is not None


def test_bad_parameters_are_rejected_with_a_reason(ros):
    node = ros.start()
    cases = {
        'period': (-0.002, 'period must be a finite number >= 0'),
        'max_speed': (float('nan'), 'max_speed must be a finite number >= 0'),
        'frame_id': ('', 'frame_id must be a non-empty string'),
        'scenario': ('/no/such/file.yaml', "scenario file '/no/such/file.yaml' does not exist"),
    }
    for name, (value, reason) in cases.items():
        [result] = node.set_parameters([Parameter(name, value=value)])
        assert not result.successful
        assert reason in result.reason
    [ok] = node.set_parameters([Parameter('max_speed', value=0.15)])
    assert ok.successful


def test_replan_uses_the_current_parameters(ros):
    node = ros.start()
    assert ros.spin_until(lambda: len(ros.trajectories) == 1)
    node.set_parameters([Parameter('max_speed', value=0.1), Parameter('frame_id', value='world')])
    response = ros.replan(node)
    assert response.success, response.message
    assert 'published' in response.message
    assert ros.spin_until(lambda: len(ros.trajectories) == 2 and len(ros.paths) == 2)
    assert len(ros.trajectories[1].points) > len(ros.trajectories[0].points)  # slower
    assert ros.paths[1].header.frame_id == 'world'


def test_bad_scenario_publishes_nothing_and_stays_up(ros, tmp_path):
    data = scenario_to_dict(load_scenario(default_scenario_path()))
    data['waypoints'][2] = [0.9, 0.0, 0.3]  # out of reach
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(data))
    node = ros.start(scenario=str(bad))
    assert node.taught_data is None
    assert not ros.spin_until(lambda: ros.trajectories or ros.paths, timeout=1.0)
    response = ros.replan(node)  # the node is up and still refuses
    assert not response.success
    assert 'waypoint 2 at (0.9, 0, 0.3) m is unreachable' in response.message
    data['waypoints'][2] = [0.28, -0.10, 0.30]
    bad.write_text(yaml.safe_dump(data))
    response = ros.replan(node)  # a later valid replan works
    assert response.success, response.message
    assert ros.spin_until(lambda: ros.trajectories and ros.paths)


def test_bad_override_at_start_up_publishes_nothing(ros):
    node = ros.start(period=-0.002)
    assert node.taught_data is None
    assert not ros.spin_until(lambda: ros.trajectories, timeout=0.5)
    node.set_parameters([Parameter('period', value=0.0)])
    assert ros.replan(node).success
    assert ros.spin_until(lambda: ros.trajectories)
