"""Offline preparation at start-up: select mu, check it exactly, compute u.

This is what the compensator node does when a valid trajectory arrives, as a
ROS-free function so that tests, the demo and the report share it:

1. dr_m, its joint and sample (eq. 22 input);
2. mu from the configured selection (paper eq. 19/22, exact, fixed or none);
3. the exact check: the simulated unsaturated peak |w| per joint at that mu;
4. u = compensate(r, mu) for the whole trajectory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
from ff_common.servo_model import simulate
from ff_common.taught import TaughtData, max_differential_input
from ff_common.validation import check_trajectory
from numpy.typing import NDArray

from .compensator import compensate, simulated_peak
from .config import CompensatorConfig
from .pole_selection import (decay_horizon, peak_control_input, select_pole_exact,
                             select_pole_for_trajectory)

__all__ = ['Source', 'Prepared', 'prepare', 'summary_rows', 'format_summary']

#: How :func:`prepare` found mu (``'fixed'``: the ``pole`` parameter).
Source = Literal['paper', 'exact', 'fixed', 'none']


@dataclass(frozen=True)
class Prepared:
    """The result of :func:`prepare`: the selection and the stream to send.

    Attributes
    ----------
    taught : TaughtData
        The validated input.
    config : CompensatorConfig
        The configuration it was prepared with.
    mu : float or None
        The pole in 1/s; None when compensation is off (``selection='none'``).
    source : {'paper', 'exact', 'fixed', 'none'}
        How mu was found.
    eta : int
        Decay horizon of eq. (21).
    dr_max : float
        Largest differential input |r[n] - r[n-1]| in rad.
    dr_joint : int
        Column carrying dr_max.
    dr_sample : int
        Sample index n carrying dr_max.
    predicted_peak : float or None
        Eq. (19) at (mu, dr_max) in rad/s.
    simulated_peak : ndarray, shape (J,)
        Unsaturated peak |w| per joint in rad/s, simulated through the
        implemented compensator and the servo model (for 'none': the
        uncompensated loop).
    iterations : int
        Solver iterations (0 for fixed or none).
    converged : bool
        Whether the solver met its tolerance.
    note : str
        Solver remarks (active range bound, monotonicity).
    commands : ndarray, shape (N, J)
        The modified taught data u[n] in rad.
    compute_time : float
        Wall time of the preparation in s.
    """

    taught: TaughtData
    config: CompensatorConfig
    mu: float | None
    source: Source
    eta: int
    dr_max: float
    dr_joint: int
    dr_sample: int
    predicted_peak: float | None
    simulated_peak: NDArray[np.float64]
    iterations: int
    converged: bool
    note: str
    commands: NDArray[np.float64]
    compute_time: float

    @property
    def within_limit(self) -> bool:
        """True if the exact simulated peak of every joint is <= w_max."""
        return bool(np.all(self.simulated_peak <= self.config.w_max))


def _uncompensated_peak(r: NDArray[np.float64], cfg: CompensatorConfig) -> NDArray[np.float64]:
    _, _, w = simulate(r, cfg.kp, cfg.kv, cfg.period, check_finite=False)
    peak: NDArray[np.float64] = np.max(np.abs(w), axis=0)
    return peak


def prepare(taught: TaughtData, cfg: CompensatorConfig) -> Prepared:
    """Select mu for ``taught`` under ``cfg`` and compute the command stream.

    The taught array is checked once, here; every core function it calls
    trusts it (``check_finite=False``).

    Parameters
    ----------
    taught : TaughtData
        Taught data (see :func:`ff_common.taught.from_joint_trajectory`).
    cfg : CompensatorConfig
        A validated configuration; ``cfg.period`` must equal ``taught.period``.

    Returns
    -------
    Prepared

    Raises
    ------
    ValueError
        From the core on bad numbers;
        :class:`~ff_compensator.pole_selection.InfeasibleTrajectoryError` when no
        pole in the range keeps the peak within w_max.
    """
    if abs(taught.period - cfg.period) > 1e-12:
        msg = f'taught data period {taught.period!r} s differs from period {cfg.period!r} s'
        raise ValueError(msg)
    t0 = time.perf_counter()
    r = check_trajectory('taught.positions', taught.positions)
    eta = decay_horizon(cfg.kv, cfg.period, cfg.p)
    dr = max_differential_input(r, check_finite=False)
    source: Source
    iterations, converged, note = 0, True, ''
    if cfg.selection == 'none' and cfg.pole == 0.0:
        mu, source, predicted = None, 'none', None
        u = np.array(r, dtype=float, copy=True)
        sim = _uncompensated_peak(r, cfg)
    else:
        if cfg.pole != 0.0:
            mu, source = float(cfg.pole), 'fixed'
            sim = simulated_peak(r, mu, cfg.kv, cfg.kp, cfg.period,
                                 discretization=cfg.discretization, check_finite=False)
        elif cfg.selection == 'exact':
            res = select_pole_exact(r, cfg.w_max, cfg.kv, cfg.kp, cfg.period,
                                    discretization=cfg.discretization,
                                    mu_range=cfg.mu_range, check_finite=False)
            mu, source = float(res.mu), 'exact'
            sim = np.asarray(res.simulated_peak, dtype=float)
            iterations, converged, note = res.iterations, res.converged, res.note
        else:
            res = select_pole_for_trajectory(r, cfg.w_max, cfg.kv, cfg.period, cfg.p,
                                             method='newton', mu_range=cfg.mu_range,
                                             check_finite=False)
            mu, source = float(res.mu), 'paper'
            iterations, converged, note = res.iterations, res.converged, res.note
            sim = simulated_peak(r, mu, cfg.kv, cfg.kp, cfg.period,
                                 discretization=cfg.discretization, check_finite=False)
        predicted = float(peak_control_input(mu, dr.value, cfg.kv, cfg.period, eta))
        u = compensate(r, mu, cfg.kv, cfg.kp, cfg.period, discretization=cfg.discretization,
                       check_finite=False)
    return Prepared(taught=taught, config=cfg, mu=mu, source=source, eta=eta,
                    dr_max=float(dr.value), dr_joint=int(dr.joint), dr_sample=int(dr.sample),
                    predicted_peak=predicted, simulated_peak=np.asarray(sim, dtype=float),
                    iterations=int(iterations), converged=bool(converged), note=note or '',
                    commands=u, compute_time=time.perf_counter() - t0)


def summary_rows(prep: Prepared) -> list[tuple[str, str]]:
    """The selection summary as (key, value) strings, for logs and /diagnostics."""
    cfg, taught = prep.config, prep.taught
    names = taught.joint_names
    dr_time = taught.t_start + prep.dr_sample * cfg.period
    rows = [
        ('samples',
         f'{taught.n_samples} ({taught.duration:.3f} s at T = {cfg.period * 1e3:g} ms)'),
        ('selection', prep.source),
        ('discretization', cfg.discretization if prep.mu is not None else 'n/a'),
        ('eta', str(prep.eta)),
        ('dr_m [rad]', (f'{prep.dr_max:.6e} on {names[prep.dr_joint]} at sample '
                        f'{prep.dr_sample} (t = {dr_time:.3f} s)')),
        ('mu [1/s]', 'none (uncompensated)' if prep.mu is None else repr(prep.mu)),
        ('predicted peak |w| [rad/s]',
         'n/a' if prep.predicted_peak is None else f'{prep.predicted_peak:.4f}'),
        ('w_max [rad/s]', f'{cfg.w_max:g}'),
    ]
    rows += [(f'simulated peak |w| {name} [rad/s]', f'{peak:.4f}')
             for name, peak in zip(names, prep.simulated_peak, strict=True)]
    rows += [
        ('within limit (exact check)', 'yes' if prep.within_limit else 'NO'),
        ('iterations', str(prep.iterations)),
        ('converged', 'yes' if prep.converged else 'no'),
        ('compute time [ms]', f'{prep.compute_time * 1e3:.1f}'),
    ]
    if prep.note:
        rows.append(('note', prep.note))
    return rows


def format_summary(rows: list[tuple[str, str]], title: str = 'pole selection') -> str:
    """Render (key, value) rows as an aligned text table."""
    width = max(len(k) for k, _ in rows)
    lines = [f'{title}:'] + [f'  {k:<{width}}  {v}' for k, v in rows]
    return '\n'.join(lines)
