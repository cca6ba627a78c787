"""The simulator's stepwise drive: one :meth:`Drive.step` per received command.

The loop model itself (discretization, step kernel, whole-trajectory
:func:`~ff_common.servo_model.simulate`) is :mod:`ff_common.servo_model`,
shared with the compensator's exact check; :class:`Drive` only keeps the
state between commands and counts saturated steps, with the same kernel, so a
lockstep run reproduces ``simulate`` bit for bit.

Units: positions rad, velocities and control input rad/s, gains 1/s, period s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numpy.typing import NDArray

from ff_common.servo_model import discretize_drive, step_kernel
from ff_common.validation import check_optional_positive, check_positive, check_vector

__all__ = ['DriveStep', 'DriveState', 'Drive']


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
    """Stepwise drive for the simulator node: one :meth:`step` per command.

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

    def step(self, command: npt.ArrayLike) -> DriveStep:
        """Apply one command u[n] (J,) [rad] for one period and advance the state."""
        u = check_vector('command', command, self._num_joints)
        y, v = self._y, self._v
        self._y, self._v, w, saturated = step_kernel(y, v, u, self._kp, self._w_max, self._d)
        self._saturated_counts += saturated
        self._steps += 1
        return DriveStep(position=y, velocity=v, control_input=w, saturated=saturated)
