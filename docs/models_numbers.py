"""Print every number quoted in docs/models.md.

Usage::

    .venv/bin/python docs/models_numbers.py

Pure core only (no ROS).  The zoh/tustin comparison uses the synthetic taught
data of ``ff_compensator.synthetic.triangular_profile`` (rest-to-rest,
1.5 rad/s^2, dr_m = 1.1741e-3 rad on joint 2), not the planner's trajectory.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from scipy import signal

ROOT = Path(__file__).resolve().parents[1]
for pkg in ('ff_common', 'servo_sim', 'ff_compensator'):
    sys.path.insert(0, str(ROOT / 'src' / pkg))

from ff_compensator.synthetic import triangular_profile
from ff_compensator.compensator import compensate, simulated_peak
from ff_compensator.evaluation import saturated_samples, tracking_error
from ff_compensator.pole_selection import (
    decay_horizon, peak_control_input, select_pole, select_pole_exact)
from ff_common.servo_model import closed_loop_tf, simulate
from ff_common.taught import max_differential_input

KV, KP, T, P, W_M = 150.0, 37.5, 0.002, 1e-4, 0.7


def paper_numbers() -> None:
    eta = decay_horizon(KV, T, P)
    print('== paper numbers (section IV-B) ==')
    print(f'eta = ceil(-2 ln p/(Kv T)) = ceil({-2 * math.log(P) / (KV * T):.6f}) = {eta}')
    unit = peak_control_input(-165.0, 1.0, KV, T, eta)
    print(f'eq. (19) at mu=-165 per rad of dr: {unit:.6f} (rad/s)/rad')
    print(f'dr_m that maps to 0.700 rad/s at mu=-165: {W_M / unit:.6e} rad')
    for label, dr in [('1.1741e-3 rad', 1.1741e-3), ('0.072 rad (printed)', 0.072),
                      (f'0.072 deg = {math.radians(0.072):.6e} rad', math.radians(0.072))]:
        pk = {mu: peak_control_input(mu, dr, KV, T, eta) for mu in (-40.0, -75.0, -165.0, -1500.0)}
        text = ', '.join(f'mu={mu:g}: {v:.4f}' for mu, v in pk.items())
        try:
            sel = select_pole(dr, W_M, KV, T, P)
            chosen = f'select_pole -> mu={sel.mu:.4f} ({sel.iterations} Newton iterations)'
        except ValueError as exc:
            chosen = f'select_pole -> {type(exc).__name__}'
        print(f'dr={label}: peak [rad/s] {text}; {chosen}')
    print(f'speed check: 0.25 m/s vs 2.5 m/s -> dr ratio 10; '
          f'0.072 rad / 10 = {0.072 / 10:.4e} rad')
    print()


def comparison() -> None:
    r = triangular_profile()
    di = max_differential_input(r)
    eta = decay_horizon(KV, T, P)
    print('== zoh vs tustin, synthetic profile ==')
    print(f'profile: N={r.shape[0]} samples ({(r.shape[0] - 1) * T:.3f} s), J={r.shape[1]}, '
          f'dr_m={di.value:.6e} rad at joint {di.joint + 1} (index {di.joint}), '
          f'sample {di.sample} (t={di.sample * T:.3f} s)')
    exact = {d: select_pole_exact(r, W_M, KV, KP, T, discretization=d, mu_range=(-3000.0, -75.0))
             for d in ('zoh', 'tustin')}
    for d, sel in exact.items():
        print(f'select_pole_exact {d}: mu={sel.mu:.4f}, simulated peak per joint '
              f'{np.round(sel.simulated_peak, 4).tolist()}, predicted (eq. 19) '
              f'{sel.predicted_peak:.4f}, {sel.iterations} bisection steps, '
              f'monotonic={sel.monotonic} {sel.note}')
    header = (f'{"mu":>9} {"disc":>6} {"pred19":>8} {"sim_pk":>8} {"sat_j2":>6} '
              f'{"max|r-y|":>10} {"rms|r-y|":>10} {"max|y-yd|":>10}')
    print('joint 2 (index 1); pred19 = eq. (19) at dr_m; sim_pk = unsaturated simulated peak |w|;')
    print('sat_j2, |r-y| from the saturated run (w_m = 0.7); |y-yd| unsaturated vs mu^2/(s-mu)^2 r')
    print(header)
    mus = [-40.0, -165.0, exact['zoh'].mu, -1500.0]
    m = 50
    tf = np.arange(r.shape[0] * m) * (T / m)
    for mu in mus:
        desired = signal.lsim(signal.lti([mu * mu], [1, -2 * mu, mu * mu]),
                              np.repeat(r[:, 1] - r[0, 1], m), tf, interp=False)[1][::m] + r[0, 1]
        for d in ('zoh', 'tustin'):
            u = compensate(r, mu, KV, KP, T, discretization=d)
            y_free = simulate(u, KP, KV, T)[0]
            y, _, w = simulate(u, KP, KV, T, W_M)
            te = tracking_error(r, y)
            print(f'{mu:9.2f} {d:>6} {peak_control_input(mu, di.value, KV, T, eta):8.4f} '
                  f'{simulated_peak(r, mu, KV, KP, T, discretization=d)[1]:8.4f} '
                  f'{saturated_samples(w, W_M)[1]:6d} {te.max[1]:10.3e} {te.rms[1]:10.3e} '
                  f'{np.max(np.abs(y_free[:, 1] - desired)):10.3e}')
    tf_loop = closed_loop_tf(KP, KV, T)
    poles = np.roots(tf_loop.den)
    print(f'sampled servo loop poles z={np.round(poles, 6).tolist()} '
          f'-> s=ln(z)/T={np.round(np.log(poles.astype(complex)) / T, 3).tolist()} 1/s '
          f'(continuous loop: double pole at -75)')


if __name__ == '__main__':
    paper_numbers()
    comparison()
