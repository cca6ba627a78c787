"""``ros2 run ff_bringup send_goal``: send the reference scenario as a MoveIt-like goal.

Plans the scenario's taught data (the planner's own functions, no planner
node), thins it to ``--points`` uneven points with velocities and
accelerations (:func:`ff_bringup.goal_points.sparse_goal`), sends it as a
control_msgs/FollowJointTrajectory goal to ``--action`` and prints the
feedback rate and the result. Exit code 0 only when the goal SUCCEEDED with
error_code SUCCESSFUL; 1 otherwise; 2 for bad arguments.

Importing this module loads no rclpy: the action client is
:mod:`ff_bringup.goal_client_node`, imported when the goal is sent.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from .cli import command_line, split_ros_args
from .goal_points import reference_taught, shuffled, sparse_goal

__all__ = ['main', 'DEFAULT_ACTION']

#: The compensator's action (docs/cell.md; MoveIt: controller ff_compensator,
#: action_ns follow_joint_trajectory).
DEFAULT_ACTION = '/ff_compensator/follow_joint_trajectory'


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog='ros2 run ff_bringup send_goal',
        description='Send the planner scenario\'s taught data, thinned to a few uneven points '
                    'with velocities and accelerations (as MoveIt sends them), as one '
                    'control_msgs/FollowJointTrajectory goal; print the feedback rate and the '
                    'result. Exit code 0 only if the goal SUCCEEDED.')
    parser.add_argument('--action', default=DEFAULT_ACTION,
                        help=f'FollowJointTrajectory action to send to (default {DEFAULT_ACTION})')
    parser.add_argument('--points', type=int, default=20, metavar='K',
                        help='points of the goal, at equal steps of joint-space path length, '
                             'first and last sample included (default 20)')
    parser.add_argument('--scenario', default='',
                        help='planner scenario YAML (default: the paper reference scenario)')
    parser.add_argument('--shuffle-joints', action='store_true',
                        help='name the joints in another order than the scenario\'s (rotated '
                             'by one), as a client that does not know the controller\'s order')
    parser.add_argument('--server-timeout', type=float, default=30.0, metavar='S',
                        help='seconds to wait for the action server and for it to accept the '
                             'goal (default 30)')
    parser.add_argument('--result-timeout', type=float, default=120.0, metavar='S',
                        help='seconds to wait for the result once accepted; then the goal is '
                             'cancelled (default 120)')
    args = parser.parse_args(argv)
    if args.points < 2:
        parser.error(f'--points must be at least 2, got {args.points}')
    for name in ('server_timeout', 'result_timeout'):
        if not getattr(args, name) > 0:
            parser.error(f'--{name.replace("_", "-")} must be > 0, got {getattr(args, name)}')
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run ff_bringup send_goal``."""
    own, ros = split_ros_args(command_line(argv))
    args = _parse(own)
    try:
        taught = reference_taught(args.scenario)
        order = shuffled(taught.joint_names) if args.shuffle_joints else None
        points = sparse_goal(taught, min(args.points, taught.n_samples), joint_order=order)
    except ValueError as exc:       # a bad scenario: one line, no traceback
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(f'sending {len(points.times)} points over {points.duration:.3f} s (joints '
          f'{", ".join(points.joint_names)}) to {args.action}', flush=True)
    from .goal_client_node import send

    try:
        outcome = send(points, args.action, server_timeout=args.server_timeout,
                       result_timeout=args.result_timeout, args=['send_goal', *ros],
                       say=lambda line: print(line, flush=True))
    except KeyboardInterrupt:
        print('result: INTERRUPTED', flush=True)
        return 1
    for line in outcome.lines():
        print(line, flush=True)
    return 0 if outcome.succeeded else 1


if __name__ == '__main__':
    sys.exit(main())
