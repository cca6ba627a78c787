"""rosbag2 bags of the pipeline: the one place that knows their layout.

Bags are written and read with the ``rosbags`` library in rosbag2's own
layout (``metadata.yaml`` + one ``.mcap`` file, metadata version 9, the
Jazzy typestore), so ``ros2 bag info|play`` and MCAP viewers read them.

Conventions of a pipeline bag:

* Topics (default names; the recorder records whatever it is told):
  ``/taught_data`` (trajectory_msgs/JointTrajectory), ``/reference_path``
  (nav_msgs/Path), ``/modified_taught_data``, ``/joint_states``,
  ``/control_input`` (sensor_msgs/JointState, w in the velocity field),
  ``/diagnostics`` and ``/parameter_events``. A cell run (no planner) has
  ``/ff_compensator/accepted`` (trajectory_msgs/JointTrajectory: the r[n] the
  compensator accepted, whatever its input) in place of ``/taught_data``, and
  the forward controller's ``/forward_position_controller/commands``.
* ``custom_data`` in metadata.yaml holds the run's configuration:
  ``ff_pipeline.parameters`` (JSON: node name -> parameter -> value),
  ``ff_pipeline.selection`` (JSON: the compensator's last selection summary),
  ``ff_pipeline.scenario`` (the planner's scenario file, YAML text) and
  ``ff_pipeline.recorder`` (JSON: recorder version and settings) and
  ``ff_pipeline.lost`` (JSON: topic -> messages the recorder lost) and
  ``ff_pipeline.gaps`` (JSON: topic -> [[log time [ns] of the message after a
  gap, messages lost in it], ...]), see docs/bags.md; both absent in bags
  recorded before the recorder counted.
* MCAP chunks are zstd-compressed, and the bags we write carry every MCAP CRC
  (:mod:`ff_bringup.mcap_file`, which also checks them before a bag is read).

This module imports no rclpy (:func:`message_class` imports a message
package, e.g. ``sensor_msgs.msg``, which does not load rclpy either).
"""

from __future__ import annotations

import functools
import importlib
import os
import re
import time
from pathlib import Path
from typing import Any

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.typesys import Stores, get_typestore

__all__ = ['TYPESTORE', 'DEFAULT_TOPICS', 'ACCEPTED_TOPIC', 'CUSTOM_KEYS', 'qos_from_rclpy',
           'BagError', 'default_bag_path', 'message_class']

#: Jazzy's message definitions (rosbag2 metadata version 9 stores their RIHS01 hashes).
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

DEFAULT_TOPICS = ('/taught_data', '/reference_path', '/modified_taught_data',
                  '/joint_states', '/control_input', '/diagnostics', '/parameter_events')

#: The compensator's accepted trajectory (reliable, transient_local): r of a run without
#: a planner, e.g. a goal sent to its action.
ACCEPTED_TOPIC = '/ff_compensator/accepted'

CUSTOM_KEYS = {
    'parameters': 'ff_pipeline.parameters',
    'selection': 'ff_pipeline.selection',
    'scenario': 'ff_pipeline.scenario',
    'recorder': 'ff_pipeline.recorder',
    'lost': 'ff_pipeline.lost',
    'gaps': 'ff_pipeline.gaps',
}

_INFINITE_NS = 0x7FFF_FFFF_FFFF_FFFF


class BagError(RuntimeError):
    """A bag cannot be opened or read; the message names the path and the cause."""


def default_bag_path(prefix: str = 'run') -> str:
    """``$FF_BAGS_DIR`` (default ``./bags``) / ``<prefix>_<UTC timestamp>``."""
    base = os.environ.get('FF_BAGS_DIR', 'bags')
    return str(Path(base) / time.strftime(f'{prefix}_%Y%m%d_%H%M%S', time.gmtime()))


def message_class(msgtype: str) -> Any:
    """The installed Python class of a ROS message type, e.g. ``'sensor_msgs/msg/JointState'``.

    Parameters
    ----------
    msgtype : str
        ``package/msg/Name`` (or ``package/srv/Name``), as rosbag2 stores it.

    Returns
    -------
    type
        The generated message class (what ``create_publisher`` and
        ``create_subscription`` take).

    Raises
    ------
    ValueError
        ``msgtype`` is not of the form ``package/kind/Name``, or ``package`` is not an
        installed interface package.
    ImportError, AttributeError
        The message package is not installed, or has no such type.

    Notes
    -----
    The type string comes from the graph or from a bag, so nothing else is imported:
    ``package`` must be registered in the ament index as an interface package
    (resource type ``rosidl_interfaces``, what every message package installs), ``kind``
    one of msg, srv or action, and ``Name`` a type name (a capital letter first).

    Examples
    --------
    >>> message_class('std_msgs/msg/String').__name__
    'String'
    """
    parts = msgtype.split('/')
    if len(parts) != 3 or not all(parts):
        msg = f'msgtype must be package/kind/Name, got {msgtype!r}'
        raise ValueError(msg)
    pkg, kind, name = parts
    if kind not in ('msg', 'srv', 'action') or not re.fullmatch(r'[A-Z][A-Za-z0-9_]*', name):
        msg = f'msgtype must be package/(msg|srv|action)/Name, got {msgtype!r}'
        raise ValueError(msg)
    if pkg not in _interface_packages():
        msg = (f'msgtype {msgtype!r}: {pkg!r} is not an installed interface package '
               f'(ament index, rosidl_interfaces)')
        raise ValueError(msg)
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


@functools.lru_cache(maxsize=1)
def _interface_packages() -> frozenset[str]:
    """Every package the ament index lists as an interface (message) package."""
    from ament_index_python import get_resources

    return frozenset(get_resources('rosidl_interfaces'))


def _qos_time(duration: Any) -> QosTime:
    ns = int(getattr(duration, 'nanoseconds', 0))
    if ns <= 0 or ns >= _INFINITE_NS:
        # rosbag2 writes "infinite" (and the unset default) as this pair.
        ns = _INFINITE_NS if ns >= _INFINITE_NS else 0
    return QosTime(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def qos_from_rclpy(profile: Any) -> Qos:
    """Convert an rclpy QoSProfile (as offered by a publisher) to a rosbags Qos.

    rmw's enum values are the ones rosbags uses, so the conversion is by value.
    """
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_qos_time(profile.deadline),
        lifespan=_qos_time(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )
