"""ROS 2 node: plans the taught data once and publishes it, latched.

Topics (DESIGN.md section 3)
----------------------------
``taught_data`` : trajectory_msgs/JointTrajectory
    Every sample r[n] as one point, ``time_from_start = n T`` exactly.
``reference_path`` : nav_msgs/Path
    The Cartesian reference p[n] (one pose per sample) in ``frame_id``.

Service
-------
``~/replan`` : std_srvs/Trigger
    Plan again from the current parameters and republish.

Parameters
----------
``scenario`` (string, default ``''``)
    Scenario YAML file; empty = the installed ``paper_reference.yaml``.
``period`` (double, default 0.0)
    Sampling period T override, s; 0 = the scenario's.
``max_speed`` (double, default 0.0)
    End-effector speed limit override, m/s; 0 = the scenario's.
``frame_id`` (string, default ``'base_link'``)
    Frame of ``reference_path``.

All the mathematics is in the pure core (:mod:`trajectory_planner.planning`);
this file only wires parameters, topics and the service to it. On bad input
(unreadable scenario, unreachable waypoint, radius that does not fit,
non-positive limits or T, NaN) the node logs the error, publishes nothing and
stays up; a later valid ``~/replan`` works.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path as FsPath

import rclpy
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from .planning import TaughtData, plan
from .scenario import Scenario, default_scenario_path, load_scenario

__all__ = [
    'PlannerParameters',
    'TrajectoryPlannerNode',
    'taught_data_message',
    'reference_path_message',
    'main',
]

#: Latched QoS for both outputs. Reliable + transient_local with depth 1: the
#: taught data is produced once (or on replan) and must reach every consumer
#: whole, including a compensator that starts after the planner; the late
#: joiner receives the last trajectory from the publisher's history. Depth 1
#: because only the latest plan is valid.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


@dataclass(frozen=True)
class PlannerParameters:
    """The node's parameters, read in one place."""

    scenario: str
    period: float
    max_speed: float
    frame_id: str


def _period_ns(period: float) -> int:
    return int(round(period * 1e9))


def taught_data_message(data: TaughtData, stamp) -> JointTrajectory:
    """JointTrajectory with one point per sample.

    ``time_from_start`` of point n is ``n * T`` computed in integer
    nanoseconds (T rounded to 1 ns), so it is exact for T = 2 ms.
    """
    msg = JointTrajectory()
    msg.header = Header(stamp=stamp)
    msg.joint_names = list(data.joint_names)
    period_ns = _period_ns(data.period)
    points = []
    for n, row in enumerate(data.positions.tolist()):
        ns = n * period_ns
        point = JointTrajectoryPoint()
        point.positions = row
        point.time_from_start = Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        points.append(point)
    msg.points = points
    return msg


def reference_path_message(data: TaughtData, frame_id: str, stamp) -> Path:
    """nav_msgs/Path of the sampled Cartesian reference p[n] in `frame_id`.

    Each pose is stamped ``stamp + n T``; orientation is identity (the arm has
    no wrist).
    """
    msg = Path()
    msg.header = Header(stamp=stamp, frame_id=frame_id)
    period_ns = _period_ns(data.period)
    base_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
    poses = []
    for n, (x, y, z) in enumerate(data.cartesian.tolist()):
        ns = base_ns + n * period_ns
        pose = PoseStamped()
        pose.header.frame_id = frame_id
        pose.header.stamp.sec = ns // 1_000_000_000
        pose.header.stamp.nanosec = ns % 1_000_000_000
        position = pose.pose.position
        position.x, position.y, position.z = x, y, z
        pose.pose.orientation.w = 1.0
        poses.append(pose)
    msg.poses = poses
    return msg


def _check_override(name: str, value: float) -> str | None:
    if not math.isfinite(value) or value < 0.0:
        return f'{name} must be a finite number >= 0 (0 = use the scenario file), got {value!r}'
    return None


class TrajectoryPlannerNode(Node):
    """Plans the taught data at start-up and on ``~/replan``; publishes it latched.

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``parameter_overrides``,
        ``context``).
    """

    def __init__(self, **kwargs) -> None:
        super().__init__('trajectory_planner', **kwargs)
        self.declare_parameter(
            'scenario', '',
            ParameterDescriptor(description='Scenario YAML file; empty = installed paper_reference.yaml'),
        )
        self.declare_parameter(
            'period', 0.0,
            ParameterDescriptor(description='Sampling period T override in s; 0 = from the scenario'),
        )
        self.declare_parameter(
            'max_speed', 0.0,
            ParameterDescriptor(description='End-effector speed limit override in m/s; 0 = from the scenario'),
        )
        self.declare_parameter(
            'frame_id', 'base_link',
            ParameterDescriptor(description='Frame of reference_path'),
        )
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._taught_pub = self.create_publisher(JointTrajectory, 'taught_data', LATCHED_QOS)
        self._path_pub = self.create_publisher(Path, 'reference_path', LATCHED_QOS)
        self._replan_srv = self.create_service(Trigger, '~/replan', self._on_replan)
        #: The last successfully planned and published taught data, or None.
        self.taught_data: TaughtData | None = None
        self.replan()

    # -- parameters -------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            reason = None
            if p.name in ('period', 'max_speed'):
                if p.type_ not in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER):
                    reason = f'{p.name} must be a number, got {p.value!r}'
                else:
                    reason = _check_override(p.name, float(p.value))
            elif p.name == 'frame_id':
                if p.type_ != Parameter.Type.STRING or not p.value:
                    reason = f'frame_id must be a non-empty string, got {p.value!r}'
            elif p.name == 'scenario':
                if p.type_ != Parameter.Type.STRING:
                    reason = f'scenario must be a file path string, got {p.value!r}'
                elif p.value and not FsPath(p.value).is_file():
                    reason = f'scenario file {p.value!r} does not exist'
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def read_parameters(self) -> PlannerParameters:
        """Current parameter values."""
        get = self.get_parameter
        return PlannerParameters(
            scenario=str(get('scenario').value),
            period=float(get('period').value),
            max_speed=float(get('max_speed').value),
            frame_id=str(get('frame_id').value),
        )

    @staticmethod
    def build_scenario(params: PlannerParameters) -> Scenario:
        """Load the scenario file and apply the overrides (raises ValueError)."""
        for name in ('period', 'max_speed'):
            reason = _check_override(name, getattr(params, name))
            if reason is not None:
                raise ValueError(reason)
        scenario = load_scenario(params.scenario or default_scenario_path())
        changes = {}
        if params.period > 0.0:
            changes['period'] = params.period
        if params.max_speed > 0.0:
            changes['max_speed'] = params.max_speed
        return scenario.replace(**changes) if changes else scenario

    # -- planning ---------------------------------------------------------
    def replan(self) -> tuple[bool, str]:
        """Plan from the current parameters; publish on success.

        Returns
        -------
        ok : bool
            Whether a trajectory was planned and published.
        message : str
            One-line result or the error.
        """
        params = self.read_parameters()
        try:
            scenario = self.build_scenario(params)
            data = plan(scenario)
        except ValueError as exc:  # ScenarioError, KinematicsError, PathError, PlanningError
            message = f'planning failed, nothing published: {exc}'
            self.get_logger().error(message)
            return False, message
        stamp = self.get_clock().now().to_msg()
        self._taught_pub.publish(taught_data_message(data, stamp))
        self._path_pub.publish(reference_path_message(data, params.frame_id, stamp))
        self.taught_data = data
        self._log_summary(scenario, data)
        s = data.summary
        message = (
            f'published {s.n_samples} samples over {s.duration:.3f} s; dr_m = {s.dr_m:.4e} rad '
            f'on {data.joint_names[s.dr_m_joint]} at t = {s.dr_m_time:.3f} s'
        )
        return True, message

    def _log_summary(self, scenario: Scenario, data: TaughtData) -> None:
        s, lim = data.summary, scenario.limits
        g = scenario.geometry
        joints = ', '.join(data.joint_names)

        def triple(values) -> str:
            return '[' + ', '.join(f'{v:.3f}' for v in values) + ']'

        lines = [
            f"planned scenario '{scenario.name}' ({joints})",
            f'  arm        d1={g.shoulder_height:.3f} a2={g.upper_arm:.3f} a3={g.forearm:.3f} m, elbow {g.elbow}',
            f'  path       {scenario.waypoints.shape[0]} waypoints, radii {triple(scenario.radii * 1e3)} mm, '
            f'length {s.path_length:.4f} m',
            f'  samples    {s.n_samples} at T = {data.period * 1e3:.3f} ms, duration {s.duration:.3f} s',
            f'  dr_m       {s.dr_m:.4e} rad on {data.joint_names[s.dr_m_joint]} (index {s.dr_m_joint}) '
            f'at t = {s.dr_m_time:.3f} s',
            f'  limits     speed {lim.max_speed:.4f} m/s, qd {triple(lim.joint_velocity)} rad/s, '
            f'qdd {triple(lim.joint_acceleration)} rad/s^2',
            f'  peaks      speed {s.peak_speed:.4f} m/s, qd {triple(s.peak_joint_velocity)} rad/s, '
            f'qdd {triple(s.peak_joint_acceleration)} rad/s^2',
        ]
        self.get_logger().info('\n'.join(lines))

    def _on_replan(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.replan()
        return response


def main(args: list[str] | None = None) -> None:
    """Console script ``ros2 run trajectory_planner node``."""
    rclpy.init(args=args)
    node = None
    try:
        node = TrajectoryPlannerNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
