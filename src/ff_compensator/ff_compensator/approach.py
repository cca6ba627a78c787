"""A smooth approach from where the robot is to where the trajectory starts.

With ``approach: true`` the compensator does not refuse a trajectory whose
r[0] is farther than ``start_tolerance`` from the robot: it prepends a
rest-to-rest quintic (minimum-jerk) move from the actual position to r[0],
in the taught domain, so that the compensator and the exact check see it like
any other taught sample. All joints take the same time, so they arrive
together.

Units: rad, rad/s, rad/s^2, s.

The quintic ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` has zero velocity and
acceleration at both ends, peak velocity ``15/8 d / D`` and peak acceleration
``10 / sqrt(3) d / D^2`` for a distance d in time D (Flash and Hogan, 1985).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from ff_common.validation import check_positive, check_vector
from numpy.typing import NDArray

__all__ = ['PEAK_VELOCITY', 'PEAK_ACCELERATION', 'approach_duration', 'approach_profile']

#: Peak of ds/dtau of the quintic (at tau = 1/2).
PEAK_VELOCITY = 15.0 / 8.0
#: Peak of |d2s/dtau2| of the quintic (at tau = 1/2 -+ sqrt(3)/6).
PEAK_ACCELERATION = 10.0 / math.sqrt(3.0)


def approach_duration(start: npt.ArrayLike, goal: npt.ArrayLike,
                      max_velocity: float | npt.ArrayLike,
                      max_acceleration: float | npt.ArrayLike) -> float:
    """Shortest common duration [s] of the quintic within the velocity and acceleration limits.

    Parameters
    ----------
    start, goal : array_like, shape (J,)
        Positions [rad].
    max_velocity, max_acceleration : float or array_like, shape (J,)
        Limits per joint [rad/s], [rad/s^2], > 0.

    Examples
    --------
    >>> round(approach_duration([0.0], [0.3], 1.0, 1.5), 6)   # acceleration-bound
    1.07457
    """
    p0 = check_vector('start', start)
    d = np.abs(check_vector('goal', goal, p0.size) - p0)
    v = np.broadcast_to(np.asarray(max_velocity, dtype=float), d.shape)
    a = np.broadcast_to(np.asarray(max_acceleration, dtype=float), d.shape)
    if not (np.all(np.isfinite(v)) and np.all(v > 0)):
        message = f'max_velocity must be finite numbers > 0, got {np.asarray(max_velocity)!r}'
        raise ValueError(message)
    if not (np.all(np.isfinite(a)) and np.all(a > 0)):
        message = (f'max_acceleration must be finite numbers > 0, '
                   f'got {np.asarray(max_acceleration)!r}')
        raise ValueError(message)
    by_velocity = PEAK_VELOCITY * d / v
    by_acceleration = np.sqrt(PEAK_ACCELERATION * d / a)
    return float(np.max(np.maximum(by_velocity, by_acceleration)))


def approach_profile(start: npt.ArrayLike, goal: npt.ArrayLike, period: float,
                     duration: float) -> NDArray[np.float64]:
    """Samples of the quintic from ``start`` to ``goal``, every ``period``.

    Parameters
    ----------
    start, goal : array_like, shape (J,)
        Positions [rad].
    period : float
        Sample period T [s], > 0.
    duration : float
        Duration D [s], >= 0; rounded up to whole periods.

    Returns
    -------
    ndarray, shape (M + 1, J)
        Sample 0 is ``start``, sample M is ``goal`` exactly, M = ceil(D / T) >= 1.

    Examples
    --------
    >>> q = approach_profile([0.0], [1.0], 0.5, 1.0)
    >>> q[:, 0].tolist()
    [0.0, 0.5, 1.0]
    """
    p0 = check_vector('start', start)
    p1 = check_vector('goal', goal, p0.size)
    period = check_positive('period', period)
    if not (math.isfinite(duration) and duration >= 0.0):
        message = f'duration must be a finite number >= 0 s, got {duration!r}'
        raise ValueError(message)
    m = max(1, math.ceil(duration / period - 1e-9))
    tau = np.arange(m + 1, dtype=float)[:, None] / m
    s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    out = p0[None, :] + s * (p1 - p0)[None, :]
    out[-1] = p1
    return out
