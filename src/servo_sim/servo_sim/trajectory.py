"""One FollowJointTrajectory goal on the drive clock: the trajectory source's state machine.

Pure (no ROS import): :mod:`servo_sim.node` owns the action server and the
drive, and calls :class:`TrajectoryRun` from the drive clock's tick, under
its lock. The rules are those of a joint_trajectory_controller (JTC) where
the stand-in can follow them, and stricter where it cannot (the module
docstring of :mod:`servo_sim.node` lists them):

* The goal's trajectory is put on the drive's T grid
  (:func:`ff_common.taught.from_joint_trajectory`), and its samples are taken
  one per tick of the drive clock, from the first tick due at or after the
  start time (:func:`start_time`). Before that the drive holds.
* A first point due at time_from_start > 0 is joined from the drive's
  current position command by a linear approach over that time
  (:func:`join_first_point`), as a JTC joins it from its current state; this
  is how a preempting goal continues a motion. A first point at 0 must lie
  within ``start_tolerance`` of the current command (:func:`start_problem`):
  a JTC would jump to it; this stand-in refuses instead.
* ``path_tolerance`` (position entries > 0) is checked at every sample tick:
  |sample - y| above it aborts the goal. ``goal_tolerance`` (position entries
  > 0) is checked from the last sample's tick on, holding the last sample:
  the goal succeeds at the first tick within it, and is aborted when it is
  not within by ``goal_time_tolerance`` after the last sample. Velocity and
  acceleration entries, and entries <= 0, are not checked.
* A cancel request holds the current command (the last sample applied) and
  ends the goal canceled at the next tick.

Times: ``*_ns`` are integer nanoseconds on the drive clock's stamp base (the
wall clock, ``time.time_ns``); positions rad, velocities rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

__all__ = ['OutcomeKind', 'Outcome', 'GoalRefused', 'Feedback', 'TrajectoryRun',
           'tolerance_vector', 'start_time', 'start_problem', 'first_point', 'join_first_point',
           'FEEDBACK_PERIOD']

#: Feedback (and the execute coroutine's wake-up) period [s]: about 20 Hz.
FEEDBACK_PERIOD = 0.05

#: How a goal ends; :mod:`servo_sim.node` maps each to a terminal state and error_code.
OutcomeKind = Literal['succeeded', 'canceled', 'preempted', 'invalid_goal', 'old_header',
                      'path_tolerance', 'goal_tolerance']

_NS = 1_000_000_000


@dataclass(frozen=True)
class Outcome:
    """How a goal ended: ``kind`` and the text for the result's error_string."""

    kind: OutcomeKind
    text: str


class GoalRefused(ValueError):
    """A goal cannot run; ``outcome`` says how it ends (invalid_goal or old_header)."""

    def __init__(self, kind: OutcomeKind, text: str) -> None:
        super().__init__(text)
        self.outcome = Outcome(kind, text)


@dataclass(frozen=True)
class Feedback:
    """The state at one sample tick: sample n at ``stamp_ns``, its time from the
    trajectory's start ``time_from_start_ns`` (the first point's time_from_start + n T),
    the desired position (the sample), the published position y and velocity y'."""

    stamp_ns: int
    sample: int
    time_from_start_ns: int
    desired: NDArray[np.float64]
    actual: NDArray[np.float64]
    velocity: NDArray[np.float64]


def tolerance_vector(entries: Sequence[Any], field: str,
                     joint_names: Sequence[str]) -> NDArray[np.float64]:
    """Position tolerances (J,) [rad] in ``joint_names`` order from control_msgs/JointTolerance
    entries (``name``, ``position``); inf where none is given or it is <= 0 (not checked).

    Raises :class:`GoalRefused` (invalid_goal) for an entry naming no drive joint.

    Examples
    --------
    >>> from types import SimpleNamespace as Tol
    >>> tolerance_vector([Tol(name='b', position=0.1), Tol(name='a', position=-1.0)],
    ...                  'path_tolerance', ['a', 'b']).tolist()
    [inf, 0.1]
    """
    names = list(joint_names)
    out = np.full(len(names), np.inf)
    for i, entry in enumerate(entries):
        if entry.name not in names:
            raise GoalRefused('invalid_goal', f'{field}[{i}].name {entry.name!r} is not a '
                                              f'drive joint {names}')
        value = float(entry.position)
        out[names.index(entry.name)] = value if value > 0 and math.isfinite(value) else np.inf
    return out


def start_time(stamp_ns: int, t_start: float, duration: float, now_ns: int) -> int:
    """When sample 0 is due [ns]: ``header.stamp`` 0 = now; a stamp in the future = then;
    plus the first point's ``t_start`` [s]. A non-zero stamp whose trajectory (``duration``
    [s] after ``t_start``) ends before ``now_ns`` raises :class:`GoalRefused` (old_header);
    one in the past whose trajectory has not ended starts now, from its first point.

    Examples
    --------
    >>> start_time(0, 0.0, 1.0, 5 * 10**9), start_time(7 * 10**9, 0.5, 1.0, 5 * 10**9)
    (5000000000, 7500000000)
    """
    end_ns = stamp_ns + round((t_start + duration) * _NS)
    if stamp_ns and end_ns < now_ns:
        raise GoalRefused('old_header', (
            f'header.stamp {stamp_ns / _NS:.9f} s: the trajectory ended '
            f'{(now_ns - end_ns) / _NS:.3f} s ago (at {end_ns / _NS:.9f} s)'))
    return max(stamp_ns, now_ns) + round(t_start * _NS)


def join_first_point(samples: NDArray[np.float64], t_start: float, period: float,
                     command: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """A trajectory whose first point is due ``t_start`` > 0 [s] after its start, joined
    from the drive's current ``command`` (J,) [rad] as a JTC joins it from its state.

    Returns the samples [rad] with the linear approach prepended (one per tick
    T = ``period`` [s] before the first point) and the time of the new first
    sample [s] (one tick). A trajectory that starts at 0 is returned unchanged.

    Examples
    --------
    >>> s, t = join_first_point(np.array([[1.0], [1.0]]), 0.008, 0.002, np.array([0.0]))
    >>> s.ravel().tolist(), t
    ([0.25, 0.5, 0.75, 1.0, 1.0], 0.002)
    """
    k = round(t_start / period)
    if k < 1:
        return samples, t_start
    frac = (np.arange(1, k, dtype=float) / k)[:, None]
    ramp = command + frac * (samples[0] - command)
    return np.vstack([ramp, samples]), period


def start_problem(first: NDArray[np.float64], command: NDArray[np.float64],
                  joint_names: Sequence[str], tolerance: float) -> str:
    """'' when ``first`` (J,) lies within ``tolerance`` [rad] of ``command`` on every joint,
    else why not, naming the farthest joint and its distance."""
    distance = np.abs(np.asarray(first, dtype=float) - command)
    j = int(np.argmax(distance))
    if distance[j] <= tolerance:
        return ''
    return (f'the first point is {distance[j]:.6g} rad from the drive\'s current position '
            f'command on {joint_names[j]} ({first[j]:.6g} against {command[j]:.6g} rad; '
            f'start_tolerance {tolerance:g} rad): this stand-in does not interpolate from '
            f'the current state; start the trajectory where the drive is')


def first_point(trajectory: Any, joint_names: Sequence[str]) -> NDArray[np.float64] | None:
    """The first point's positions of a JointTrajectory in ``joint_names`` order, or None
    when the message is not well formed enough to tell (the full check rejects it later)."""
    names = list(trajectory.joint_names)
    if not trajectory.points or sorted(names) != sorted(joint_names):
        return None
    positions = list(trajectory.points[0].positions)
    if len(positions) != len(names):
        return None
    by_name = dict(zip(names, positions, strict=True))
    return np.array([float(by_name[n]) for n in joint_names])


class TrajectoryRun:
    """The execution of one goal, advanced once per drive tick (module docstring).

    Parameters
    ----------
    owner : object
        The goal (its handle); compared by identity to find the run of a goal.
    samples : ndarray, shape (N, J)
        The trajectory on the T grid, ``joint_names`` order [rad].
    start_ns : int
        Due time of sample 0 (:func:`start_time`).
    period : float
        T [s].
    path_tolerance, goal_tolerance : ndarray, shape (J,)
        :func:`tolerance_vector` [rad] (inf = not checked).
    goal_time_tolerance : float
        How long after the last sample's tick the goal may take to get within
        ``goal_tolerance`` [s].
    joint_names : sequence of str
        For the texts.
    t_start : float, optional
        The first point's time_from_start [s] (for the feedback's time_from_start).

    Attributes
    ----------
    index : int
        The next sample (N once every sample was applied).
    outcome : Outcome or None
        How the goal ended, once it has (the drive then holds its command).
    wake : object
        Set by the owner's waiting code; :meth:`take_wake` hands it back when
        the waiter should look at the run (feedback period, or it ended).
    """

    def __init__(self, owner: Any, samples: NDArray[np.float64], start_ns: int, period: float,
                 path_tolerance: NDArray[np.float64], goal_tolerance: NDArray[np.float64],
                 goal_time_tolerance: float, joint_names: Sequence[str], *,
                 t_start: float = 0.0) -> None:
        self.owner = owner
        self.samples = samples
        self.start_ns = start_ns
        self.period = period
        self.path_tolerance = path_tolerance
        self.goal_tolerance = goal_tolerance
        self.goal_time_ns = round(max(goal_time_tolerance, 0.0) * _NS)
        self.joint_names = list(joint_names)
        self._t_start_ns = round(t_start * _NS)
        self._period_ns = round(period * _NS)
        self.index = 0
        self.end_ns: int | None = None        # the last sample's tick
        self.cancel_requested = False
        self.outcome: Outcome | None = None
        self.wake: Any = None
        self._feedback: Feedback | None = None
        self._every = max(1, round(FEEDBACK_PERIOD / period))
        self._ticks = 0
        self._notify = False

    @property
    def n_samples(self) -> int:
        """N."""
        return int(self.samples.shape[0])

    def next_sample(self, due_ns: int) -> NDArray[np.float64] | None:
        """The command of the tick due at ``due_ns``, or None: hold (before the start, after
        the last sample, after a cancel request or once the goal ended)."""
        if (self.outcome is not None or self.cancel_requested or due_ns < self.start_ns
                or self.index >= self.n_samples):
            return None
        sample: NDArray[np.float64] = self.samples[self.index]
        return sample

    def sampled(self, due_ns: int, position: NDArray[np.float64],
                velocity: NDArray[np.float64]) -> None:
        """The sample from :meth:`next_sample` was applied; ``position`` (y) and ``velocity``
        (y') are the state published for it. Checks path_tolerance, notes feedback, and
        from the last sample on the goal tolerance."""
        n = self.index
        self.index += 1
        desired = self.samples[n]
        last = self.index == self.n_samples
        if n % self._every == 0 or last:
            self._feedback = Feedback(due_ns, n, self._t_start_ns + n * self._period_ns,
                                      desired.copy(), position.copy(), velocity.copy())
        error = np.abs(desired - position)
        bad = np.flatnonzero(error > self.path_tolerance)
        if bad.size:
            j = int(bad[np.argmax(error[bad] - self.path_tolerance[bad])])
            self.finish('path_tolerance', (
                f'path tolerance violated at sample {n} (t = {n * self.period:.3f} s): '
                f'{self.joint_names[j]} |error| = {error[j]:.6g} rad > path_tolerance '
                f'{self.path_tolerance[j]:g} rad; holding the current command'))
        elif last:
            self.end_ns = due_ns
            self._check_goal(due_ns, position)

    def held(self, due_ns: int, position: NDArray[np.float64]) -> None:
        """A tick that held the command (``position``: the published y)."""
        if self.outcome is not None:
            return
        if self.cancel_requested:
            self.finish('canceled', 'canceled; holding the current command')
        elif self.end_ns is not None:
            self._check_goal(due_ns, position)

    def _check_goal(self, due_ns: int, position: NDArray[np.float64]) -> None:
        assert self.end_ns is not None
        target = self.samples[-1]
        error = np.abs(target - position)
        outside = np.flatnonzero(error > self.goal_tolerance)
        if not outside.size:
            late = (due_ns - self.end_ns) / _NS
            self.finish('succeeded', f'trajectory of {self.n_samples} samples executed'
                                     + (f'; within goal_tolerance {late:.3f} s after the end'
                                        if late > 0 else ''))
        elif due_ns - self.end_ns >= self.goal_time_ns:
            j = int(outside[0])
            self.finish('goal_tolerance', (
                f'goal tolerance violated {(due_ns - self.end_ns) / _NS:.3f} s after the end '
                f'(goal_time_tolerance {self.goal_time_ns / _NS:g} s): {self.joint_names[j]} '
                f'|error| = {error[j]:.6g} rad > goal_tolerance {self.goal_tolerance[j]:g} '
                f'rad'))

    def finish(self, kind: OutcomeKind, text: str) -> bool:
        """End the goal (the first outcome counts); True if this call ended it."""
        if self.outcome is not None:
            return False
        self.outcome = Outcome(kind, text)
        self._notify = True
        return True

    def take_wake(self) -> Any:
        """Call once per tick: the waiter's ``wake`` (cleared) when it should look at the
        run (every FEEDBACK_PERIOD, and at once when the goal ended), else None."""
        self._ticks += 1
        if (self._notify or self._ticks % self._every == 0) and self.wake is not None:
            wake, self.wake = self.wake, None
            self._notify = False
            return wake
        return None

    def take_feedback(self) -> Feedback | None:
        """The newest feedback not taken yet."""
        feedback, self._feedback = self._feedback, None
        return feedback

    def describe(self, now_ns: int) -> str:
        """One line for /diagnostics."""
        if self.outcome is not None:
            return f'ending ({self.outcome.kind})'
        if self.cancel_requested:
            return 'cancel requested'
        if self.index == 0:
            wait = (self.start_ns - now_ns) / _NS
            return (f'waiting for its start in {wait:.3f} s ({self.n_samples} samples)'
                    if wait > 0 else f'starting ({self.n_samples} samples)')
        if self.index < self.n_samples:
            return f'executing sample {self.index}/{self.n_samples}'
        return 'after the last sample, waiting for goal_tolerance'
