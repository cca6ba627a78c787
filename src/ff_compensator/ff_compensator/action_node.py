"""The node's input side: where a trajectory comes from, and the goal it may answer.

Three inputs lead to the same preparation (:func:`ff_compensator.prepare.prepare`)
and the same stream:

* ``taught_data`` (transient_local, the planner's) and ``~/joint_trajectory``
  (volatile, as a joint_trajectory_controller's topic): the serialized
  JointTrajectory, decoded into arrays on the worker thread (:func:`from_cdr`);
* ``~/follow_joint_trajectory``: a control_msgs FollowJointTrajectory goal,
  answered through its :class:`GoalRun`.

A :class:`Request` carries what is needed to build the taught data once the
current configuration is known, the trajectory's header.stamp and the goal's
tolerances; a :class:`Run` is a request once prepared.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from ff_common.cdr import CdrError, peek_stamp
from ff_common.ros import ExecutorCalls, ns_from_stamp
from ff_common.taught import TaughtData, TrajectoryError, from_cdr, from_joint_trajectory
from numpy.typing import NDArray

from .config import CompensatorConfig
from .goal import (INVALID_GOAL, INVALID_JOINTS, GoalError, Tolerance, Tolerances,
                   command_order)
from .model_watch import ModelWatch
from .prepare import Prepared

__all__ = ['GoalRun', 'Request', 'Run', 'cdr_request', 'goal_request', 'check_joints',
           'SUCCEEDED', 'ABORTED', 'CANCELED']

SUCCEEDED, ABORTED, CANCELED = 'succeeded', 'aborted', 'canceled'


class GoalRun:
    """One accepted FollowJointTrajectory goal: its handle and how it ends.

    The node's ``async`` execute callback awaits :attr:`future`; :meth:`finish`,
    callable from any thread and effective once, sets it on the executor's
    thread through ``calls`` (with the status and the Result to return).
    """

    def __init__(self, handle: Any, calls: ExecutorCalls, result_type: Any) -> None:
        from rclpy.task import Future

        self.handle = handle
        self.future = Future()
        self.cancel_requested = False
        self._calls = calls
        self._result_type = result_type
        self._lock = threading.Lock()
        self._done = False

    @property
    def done(self) -> bool:
        """True once :meth:`finish` was called."""
        return self._done

    def finish(self, status: str, code: int, text: str) -> bool:
        """End the goal with ``status`` (SUCCEEDED, ABORTED, CANCELED), error_code
        ``code`` and error_string ``text``; False if it had ended already."""
        with self._lock:
            if self._done:
                return False
            self._done = True
        result = self._result_type(error_code=code, error_string=text)
        future = self.future
        self._calls.post(lambda: future.set_result((status, result)))
        return True


@dataclass
class Request:
    """A trajectory to prepare: its source, how to build it, its stamp and its goal."""

    source: str
    build: Callable[[CompensatorConfig], TaughtData]
    names: tuple[str, ...]
    stamp_ns: int = 0
    goal: GoalRun | None = None
    path_tolerance: Sequence[Tolerance] = ()
    goal_tolerance: Sequence[Tolerance] = ()
    goal_time: float = 0.0


@dataclass
class Run:
    """A prepared request: the selection, the tolerances, the start delay [s] and the
    command topic's column order (None: no command topic)."""

    request: Request
    prep: Prepared
    tolerances: Tolerances
    delay: float
    order: NDArray[np.intp] | None = None
    #: The predicted response the watchdog compares the robot with (None: not watched).
    model: ModelWatch | None = None


def check_joints(names: Sequence[str], cfg: CompensatorConfig) -> None:
    """Raise GoalError(INVALID_JOINTS) unless ``names`` are the configured joints
    (``joint_names``, and ``command_joints`` when set), in any order."""
    if not names:
        raise GoalError(INVALID_GOAL, 'joint_names is empty')
    if cfg.joint_names and sorted(names) != sorted(cfg.joint_names):
        raise GoalError(INVALID_JOINTS, (
            f'joint_names {list(names)} do not match the configured joints '
            f'{list(cfg.joint_names)}: unknown {[n for n in names if n not in cfg.joint_names]}'
            f', missing {[n for n in cfg.joint_names if n not in names]}'))
    if cfg.command_joints:
        command_order(cfg.command_joints, names)


def cdr_request(source: str, data: bytes) -> Request:
    """A request for a serialized JointTrajectory (taught_data or ~/joint_trajectory).

    Raises
    ------
    TrajectoryError
        The header cannot be read.
    """
    from ff_common.cdr import peek_point_count

    try:
        names, _ = peek_point_count(data)
        stamp = peek_stamp(data)
    except CdrError as exc:
        raise TrajectoryError(str(exc)) from None

    def build(cfg: CompensatorConfig) -> TaughtData:
        return from_cdr(data, cfg.period, expected_joints=cfg.joint_names,
                        max_samples=cfg.max_samples)

    # taught_data is latched: its stamp says when it was planned, and a compensator
    # that joins late receives it long after, so it starts on receipt. The stamp is
    # a start time (as a JTC reads it) on ~/joint_trajectory only.
    return Request(source, build, tuple(names), stamp_ns=0 if source == 'taught_data' else stamp)


def _entries(tolerances: Sequence[Any]) -> tuple[Tolerance, ...]:
    return tuple(Tolerance(str(t.name), float(t.position), float(t.velocity),
                           float(t.acceleration)) for t in tolerances)


def goal_request(goal: Any, run: GoalRun) -> Request:
    """A request for a FollowJointTrajectory goal.

    Raises
    ------
    GoalError
        INVALID_GOAL for a multi-DOF trajectory or component tolerances (not
        supported by a joint-space compensator).
    """
    multi = goal.multi_dof_trajectory
    if multi.joint_names or multi.points:
        raise GoalError(INVALID_GOAL, f'multi_dof_trajectory is not supported (joints '
                        f'{list(multi.joint_names)}); send joint trajectories only')
    for name in ('component_path_tolerance', 'component_goal_tolerance'):
        if getattr(goal, name):
            raise GoalError(INVALID_GOAL, f'{name} is not supported (multi-DOF joints only)')
    traj = goal.trajectory

    def build(cfg: CompensatorConfig) -> TaughtData:
        return from_joint_trajectory(traj, cfg.period, expected_joints=cfg.joint_names,
                                     max_samples=cfg.max_samples)

    gtt = goal.goal_time_tolerance
    return Request('follow_joint_trajectory', build, tuple(traj.joint_names),
                   stamp_ns=ns_from_stamp(traj.header.stamp), goal=run,
                   path_tolerance=_entries(goal.path_tolerance),
                   goal_tolerance=_entries(goal.goal_tolerance),
                   goal_time=float(gtt.sec) + 1e-9 * float(gtt.nanosec))
