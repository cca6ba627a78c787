"""Command-line helpers shared by every ff_bringup command (no rclpy import).

``ros2 run`` and launch may append ROS arguments (``--ros-args ... [--]``) to
any executable's command line. Every command of ff_bringup (``replay``,
``report``, ``recover``, ``table1``, ``demo``) separates them from its own
arguments with :func:`split_ros_args` (or drops them with
:func:`strip_ros_args`) before argparse sees the line.

Not ``rclpy.utilities.remove_ros_args``: rcl also takes any bare
``FROM:=TO`` outside the ``--ros-args`` sections for a (deprecated) remap
rule, so it would swallow the value of ``replay --remap FROM:=TO`` and apply
it to every topic of the node besides; and it needs rclpy, which ``report``
and ``recover`` do not load.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

__all__ = ['ROS_ARGS', 'ROS_ARGS_END', 'split_ros_args', 'strip_ros_args', 'command_line']

#: Opens a section of ROS arguments.
ROS_ARGS = '--ros-args'
#: Closes a section of ROS arguments (optional at the end of the line).
ROS_ARGS_END = '--'


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split a command line into (our arguments, ROS arguments).

    Parameters
    ----------
    argv : sequence of str
        The command line without the program name.

    Returns
    -------
    own : list of str
        Everything outside the ``--ros-args ... [--]`` sections, in order.
    ros : list of str
        Those sections, each with its ``--ros-args`` and closing ``--``, in
        order: what ``rclpy.init(args=...)`` takes.

    Examples
    --------
    >>> split_ros_args(['b', '--remap', 'a:=c', '--ros-args', '-r', 'x:=y', '--', '--loop'])
    (['b', '--remap', 'a:=c', '--loop'], ['--ros-args', '-r', 'x:=y', '--'])
    """
    own: list[str] = []
    ros: list[str] = []
    in_ros = False
    for arg in argv:
        if arg == ROS_ARGS:
            in_ros = True
            ros.append(arg)
        elif in_ros and arg == ROS_ARGS_END:
            in_ros = False
            ros.append(arg)
        else:
            (ros if in_ros else own).append(arg)
    return own, ros


def strip_ros_args(argv: Sequence[str]) -> list[str]:
    """Our arguments of a command line: :func:`split_ros_args` without the ROS ones.

    Examples
    --------
    >>> strip_ros_args(['bag', '--ros-args', '-p', 'x:=1'])
    ['bag']
    """
    return split_ros_args(argv)[0]


def command_line(argv: Sequence[str] | None) -> list[str]:
    """``argv`` as a list, or ``sys.argv[1:]`` when None (what every ``main`` receives)."""
    return list(sys.argv[1:] if argv is None else argv)
