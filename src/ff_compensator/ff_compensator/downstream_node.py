"""``output: trajectory``: the modified trajectory as one goal to a joint_trajectory_controller.

For cells where a Python process should not own the 2 ms clock, the compensator
sends the whole modified trajectory u[n] (a point every T, positions only: a
JTC interpolates linearly between them, exact on the T grid) as one
control_msgs/FollowJointTrajectory goal to ``controller_action``, whose
real-time loop then executes it. The compensator relays:

* feedback: the controller's ``actual`` positions, with ``desired`` the taught
  reference r at the controller's progress (its ``desired.time_from_start``)
  and ``error = r - actual``; the path tolerance is checked on it;
* the result: the controller's failure is the goal's failure (its code and
  text); its success is followed by the compensator's own goal-tolerance check
  on ``joint_states``;
* a stop (cancel, a path violation, ``~/stop``, deactivation): not the
  controller's cancel, which freezes the command where it is, but a
  preempting goal that continues the commands a little ahead of the
  controller's progress and then brakes (:func:`ff_compensator.stopping.plan_stop`):
  the same controlled stop a streamed trajectory ends with.

The downstream goal carries no tolerances: a JTC would compare them to
u - y, and u deliberately leads y; the compensator checks r - y itself.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Duration
from numpy.typing import NDArray
from rclpy.action import ActionClient
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from control_msgs.action import FollowJointTrajectory

__all__ = ['Downstream', 'Forwarded', 'LEAD', 'trajectory_points']

#: A stop goal continues the original commands this many samples past the
#: controller's last reported progress (0.1 s at 2 ms: a feedback period and
#: the goal's transit), then brakes.
LEAD = 50


def _duration(ns: int) -> Duration:
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def trajectory_points(names: tuple[str, ...], rows: NDArray[np.float64],
                      period: float, first: int = 1) -> JointTrajectory:
    """A JointTrajectory of ``rows`` (M, J) [rad], point k at (k + first) T [s], stamp 0.

    With ``first`` > 0 a JTC moves from its current state to point 0 over
    ``first`` T (it interpolates from where it is to the first point).
    """
    step = round(period * 1e9)
    msg = JointTrajectory(joint_names=list(names))
    msg.points = [JointTrajectoryPoint(positions=row, time_from_start=_duration((k + first) * step))
                  for k, row in enumerate(rows.tolist())]
    return msg


@dataclass
class Forwarded:
    """The goal sent downstream for one run, and how far the controller has got."""

    names: tuple[str, ...]
    rows: NDArray[np.float64]
    period: float
    handle: Any = None
    sent_ns: int = 0
    progress: int = 0               # the controller's last reported sample
    progress_ns: int = 0            # when it was there [ns, system clock]
    stopping: bool = False
    stop_reason: str = ''
    stop_refused: bool = False      # the controller refused the stop goal: canceled instead
    finished: bool = False
    lost_at: float = 0.0            # when the watchdog found the robot lost [s, monotonic]

    def sample_now(self, now_ns: int) -> int:
        """The sample the controller is at ``now_ns`` [ns, system clock], from its last
        feedback (or from the goal's sending, before any)."""
        base, at = (self.progress, self.progress_ns) if self.progress_ns else (0, self.sent_ns)
        return min(base + int((now_ns - at) * 1e-9 / self.period), int(self.rows.shape[0]) - 1)

    def update(self, time_from_start_ns: int, stamp_ns: int) -> None:
        """The controller reported sample time ``time_from_start_ns`` at ``stamp_ns``
        (its feedback's header.stamp, as a JTC stamps it; 0: now)."""
        self.progress = round(time_from_start_ns * 1e-9 / self.period)
        self.progress_ns = stamp_ns or time.time_ns()


class Downstream:
    """The action client of ``output: trajectory`` (one goal at a time).

    Parameters
    ----------
    node : rclpy.node.Node
        The compensator; callbacks run on its executor.
    action : str
        The controller's FollowJointTrajectory action, e.g.
        ``/joint_trajectory_controller/follow_joint_trajectory``.
    """

    def __init__(self, node: Any, action: str) -> None:
        self.node = node
        self.action = action
        self.client = ActionClient(node, FollowJointTrajectory, action)
        self.current: Forwarded | None = None

    def ready(self) -> bool:
        """True if the controller's action server is there."""
        return bool(self.client.server_is_ready())

    def send(self, fwd: Forwarded, on_feedback: Callable[[Forwarded, Any], None],
             on_result: Callable[[Forwarded, int, int, str], None]) -> None:
        """Send ``fwd.rows`` as one goal (on the executor's thread).

        ``on_feedback(fwd, feedback)`` for each controller feedback;
        ``on_result(fwd, status, error_code, error_string)`` once the goal ends
        (status from action_msgs/GoalStatus; a goal the controller rejects ends
        with STATUS_ABORTED and error_code INVALID_GOAL).
        """
        self.current = fwd
        goal = FollowJointTrajectory.Goal(
            trajectory=trajectory_points(fwd.names, fwd.rows, fwd.period, first=0))
        fwd.sent_ns = time.time_ns()
        future = self.client.send_goal_async(
            goal, feedback_callback=lambda m: on_feedback(fwd, m.feedback))
        future.add_done_callback(lambda f: self._accepted(fwd, f, False, on_result))

    def stop(self, fwd: Forwarded, tail: NDArray[np.float64], lead: int,
             on_result: Callable[[Forwarded, int, int, str], None]) -> None:
        """Preempt ``fwd`` with ``tail`` (a command ``lead`` samples ahead of the
        controller, then the stop), its first point ``lead`` T after the controller
        receives it: the controller joins it from where it is."""
        fwd.stopping = True
        goal = FollowJointTrajectory.Goal(
            trajectory=trajectory_points(fwd.names, tail, fwd.period, first=lead))
        future = self.client.send_goal_async(goal)
        future.add_done_callback(lambda f: self._accepted(fwd, f, True, on_result))

    def _accepted(self, fwd: Forwarded, future: Any, is_stop: bool,
                  on_result: Callable[[Forwarded, int, int, str], None]) -> None:
        from action_msgs.msg import GoalStatus

        handle = future.result()
        if (handle is None or not handle.accepted) and is_stop and fwd.handle is not None:
            # Last resort: the controller's own cancel (a JTC holds where it is). The
            # original goal's end then ends the run.
            fwd.stop_refused = True
            fwd.handle.cancel_goal_async()
            return
        if handle is None or not handle.accepted:
            on_result(fwd, GoalStatus.STATUS_ABORTED, FollowJointTrajectory.Result.INVALID_GOAL,
                      f'{self.action} rejected the {"stop" if is_stop else "trajectory"} goal')
            return
        if not is_stop:
            fwd.handle = handle
        handle.get_result_async().add_done_callback(
            lambda f: self._done(fwd, f.result(), is_stop, on_result))

    @staticmethod
    def _done(fwd: Forwarded, wrapped: Any, is_stop: bool,
              on_result: Callable[[Forwarded, int, int, str], None]) -> None:
        if fwd.stopping and not is_stop and not fwd.stop_refused:
            return                       # preempted by our own stop goal: its result counts
        result = wrapped.result
        on_result(fwd, int(wrapped.status), int(result.error_code), str(result.error_string))
