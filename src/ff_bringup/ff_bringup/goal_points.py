"""A MoveIt-like FollowJointTrajectory goal from dense taught data (no rclpy).

MoveIt sends a controller a few dozen waypoints at uneven times, each with
positions, velocities and accelerations; the planner's taught data is a
sample every T. :func:`sparse_goal` thins the one into the other:

* ``k`` samples (default 20), the first and the last among them, chosen at
  equal steps of the joint-space path length ``sum_n |r[n] - r[n-1]|``, so
  their times are uneven: far apart where the arm moves slowly (near the
  start and the end), close where it moves fast, as a time-parameterized
  MoveIt path is;
* positions are the dense samples themselves; velocities and accelerations
  are central differences of the dense data, ``(r[n+1] - r[n-1]) / 2T`` and
  ``(r[n+1] - 2 r[n] + r[n-1]) / T^2``, with the data held at its first and
  last sample beyond its ends (the arm is at rest before and after it);
* the columns in ``joint_order`` (e.g. :func:`shuffled`, an order other
  than the controller's, which a controller must map by name).

:class:`GoalOutcome` names the result the way a user reads it: the goal
status and control_msgs' ``error_code`` by name, and the feedback rate.
``ros2 run ff_bringup send_goal`` (:mod:`ff_bringup.send_goal`) sends the
goal through :mod:`ff_bringup.goal_client_node`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from ff_common.taught import TaughtData
from numpy.typing import NDArray

__all__ = ['GoalPoints', 'GoalOutcome', 'sparse_goal', 'shuffled', 'reference_taught',
           'ERROR_CODES', 'GOAL_STATUS', 'error_code_name']

#: control_msgs/action/FollowJointTrajectory Result.error_code values by name.
ERROR_CODES = {0: 'SUCCESSFUL', -1: 'INVALID_GOAL', -2: 'INVALID_JOINTS',
               -3: 'OLD_HEADER_TIMESTAMP', -4: 'PATH_TOLERANCE_VIOLATED',
               -5: 'GOAL_TOLERANCE_VIOLATED'}
#: action_msgs/msg/GoalStatus status values by name.
GOAL_STATUS = {0: 'UNKNOWN', 1: 'ACCEPTED', 2: 'EXECUTING', 3: 'CANCELING', 4: 'SUCCEEDED',
               5: 'CANCELED', 6: 'ABORTED'}


def error_code_name(code: int) -> str:
    """control_msgs' name of a FollowJointTrajectory ``error_code``.

    Examples
    --------
    >>> error_code_name(-4), error_code_name(7)
    ('PATH_TOLERANCE_VIOLATED', 'UNKNOWN_ERROR_CODE')
    """
    return ERROR_CODES.get(int(code), 'UNKNOWN_ERROR_CODE')


@dataclass(frozen=True)
class GoalPoints:
    """The fields of a FollowJointTrajectory goal's ``trajectory``.

    Attributes
    ----------
    joint_names : tuple of str
        Column order of the arrays below.
    times : ndarray, shape (K,)
        time_from_start of each point [s].
    positions, velocities, accelerations : ndarray, shape (K, J)
        [rad], [rad/s], [rad/s^2].
    indices : ndarray, shape (K,)
        The dense sample n of each point.
    """

    joint_names: tuple[str, ...]
    times: NDArray[np.float64]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    accelerations: NDArray[np.float64]
    indices: NDArray[np.int64]

    @property
    def duration(self) -> float:
        """time_from_start of the last point [s]."""
        return float(self.times[-1])


@dataclass(frozen=True)
class GoalOutcome:
    """How a goal ended, as ``send_goal`` prints it.

    ``status`` is a :data:`GOAL_STATUS` name, or ``'REJECTED'`` (not accepted),
    ``'NO_SERVER'`` or ``'TIMEOUT'``; ``error_code`` is the result's (None
    without a result).
    """

    status: str
    error_code: int | None = None
    error_string: str = ''
    feedback: int = 0
    feedback_rate: float = 0.0

    @property
    def succeeded(self) -> bool:
        """SUCCEEDED with error_code SUCCESSFUL: the only outcome ``send_goal`` exits 0 on."""
        return self.status == 'SUCCEEDED' and self.error_code == 0

    def lines(self) -> list[str]:
        """The feedback and result lines (the last starts with ``result:``).

        Examples
        --------
        >>> for line in GoalOutcome('ABORTED', -4, 'joint2: 0.6 rad', 12, 498.0).lines():
        ...     print(line)
        feedback: 12 messages at 498.0 Hz
        result: ABORTED, error_code PATH_TOLERANCE_VIOLATED (-4), error_string 'joint2: 0.6 rad'
        """
        code = ('none' if self.error_code is None
                else f'{error_code_name(self.error_code)} ({self.error_code})')
        return [f'feedback: {self.feedback} messages at {self.feedback_rate:.1f} Hz',
                f'result: {self.status}, error_code {code}, error_string {self.error_string!r}']


def _path_indices(positions: NDArray[np.float64], k: int) -> NDArray[np.int64]:
    """``k`` distinct sample indices at equal steps of joint-space path length, 0 and N-1
    among them."""
    n = positions.shape[0]
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    s = np.concatenate(([0.0], np.cumsum(steps)))
    chosen = {0, n - 1}
    if s[-1] > 0.0:
        targets = np.linspace(0.0, s[-1], k)[1:-1]
        chosen |= {int(i) for i in np.searchsorted(s, targets, side='left')}
    # Ties (a joint at rest, a path of fewer than k steps) leave fewer than k: fill in
    # with the samples nearest to even times, then with any, so the count is always k.
    for i in [*np.rint(np.linspace(0, n - 1, k)).astype(np.int64).tolist(), *range(n)]:
        if len(chosen) >= k:
            break
        chosen.add(int(i))
    return np.array(sorted(chosen), dtype=np.int64)


def sparse_goal(taught: TaughtData, k: int = 20, *,
                joint_order: Sequence[str] | None = None) -> GoalPoints:
    """Thin dense taught data to ``k`` uneven points with velocities and accelerations.

    Parameters
    ----------
    taught : TaughtData
        r[n] every T (e.g. the planner's reference scenario).
    k : int
        Number of points, 2 <= k <= N; the first and the last sample are always among them.
    joint_order : sequence of str, optional
        The columns' order: a permutation of ``taught.joint_names`` (default: theirs).

    Returns
    -------
    GoalPoints

    Raises
    ------
    ValueError
        ``k`` out of range, or ``joint_order`` not a permutation of the joint names.

    Examples
    --------
    >>> r = np.array([[0.0], [0.0], [0.1], [0.3], [0.6], [0.8], [0.9], [0.9]])
    >>> g = sparse_goal(TaughtData(('j',), 0.5, r), 4)
    >>> g.indices.tolist(), g.times.tolist()
    ([0, 3, 4, 7], [0.0, 1.5, 2.0, 3.5])
    >>> g.velocities[:, 0].round(3).tolist(), g.accelerations[:, 0].round(3).tolist()
    ([0.0, 0.5, 0.5, 0.0], [0.0, 0.4, -0.4, 0.0])
    """
    r = np.asarray(taught.positions, dtype=np.float64)
    n = r.shape[0]
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 2 <= k <= n:
        raise ValueError(f'k must be an integer in [2, {n}] (the samples), got {k!r}')
    names = tuple(taught.joint_names)
    order = tuple(joint_order) if joint_order is not None else names
    if sorted(order) != sorted(names) or len(set(order)) != len(order):
        raise ValueError(f'joint_order must be a permutation of {list(names)}, got {list(order)}')
    columns = [names.index(name) for name in order]
    idx = _path_indices(r, int(k))
    padded = np.pad(r, ((1, 1), (0, 0)), mode='edge')       # at rest beyond both ends
    period = taught.period
    vel = (padded[2:] - padded[:-2]) / (2.0 * period)
    acc = (padded[2:] - 2.0 * padded[1:-1] + padded[:-2]) / period**2
    times = (taught.t_start + idx * period).astype(np.float64)
    return GoalPoints(joint_names=order, times=times,
                      positions=r[idx][:, columns], velocities=vel[idx][:, columns],
                      accelerations=acc[idx][:, columns], indices=idx)


def shuffled(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` rotated by one, so that every joint moves (for two or more).

    Examples
    --------
    >>> shuffled(['joint1', 'joint2', 'joint3'])
    ('joint2', 'joint3', 'joint1')
    """
    names = tuple(names)
    return names[1:] + names[:1]


def reference_taught(scenario: str = '') -> TaughtData:
    """The planner's taught data of ``scenario`` (default: the reference scenario)."""
    from trajectory_planner.config import PlannerConfig, build_scenario, validate
    from trajectory_planner.planning import plan

    return plan(build_scenario(validate(PlannerConfig(scenario=scenario)))).taught
