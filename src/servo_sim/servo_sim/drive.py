"""The simulator's stepwise drive: one :meth:`Drive.step` per period.

The loop model itself (discretization, step kernel, whole-trajectory
:func:`~ff_common.servo_model.simulate`) is :mod:`ff_common.servo_model`,
shared with the compensator's exact check; :class:`Drive` only keeps the
state between commands and counts saturated steps, with the same kernel, so a
lockstep run reproduces ``simulate`` bit for bit.

Rest (:data:`REST_VELOCITY`): the drive is *at rest* on a held command when
neither its velocity nor the control input that command produces exceeds
1e-3 rad/s (:meth:`Drive.at_rest`); two successive commands *differ* when
their difference over one period exceeds the same speed
(:func:`commands_differ`). The node uses both to tell a stream that stopped
mid-motion from one that ended at rest, and to refuse a gain change while
the drive moves.

Units: positions rad, velocities and control input rad/s, gains 1/s, period s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numpy.typing import NDArray

from ff_common.servo_model import discretize_drive, step_kernel
from ff_common.validation import check_optional_positive, check_positive, check_vector

__all__ = ['REST_VELOCITY', 'DriveStep', 'DriveState', 'Drive', 'commands_differ']

#: Speed [rad/s] at or below which the drive counts as at rest (|y'| and |w|), and
#: at or below which two successive commands, |u[n] - u[n-1]| / T, count as equal.
#: 1e-3 rad/s is 2 urad per 2 ms period: far below any motion of the pipeline,
#: far above rounding.
REST_VELOCITY = 1e-3


@dataclass(frozen=True, eq=False)
class DriveStep:
    """Result of one :meth:`Drive.step`, all arrays of shape (J,).

    ``position`` and ``velocity`` are y(nT), y'(nT) at the instant the command
    was applied (the values the position loop used), ``control_input`` is
    w[n] held over the next period, ``saturated`` marks joints whose
    unclipped control input reached w_max (see
    :data:`ff_common.servo_model.SATURATION_RTOL`).
    Same conventions as the rows of :func:`ff_common.servo_model.simulate`.
    """

    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    control_input: NDArray[np.float64]
    saturated: NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class DriveState:
    """Current drive state y [rad], y' [rad/s], arrays of shape (J,)."""

    position: NDArray[np.float64]
    velocity: NDArray[np.float64]


class Drive:
    """Stepwise drive for the simulator node: one :meth:`step` per period T.

    Parameters
    ----------
    kp, kv : float
        Position and velocity gains [1/s], > 0.
    period : float
        Period T [s] of one step, > 0.
    w_max : float or None
        Control-input limit [rad/s], > 0, or ``None`` for no saturation.
    initial_position : array_like, shape (J,)
        Joint positions [rad]; the drive starts at rest there.

    Examples
    --------
    >>> drive = Drive(37.5, 150.0, 0.002, 0.7, [0.0, 0.0])
    >>> out = drive.step([1.0, 1e-3])
    >>> out.control_input.tolist(), out.saturated.tolist()
    ([0.7, 0.0375], [True, False])
    >>> drive.saturated_counts.tolist(), drive.steps
    ([1, 0], 1)
    """

    def __init__(self, kp: float, kv: float, period: float, w_max: float | None,
                 initial_position: npt.ArrayLike) -> None:
        self._kp = check_positive('kp', kp)
        self._kv = check_positive('kv', kv)
        self._period = check_positive('period', period)
        self._w_max = check_optional_positive('w_max', w_max)
        self._d = discretize_drive(self._kv, self._period)
        position = check_vector('initial_position', initial_position)
        self._num_joints = position.size
        self.reset(position)

    @property
    def kp(self) -> float:
        """Position gain [1/s]."""
        return self._kp

    @property
    def kv(self) -> float:
        """Velocity gain [1/s]."""
        return self._kv

    @property
    def period(self) -> float:
        """Step period [s]."""
        return self._period

    @property
    def w_max(self) -> float | None:
        """Control-input limit [rad/s] or None."""
        return self._w_max

    @property
    def num_joints(self) -> int:
        """Number of joints J."""
        return self._num_joints

    @property
    def state(self) -> DriveState:
        """Current position and velocity (copies)."""
        return DriveState(self._y.copy(), self._v.copy())

    @property
    def saturated_counts(self) -> NDArray[np.int64]:
        """Saturated steps per joint since the last reset, shape (J,), int."""
        return self._saturated_counts.copy()

    @property
    def steps(self) -> int:
        """Number of steps since the last reset."""
        return self._steps

    def reset(self, position: npt.ArrayLike) -> None:
        """Put the drive at rest on ``position`` (J,) and clear the counters."""
        position = check_vector('position', position, self._num_joints)
        self._y = position.copy()
        self._v = np.zeros_like(self._y)
        self._saturated_counts = np.zeros(self._num_joints, dtype=np.int64)
        self._steps = 0

    def at_rest(self, command: npt.ArrayLike) -> bool:
        """Whether the drive rests on ``command`` (J,) [rad].

        True when every joint's velocity |y'| and the control input the
        command would produce, |Kp (u - y)| (before saturation), are at or
        below :data:`REST_VELOCITY`; stepping further would move it by less
        than about ``REST_VELOCITY * T`` per period.
        """
        u = check_vector('command', command, self._num_joints)
        speed = max(float(np.max(np.abs(self._v))),
                    float(np.max(np.abs(self._kp * (u - self._y)))))
        return speed <= REST_VELOCITY

    def reconfigure(self, kp: float, kv: float, period: float, w_max: float | None) -> None:
        """Change the gains, period and limit, keeping the state (y, y') and the counters.

        Parameters are checked like the constructor's; on an error nothing
        changes. The next :meth:`step` uses the new loop from the current state,
        so the position does not jump.
        """
        new_kp = check_positive('kp', kp)
        new_kv = check_positive('kv', kv)
        new_period = check_positive('period', period)
        new_w_max = check_optional_positive('w_max', w_max)
        self._d = discretize_drive(new_kv, new_period)
        self._kp, self._kv, self._period, self._w_max = new_kp, new_kv, new_period, new_w_max

    def step(self, command: npt.ArrayLike) -> DriveStep:
        """Apply one command u[n] (J,) [rad] for one period and advance the state."""
        u = check_vector('command', command, self._num_joints)
        y, v = self._y, self._v
        self._y, self._v, w, saturated = step_kernel(y, v, u, self._kp, self._w_max, self._d)
        self._saturated_counts += saturated
        self._steps += 1
        return DriveStep(position=y, velocity=v, control_input=w, saturated=saturated)


def commands_differ(previous: npt.ArrayLike, current: npt.ArrayLike, period: float) -> bool:
    """Whether two successive commands (J,) [rad] differ: any |u[n] - u[n-1]| / T above
    :data:`REST_VELOCITY` [rad/s] (``period`` T in s).

    Examples
    --------
    >>> commands_differ([0.0, 0.0], [0.0, 1e-9], 0.002), commands_differ([0.0], [1e-5], 0.002)
    (False, True)
    """
    a = check_vector('previous', previous)
    b = check_vector('current', current, a.size)
    return bool(np.max(np.abs(b - a)) / check_positive('period', period) > REST_VELOCITY)
