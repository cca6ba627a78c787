"""The controller's own joint order, where it says it: ``command_joints`` against it.

A ros2_control forward_command_controller (``forward_position_controller``) takes a
``std_msgs/Float64MultiArray`` whose data are in the order of its ``joints``
parameter, on ``/<controller>/commands``; the controller is a node of that name, so
its parameters are at ``/<controller>/get_parameters``. Before the first command the
compensator asks it and refuses a trajectory whose ``command_joints`` are not the
controller's ``joints`` in the same order: the commands would drive the wrong joints
(the wrong order once moved a joint 0.865 rad before anything else noticed). A
controller that does not answer (no such node, as with servo_sim's stand-in, or
another controller type) is not checked; the model watchdog still is.

The node-facing half (:class:`ControllerJoints`) is a thin wrapper of one rclpy
client; :func:`controller_node` and :func:`joints_problem` are plain functions.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

from rcl_interfaces.srv import GetParameters

__all__ = ['ControllerJoints', 'controller_node', 'joints_problem']

#: How long the worker waits for the controller's answer [s] once its service exists.
ANSWER_WAIT = 2.0


def controller_node(command_topic: str) -> str:
    """The node that owns ``command_topic`` (its namespace), '' for a top-level topic.

    Examples
    --------
    >>> controller_node('/forward_position_controller/commands')
    '/forward_position_controller'
    >>> controller_node('commands')
    ''
    """
    topic = '/' + command_topic.lstrip('/') if command_topic else ''
    head, _, _ = topic.rpartition('/')
    return head


def joints_problem(command_joints: Sequence[str], controller_joints: Sequence[str],
                   controller: str) -> str:
    """'' when the two lists are equal (order included), else why not, naming both.

    Examples
    --------
    >>> joints_problem(['a', 'b'], ['a', 'b'], '/fpc')
    ''
    >>> joints_problem(['b', 'a'], ['a', 'b'], '/fpc')[:60]
    "command_joints ['b', 'a'] are not /fpc's joints ['a', 'b'] ("
    """
    ours, theirs = list(command_joints), list(controller_joints)
    if ours == theirs:
        return ''
    why = ('the same joints in another order' if sorted(ours) == sorted(theirs)
           else 'other joints')
    return (f"command_joints {ours} are not {controller}'s joints {theirs} ({why}): its "
            f'commands would drive the wrong joints')


class ControllerJoints:
    """Asks the controller behind ``command_topic`` for its ``joints`` parameter.

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose executor serves the client (it must be spinning).
    command_topic : str
        The topic the controller takes its commands on.
    """

    def __init__(self, node: Any, command_topic: str) -> None:
        self.controller = controller_node(command_topic)
        self._client = (node.create_client(GetParameters, f'{self.controller}/get_parameters')
                        if self.controller else None)

    def joints(self, wait: float = ANSWER_WAIT) -> list[str] | None:
        """The controller's ``joints`` (any thread but the executor's), or None when it
        does not say: no such service, no answer within ``wait`` s, no such parameter."""
        client = self._client
        if client is None or not client.service_is_ready():
            return None
        done = threading.Event()
        future = client.call_async(GetParameters.Request(names=['joints']))
        future.add_done_callback(lambda _: done.set())
        if not done.wait(wait) or future.result() is None:
            return None
        values = future.result().values
        if len(values) != 1 or not values[0].string_array_value:
            return None
        return list(values[0].string_array_value)

    def check(self, command_joints: Sequence[str], wait: float = ANSWER_WAIT) -> str:
        """'' when the controller agrees with ``command_joints`` or does not say."""
        theirs = self.joints(wait)
        return '' if theirs is None else joints_problem(command_joints, theirs,
                                                        self.controller)
