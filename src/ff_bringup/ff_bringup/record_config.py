"""Configuration of the recorder (``ros2 run ff_bringup record``): one frozen dataclass,
one validator (no rclpy).

The recorder node declares one ROS parameter per field
(:func:`ff_common.ros.declare_config`), reads them into
:class:`RecorderConfig` and runs :func:`validate` at start-up and on every
parameter change, so a value is rejected with the same reason wherever it
comes from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .bag import DEFAULT_TOPICS

__all__ = ['MAX_BATCH_PERIOD', 'RECORD_DEPTH', 'CLOSE_RESERVE', 'PIPELINE_NODES',
           'RecorderConfig', 'RecorderConfigError', 'validate']

#: Depth of every recorded topic's subscription queue (keep-last; deeper if a publisher
#: offers more): 5 s of a 500 Hz topic, so a recorder whose executor stalls for 3 s (a
#: loaded machine, a stopped process that is resumed) still finds every message in the
#: queue, with 1.7 times that as margin (issue 18).
RECORD_DEPTH = 2500

#: Disk space [bytes] the recorder holds from the start for closing the bag: on ENOSPC it
#: frees it and writes the chunk that failed, the summary and metadata.yaml (4 MiB: two
#: chunks of at most 1 MiB, the metadata twice; the reserve grows with the summary).
CLOSE_RESERVE = 4 * 2**20

#: The longest batch_period [s]: the subscriptions' queues (RECORD_DEPTH) must hold a
#: batch of a 500 Hz topic with room for a stall of the executor.
MAX_BATCH_PERIOD = 0.5

#: Nodes whose parameters the recorder stores in the bag by default.
PIPELINE_NODES = ('trajectory_planner', 'ff_compensator', 'servo_sim')


class RecorderConfigError(ValueError):
    """A recorder parameter has an invalid value; the message names both."""


@dataclass(frozen=True)
class RecorderConfig:
    """Recorder settings (the README's ``ff_bringup record`` table).

    Attributes
    ----------
    output : str
        Bag directory to create; empty = ``$FF_BAGS_DIR`` (default ``bags``)
        / ``run_<UTC time>`` (:func:`ff_bringup.bag.default_bag_path`).
    topics : tuple of str
        Topics to record (a leading ``/`` is added where missing); default
        :data:`ff_bringup.bag.DEFAULT_TOPICS`.
    nodes : tuple of str
        Nodes whose parameters are stored in the bag's ``custom_data``.
    flush_period : float
        Close and flush the open MCAP chunk this often, in s (> 0): bounds
        what a SIGKILL loses.
    batch_period : float
        Take the received messages from the subscriptions and write them to the
        bag this often, in s (> 0, at most :data:`MAX_BATCH_PERIOD`). Between
        batches they wait in the subscriptions' queues (depth
        :data:`RECORD_DEPTH`), each with its receive time, which is its log time.
    """

    output: str = ''
    topics: tuple[str, ...] = DEFAULT_TOPICS
    nodes: tuple[str, ...] = PIPELINE_NODES
    flush_period: float = 1.0
    batch_period: float = 0.05

    @property
    def topic_names(self) -> list[str]:
        """``topics`` as absolute names, in order."""
        return [t if t.startswith('/') else '/' + t for t in self.topics]


def _names(field: str, value: Any, *, at_least_one: bool) -> str | None:
    items = list(value) if isinstance(value, (tuple, list)) else None
    if items is None or not all(isinstance(n, str) and n.strip('/') for n in items):
        return f'{field} must be a list of non-empty names, got {value!r}'
    if len(set(items)) != len(items):
        return f'{field} must not repeat a name, got {items!r}'
    if at_least_one and not items:
        return f'{field} must name at least one, got {items!r}'
    return None


def validate(cfg: RecorderConfig) -> RecorderConfig:
    """Return ``cfg``, or raise :class:`RecorderConfigError` naming each bad field and value.

    Raises
    ------
    RecorderConfigError
        E.g. ``flush_period must be a finite number > 0 s, got -1.0``; every
        bad field is listed, separated by ``; ``.

    Examples
    --------
    >>> validate(RecorderConfig(flush_period=0.5)).flush_period
    0.5
    """
    problems = []
    if not isinstance(cfg.output, str):
        problems.append(f'output must be a string (a directory), got {cfg.output!r}')
    problems.append(_names('topics', cfg.topics, at_least_one=True))
    problems.append(_names('nodes', cfg.nodes, at_least_one=False))
    period = cfg.flush_period
    if isinstance(period, bool) or not isinstance(period, (int, float)) \
            or not math.isfinite(period) or period <= 0:
        problems.append(f'flush_period must be a finite number > 0 s, got {period!r}')
    batch = cfg.batch_period
    if isinstance(batch, bool) or not isinstance(batch, (int, float)) \
            or not math.isfinite(batch) or not 0 < batch <= MAX_BATCH_PERIOD:
        problems.append(f'batch_period must be a number in (0, {MAX_BATCH_PERIOD}] s, '
                        f'got {batch!r}')
    found = [p for p in problems if p]
    if found:
        raise RecorderConfigError('; '.join(found))
    return cfg
