"""The trajectory_planner node in-process: latched outputs, parameters, replan, bad input.

Runs on the shared ``graph`` fixture (tests/conftest.py, tests/ros_helpers.py:
a private context and an executor spinning in a background thread).
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip('rclpy')

from nav_msgs.msg import Path  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from ros_helpers import wait_for  # noqa: E402
from trajectory_planner.config import PlannerConfigError  # noqa: E402
from trajectory_planner.node import LATCHED_QOS, TrajectoryPlannerNode  # noqa: E402
from trajectory_planner.planning import plan  # noqa: E402
from trajectory_planner.scenario import (  # noqa: E402
    default_scenario_path,
    load_scenario,
    scenario_to_dict,
)

pytestmark = pytest.mark.ros


class Probe:
    """A node of the graph that records taught_data and reference_path and calls ~/replan."""

    def __init__(self, graph) -> None:
        self.graph = graph
        self.node = graph.node('planner_test_probe')
        self.trajectories: list[JointTrajectory] = []
        self.paths: list[Path] = []
        self.node.create_subscription(JointTrajectory, 'taught_data', self.trajectories.append,
                                      LATCHED_QOS)
        self.node.create_subscription(Path, 'reference_path', self.paths.append, LATCHED_QOS)

    def start(self, **overrides) -> TrajectoryPlannerNode:
        """A planner node in the graph with these parameter overrides."""
        params = [Parameter(k, value=v) for k, v in overrides.items()]
        node = TrajectoryPlannerNode(context=self.graph.context, parameter_overrides=params)
        return self.graph.add(node)

    def replan(self, node: TrajectoryPlannerNode) -> Trigger.Response:
        client = self.node.create_client(Trigger, f'/{node.get_name()}/replan')
        assert client.wait_for_service(timeout_sec=5.0)
        future = client.call_async(Trigger.Request())
        wait_for(future.done, timeout=5.0, what='the ~/replan response')
        self.node.destroy_client(client)
        return future.result()


@pytest.fixture
def probe(graph):
    return Probe(graph)


@pytest.fixture(scope='module')
def reference_plan():
    return plan(load_scenario(default_scenario_path()))


def test_publishes_the_plan_latched(probe, reference_plan):
    node = probe.start()
    wait_for(lambda: probe.trajectories and probe.paths, timeout=5.0, what='taught_data and path')
    msg = probe.trajectories[-1]
    n = reference_plan.taught.n_samples
    assert msg.joint_names == ['joint1', 'joint2', 'joint3']
    assert len(msg.points) == n
    ns = np.array([p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
                   for p in msg.points])
    np.testing.assert_array_equal(ns, np.arange(n) * 2_000_000)  # n T exactly, T = 2 ms
    positions = np.array([p.positions for p in msg.points])
    np.testing.assert_array_equal(positions, reference_plan.taught.positions)
    path = probe.paths[-1]
    assert path.header.frame_id == 'base_link' and len(path.poses) == n
    xyz = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                    for p in path.poses])
    np.testing.assert_array_equal(xyz, reference_plan.cartesian)
    assert node.planned is not None


def test_bad_parameters_are_rejected_with_a_reason(probe):
    node = probe.start()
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


def test_replan_uses_the_current_parameters(probe):
    node = probe.start()
    wait_for(lambda: len(probe.trajectories) == 1, timeout=5.0, what='the first taught_data')
    node.set_parameters([Parameter('max_speed', value=0.1), Parameter('frame_id', value='world')])
    response = probe.replan(node)
    assert response.success, response.message
    assert 'published' in response.message
    wait_for(lambda: len(probe.trajectories) == 2 and len(probe.paths) == 2, timeout=5.0,
             what='the replanned taught_data and path')
    assert len(probe.trajectories[1].points) > len(probe.trajectories[0].points)  # slower
    assert probe.paths[1].header.frame_id == 'world'


def test_bad_scenario_publishes_nothing_and_stays_up(probe, tmp_path):
    data = scenario_to_dict(load_scenario(default_scenario_path()))
    data['waypoints'][2] = [0.9, 0.0, 0.3]  # out of reach
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(data))
    node = probe.start(scenario=str(bad))
    assert node.planned is None
    response = probe.replan(node)  # the node is up and still refuses
    assert not response.success
    assert 'waypoint 2 at (0.9, 0, 0.3) m is unreachable' in response.message
    data['waypoints'][2] = [0.28, -0.10, 0.30]
    bad.write_text(yaml.safe_dump(data))
    response = probe.replan(node)  # a later valid replan works
    assert response.success, response.message
    wait_for(lambda: probe.trajectories and probe.paths, timeout=5.0, what='taught_data and path')
    # Nothing came before it: the outputs are latched and in order, so a publication of
    # the bad scenario would have arrived first (a positive signal, not a sleep).
    assert len(probe.trajectories) == len(probe.paths) == 1
    assert node.planned is not None and len(probe.trajectories[0].points) == \
        len(node.planned.taught.positions)


def test_bad_override_at_start_up_is_refused_and_publishes_nothing(probe):
    # Like the other nodes: invalid start-up parameters raise (main() exits with
    # code 2, see the next test) instead of leaving a node that cannot plan.
    reason = r'period must be a finite number >= 0 \(0 = use the scenario file\), got -0\.002'
    with pytest.raises(PlannerConfigError, match=reason):
        probe.start(period=-0.002)
    node = probe.start(period=0.0)  # the same parameter corrected: plans and publishes
    assert node.planned is not None
    wait_for(lambda: probe.trajectories, timeout=5.0, what='taught_data')
    assert len(probe.trajectories) == 1          # the refused node published nothing


def test_bad_override_at_start_up_exits_with_code_2():
    from ff_bringup.pipeline import executable, ros_args

    try:
        exe = executable('trajectory_planner', 'node')
    except Exception as exc:  # not built, or no ament index: nothing to run
        pytest.skip(f'workspace not built/sourced: {exc}')
    proc = subprocess.run([exe, *ros_args({'max_speed': -1.0})], stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, timeout=60, check=False)
    assert proc.returncode == 2, proc.stdout
    expected = b'max_speed must be a finite number >= 0 (0 = use the scenario file), got -1.0'
    assert expected in proc.stdout
