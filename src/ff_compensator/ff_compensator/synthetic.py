"""Synthetic taught data for tests, docs and benchmarks.

Not the paper's trajectory (that comes from ``trajectory_planner``): a
rest-to-rest triangular velocity profile per joint, accelerating at the
paper's joint-acceleration limit 1.5 rad/s^2 (section IV-A), scaled so that
the largest differential input is exactly ``dr_max`` (default 1.1741e-3 rad,
the value consistent with the paper's mu_m = -165, see docs/models.md) and
sits on the second joint, as in the paper.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ['triangular_profile']


def triangular_profile(dr_max: float = 1.1741e-3, period: float = 0.002,
                       accel: float = 1.5, scales: tuple[float, ...] = (0.6, 1.0, -0.35),
                       rest: float = 0.1, start: tuple[float, ...] | None = None
                       ) -> NDArray[np.float64]:
    """Taught data (N, J) [rad]: rest, accelerate, decelerate, rest.

    The velocity peaks at ``dr_max / period`` (0.587 rad/s by default) after
    ``v/accel`` s; the whole array is then scaled so that max |dr| over joints
    and samples is exactly ``dr_max`` (joint with scale 1, at the peak).
    """
    v_peak = dr_max / period
    t_acc = v_peak / accel
    total = rest + 2.0 * t_acc + rest
    t = np.arange(int(round(total / period)) + 1) * period
    tau = np.clip(t - rest, 0.0, 2.0 * t_acc)
    up = np.minimum(tau, t_acc)
    down = np.clip(tau - t_acc, 0.0, t_acc)
    s = 0.5 * accel * up**2 + v_peak * down - 0.5 * accel * down**2   # rad, unit joint
    r: NDArray[np.float64] = s[:, None] * np.asarray(scales, dtype=float)[None, :]
    r *= dr_max / np.max(np.abs(np.diff(r, axis=0)))
    if start is not None:
        r += np.asarray(start, dtype=float)[None, :]
    return r
