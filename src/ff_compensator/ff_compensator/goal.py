"""What a FollowJointTrajectory goal asks for, read the way a joint_trajectory_controller reads it.

ROS-free: the node hands over the goal's fields as plain values, this module
answers with arrays and with :class:`GoalError` carrying the result code that
``control_msgs/action/FollowJointTrajectory`` defines for the defect, so that
the node only relays them.

* :func:`merge_tolerances` -- the goal's ``path_tolerance``, ``goal_tolerance``
  and ``goal_time_tolerance`` over the node's defaults, with the message's
  special values (0 keeps the default, -1 erases it);
* :func:`start_delay` -- ``header.stamp`` as a JTC reads it: zero means now, a
  future stamp is when the first point is due, a trajectory that ends before
  it arrives is refused;
* :func:`command_order` -- the column order of a ros2_control command
  (Float64MultiArray in the controller's ``joints`` order).

The result codes are those of control_msgs (Jazzy) ``FollowJointTrajectory.Result``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numpy.typing import NDArray

__all__ = ['SUCCESSFUL', 'INVALID_GOAL', 'INVALID_JOINTS', 'OLD_HEADER_TIMESTAMP',
           'PATH_TOLERANCE_VIOLATED', 'GOAL_TOLERANCE_VIOLATED', 'CODE_NAMES', 'GoalError',
           'Tolerance', 'Tolerances', 'merge_tolerances', 'start_delay', 'command_order',
           'goal_error', 'MAX_START_WAIT']

SUCCESSFUL = 0
INVALID_GOAL = -1
INVALID_JOINTS = -2
OLD_HEADER_TIMESTAMP = -3
PATH_TOLERANCE_VIOLATED = -4
GOAL_TOLERANCE_VIOLATED = -5
#: Longest wait [s] for a trajectory's first point that a header.stamp (or start_delay) may
#: ask for. A cell that schedules a motion does so seconds ahead, not minutes; a stamp an
#: hour ahead (a clock mix-up, sim time against wall time) would hold the node busy for
#: that hour. Refused with INVALID_GOAL beyond it, naming it.
MAX_START_WAIT = 60.0
#: error_code -> its constant's name in FollowJointTrajectory.Result.
CODE_NAMES = {SUCCESSFUL: 'SUCCESSFUL', INVALID_GOAL: 'INVALID_GOAL',
              INVALID_JOINTS: 'INVALID_JOINTS', OLD_HEADER_TIMESTAMP: 'OLD_HEADER_TIMESTAMP',
              PATH_TOLERANCE_VIOLATED: 'PATH_TOLERANCE_VIOLATED',
              GOAL_TOLERANCE_VIOLATED: 'GOAL_TOLERANCE_VIOLATED'}


class GoalError(ValueError):
    """A goal that cannot be executed; ``code`` is its FollowJointTrajectory error_code."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Tolerance:
    """One ``control_msgs/JointTolerance`` entry: joint name, position [rad], velocity
    [rad/s], acceleration [rad/s^2] (0: keep the default, -1: no check)."""

    name: str
    position: float = 0.0
    velocity: float = 0.0
    acceleration: float = 0.0


@dataclass(frozen=True)
class Tolerances:
    """Position tolerances of one goal, per joint in the trajectory's order.

    Attributes
    ----------
    path : ndarray, shape (J,)
        Largest |r - y| [rad] while the trajectory runs; 0 = not checked.
    goal : ndarray, shape (J,)
        Largest |r_end - y| [rad] for success at the end; 0 = not checked.
    goal_time : float
        Time [s] after the trajectory's end within which ``goal`` must be
        met; 0 = no limit (as a JTC's ``constraints.goal_time``).
    """

    path: NDArray[np.float64]
    goal: NDArray[np.float64]
    goal_time: float


def _per_joint(field: str, value: npt.ArrayLike, joints: int) -> NDArray[np.float64]:
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.size == 1:
        return np.full(joints, float(arr[0]))
    if arr.size != joints:
        raise GoalError(INVALID_GOAL, f'{field} has {arr.size} values for {joints} joints')
    return arr.copy()


def _apply(field: str, base: NDArray[np.float64], entries: Sequence[Tolerance],
           names: Sequence[str]) -> NDArray[np.float64]:
    out = base.copy()
    for k, entry in enumerate(entries):
        where = f'{field}[{k}]'
        if entry.name not in names:
            raise GoalError(INVALID_JOINTS, f'{where}.name {entry.name!r} is not a joint of '
                            f'the trajectory {list(names)}')
        for component in ('velocity', 'acceleration'):
            value = getattr(entry, component)
            if value not in (0.0, -1.0):
                raise GoalError(INVALID_GOAL, (
                    f'{where}.{component} = {value!r} ({entry.name}): only position '
                    f'tolerances are checked here; send 0 (default) or -1 (none)'))
        p = entry.position
        if not math.isfinite(p) or (p < 0.0 and p != -1.0):
            raise GoalError(INVALID_GOAL, f'{where}.position = {p!r} ({entry.name}) must be '
                            f'> 0 rad, 0 (default) or -1 (none)')
        j = list(names).index(entry.name)
        if p > 0.0:
            out[j] = p
        elif p == -1.0:
            out[j] = 0.0
    return out


def merge_tolerances(names: Sequence[str], *, default_path: npt.ArrayLike,
                     default_goal: npt.ArrayLike, default_goal_time: float,
                     path: Sequence[Tolerance] = (), goal: Sequence[Tolerance] = (),
                     goal_time: float = 0.0) -> Tolerances:
    """The goal's tolerances over the node's defaults, as a JTC merges them.

    Parameters
    ----------
    names : sequence of str
        The trajectory's joints, in the order of the returned arrays.
    default_path, default_goal : array_like
        The node's ``path_tolerance`` and ``goal_tolerance`` [rad], one value or
        one per joint of ``names`` (0 = not checked).
    default_goal_time : float
        The node's ``goal_time`` [s].
    path, goal : sequence of Tolerance
        The goal's entries. position > 0 replaces the default, 0 keeps it, -1
        erases it (no check). Velocity and acceleration tolerances are not
        checked by this node: an entry that sets one (> 0) is refused rather
        than silently ignored.
    goal_time : float
        The goal's goal_time_tolerance [s]; 0 keeps the default.

    Raises
    ------
    GoalError
        INVALID_JOINTS for an entry naming an unknown joint, INVALID_GOAL for
        a value out of range (the message names the field, the joint and the value).

    Examples
    --------
    >>> t = merge_tolerances(['a', 'b'], default_path=0.5, default_goal=0.0,
    ...                      default_goal_time=0.0, path=[Tolerance('b', -1.0)],
    ...                      goal=[Tolerance('a', 0.01)], goal_time=0.5)
    >>> t.path.tolist(), t.goal.tolist(), t.goal_time
    ([0.5, 0.0], [0.01, 0.0], 0.5)
    """
    joints = len(names)
    base_path = _per_joint('path_tolerance', default_path, joints)
    base_goal = _per_joint('goal_tolerance', default_goal, joints)
    if not math.isfinite(goal_time) or goal_time < 0.0:
        raise GoalError(INVALID_GOAL, f'goal_time_tolerance must be >= 0 s, got {goal_time!r}')
    return Tolerances(path=_apply('path_tolerance', base_path, path, names),
                      goal=_apply('goal_tolerance', base_goal, goal, names),
                      goal_time=float(goal_time) if goal_time > 0.0 else float(default_goal_time))


def start_delay(stamp_ns: int, now_ns: int, duration: float, minimum: float) -> float:
    """Seconds from ``now_ns`` until the first point is due, per ``header.stamp``.

    Parameters
    ----------
    stamp_ns : int
        The trajectory's header.stamp [ns, ROS time]; 0 means "start now".
    now_ns : int
        The current ROS time [ns].
    duration : float
        The trajectory's length (N - 1) T [s].
    minimum : float
        The node's ``start_delay`` [s]: no first point is due sooner.

    Returns
    -------
    float
        ``max(minimum, stamp - now)`` [s]. A stamp already past but whose
        trajectory has not ended yet starts after ``minimum``: the compensator
        cannot begin in the middle (the robot stands at r[0]), so the whole
        trajectory starts late, as a stall under ``on_stall: shift`` would.

    Raises
    ------
    GoalError
        OLD_HEADER_TIMESTAMP if the trajectory would have ended before now;
        INVALID_GOAL if its first point is due more than :data:`MAX_START_WAIT`
        from now.

    Examples
    --------
    >>> start_delay(0, 5_000_000_000, 1.0, 0.2)
    0.2
    >>> start_delay(6_000_000_000, 5_000_000_000, 1.0, 0.2)
    1.0
    """
    if stamp_ns == 0:
        return float(minimum)
    end_ns = stamp_ns + round(duration * 1e9)
    if end_ns < now_ns:
        raise GoalError(OLD_HEADER_TIMESTAMP, (
            f'header.stamp {stamp_ns * 1e-9:.6f} s plus the trajectory\'s {duration:.3f} s '
            f'ends {(now_ns - end_ns) * 1e-9:.3f} s before now ({now_ns * 1e-9:.6f} s); '
            f'send stamp 0 to start now'))
    wait = max(float(minimum), (stamp_ns - now_ns) * 1e-9)
    if stamp_ns - now_ns > round(MAX_START_WAIT * 1e9):     # in ns: no rounding at the bound
        raise GoalError(INVALID_GOAL, (
            f'header.stamp {stamp_ns * 1e-9:.6f} s is {wait:.3f} s after now '
            f'({now_ns * 1e-9:.6f} s), beyond the longest start wait of {MAX_START_WAIT:g} s; '
            f'send stamp 0 to start now, or a stamp closer to now (another clock?)'))
    return wait


def command_order(command_joints: Sequence[str], names: Sequence[str]) -> NDArray[np.intp]:
    """Column indices that put a row in ``names`` order into ``command_joints`` order.

    Raises
    ------
    GoalError
        INVALID_JOINTS if the two are not the same set of joints.

    Examples
    --------
    >>> command_order(['b', 'a'], ['a', 'b']).tolist()
    [1, 0]
    """
    missing = [n for n in command_joints if n not in names]
    extra = [n for n in names if n not in command_joints]
    if missing or extra or len(command_joints) != len(names):
        raise GoalError(INVALID_JOINTS, (
            f'command_joints {list(command_joints)} (the controller\'s joints) do not match '
            f'the trajectory\'s joint_names {list(names)}: missing {missing}, '
            f'not commanded {extra}'))
    return np.array([list(names).index(n) for n in command_joints], dtype=np.intp)


def goal_error(reference: npt.ArrayLike, actual: npt.ArrayLike, names: Sequence[str],
               tolerance: npt.ArrayLike) -> str:
    """'' if every checked joint is within its goal tolerance, else which is not and by how much.

    Examples
    --------
    >>> goal_error([1.0, 2.0], [1.0, 1.9], ['a', 'b'], [0.01, 0.01])
    'goal error of b is 0.100000 rad, beyond goal_tolerance 0.01 rad'
    """
    err = np.abs(np.asarray(reference, dtype=float) - np.asarray(actual, dtype=float))
    tol = np.broadcast_to(np.asarray(tolerance, dtype=float), err.shape)
    bad = np.flatnonzero((tol > 0.0) & (err > tol))
    return '; '.join(f'goal error of {names[j]} is {err[j]:.6f} rad, beyond goal_tolerance '
                     f'{tol[j]:g} rad' for j in map(int, bad))
