"""Benchmark of the controlled stop (issue 9, "Measure"): stop distance and time
against the physical minimum for the current velocity and acceleration limit.

For each case the stop starts from the commanded velocity v at sample n of a
stream and decelerates at the joint acceleration limit a (all joints stopping
together, :func:`ff_compensator.stopping.plan_stop`). The physical minimum of
the joint that takes longest is the time |v|/a and the distance v^2/(2a); the
table gives both ratios (1.0 = the minimum) and the peak |w| of the stop
simulated through the servo loop.

Cases: single-joint ramps at several speeds and limits, and the reference
scenario (planned, compensated at the paper's mu_m) stopped at several points.

Prints a table and one JSON line. Usage::

    .venv/bin/python bench/bench_stop.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for pkg in ('ff_common', 'ff_compensator', 'trajectory_planner'):
    sys.path.insert(0, str(ROOT / 'src' / pkg))

from ff_compensator.compensator import compensate
from ff_compensator.pole_selection import select_pole_for_trajectory
from ff_compensator.stopping import plan_stop

KV, KP, T, W_M = 150.0, 37.5, 0.002, 0.7


def _case(name: str, sent: np.ndarray, a_max: np.ndarray) -> dict[str, object]:
    plan = plan_stop(sent, T, a_max, kp=KP, kv=KV, w_max=W_M, hold=100)
    v = plan.velocity
    limiting = int(np.argmax(np.abs(v) / a_max))
    t_min = abs(v[limiting]) / a_max[limiting]
    d_min = plan.min_distance[limiting]
    return {
        'case': name, 'joint': limiting, 'v [rad/s]': float(v[limiting]),
        'a [rad/s^2]': float(a_max[limiting]), 'time [ms]': plan.duration * 1e3,
        'min time [ms]': t_min * 1e3, 'time ratio': plan.duration / t_min if t_min else 1.0,
        'distance [mrad]': abs(float(plan.distance[limiting])) * 1e3,
        'min distance [mrad]': float(d_min) * 1e3,
        'distance ratio': abs(float(plan.distance[limiting])) / d_min if d_min else 1.0,
        'peak |w| [rad/s]': float(np.max(plan.peak_w)), 'within w_max': plan.within_limit,
    }


def main() -> int:
    rows = []
    for v, a in [(0.05, 1.5), (0.2, 1.5), (0.587, 1.5), (0.587, 5.0), (0.3, 20.0)]:
        ramp = (v * T * np.arange(600))[:, None]
        rows.append(_case(f'ramp v={v} a={a}', ramp, np.array([a])))
    from trajectory_planner.planning import plan
    from trajectory_planner.scenario import default_scenario_path, load_scenario

    scenario = load_scenario(default_scenario_path())
    r = plan(scenario).taught.positions
    mu = select_pole_for_trajectory(r, W_M, KV, T).mu
    u = compensate(r, mu, KV, KP, T)
    a_max = np.asarray(scenario.limits.joint_acceleration, dtype=float)
    for fraction in (0.2, 0.35, 0.5, 0.8):
        n = int(fraction * r.shape[0])
        rows.append(_case(f'reference at n={n}', u[:n + 1], a_max))
    keys = list(rows[0])
    widths = [max(len(k), 10) for k in keys]
    print('bench_stop: controlled stop against the physical minimum (ratio 1.0 = minimum)')
    print('  '.join(f'{k:>{w}}' for k, w in zip(keys, widths, strict=True)))
    for row in rows:
        cells = [f'{v:.4g}' if isinstance(v, float) else str(v) for v in row.values()]
        print('  '.join(f'{c:>{w}}' for c, w in zip(cells, widths, strict=True)))
    print(json.dumps({'bench': 'stop', 'rows': rows}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
