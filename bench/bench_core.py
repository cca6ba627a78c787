"""Benchmark of the numerical core (issue 2, "Speed").

Measures, in one run on the same (N, J) = (10^6, 6) array:

* ``select_pole`` (Newton and bisection) per call;
* ``compensate`` (whole-array lfilter) vs a plain per-sample Python loop of the
  same recursion;
* the unsaturated exact check ``simulated_peak`` (whole-array sosfilt) vs a
  plain per-sample Python loop (compensator recursion + drive step kernel);
* ``simulate`` with saturation (sequential in time, vectorized across joints).

Prints a table and one JSON line.  Usage::

    .venv/bin/python bench/bench_core.py [--samples N] [--joints J] [--baseline-samples M]

By default the Python-loop baselines run on the whole array; with
``--baseline-samples M < N`` they run on the first M samples and their time is
scaled by N/M (said so in the output).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for pkg in ('ff_common', 'servo_sim', 'ff_compensator'):
    sys.path.insert(0, str(ROOT / 'src' / pkg))

from ff_compensator.compensator import compensate, compensator_tf, simulated_peak
from ff_compensator.pole_selection import select_pole
from ff_common.servo_model import discretize_drive, simulate, step_kernel

KV, KP, T, W_M, MU, MU_FAST = 150.0, 37.5, 0.002, 0.7, -165.0, -1500.0


def best_of(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def loop_compensate(r: np.ndarray, b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Plain per-sample loop: direct form II transposed of F(z), rows of J joints."""
    r0 = r[0]
    out = np.empty_like(r)
    z1 = np.zeros(r.shape[1])
    z2 = np.zeros(r.shape[1])
    b0, b1, b2 = b
    a1, a2 = a[1], a[2]
    for n in range(r.shape[0]):
        x = r[n] - r0
        yv = b0 * x + z1
        z1 = b1 * x - a1 * yv + z2
        z2 = b2 * x - a2 * yv
        out[n] = yv + r0
    return out


def loop_exact_check(r: np.ndarray, b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Plain per-sample loop: compensator recursion + drive step kernel, peak |w|."""
    d = discretize_drive(KV, T)
    r0 = r[0]
    z1 = np.zeros(r.shape[1])
    z2 = np.zeros(r.shape[1])
    y = r0.copy()
    v = np.zeros(r.shape[1])
    peak = np.zeros(r.shape[1])
    b0, b1, b2 = b
    a1, a2 = a[1], a[2]
    for n in range(r.shape[0]):
        x = r[n] - r0
        u = b0 * x + z1
        z1 = b1 * x - a1 * u + z2
        z2 = b2 * x - a2 * u
        y, v, w, _ = step_kernel(y, v, u + r0, KP, None, d)
        peak = np.maximum(peak, np.abs(w))
    return peak


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--samples', type=int, default=1_000_000)
    parser.add_argument('--joints', type=int, default=6)
    parser.add_argument('--baseline-samples', type=int, default=None,
                        help='run the Python-loop baselines on this many samples and scale')
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args(argv)
    n, j = args.samples, args.joints
    m = n if args.baseline_samples is None else min(args.baseline_samples, n)

    rng = np.random.default_rng(0)
    r = np.cumsum(rng.normal(0.0, 2e-4, size=(n, j)), axis=0)     # rad, dr ~ 1e-3 at most
    dr_max = float(np.max(np.abs(np.diff(r, axis=0))))

    calls = 2000
    sp = {}
    for method in ('newton', 'bisection'):
        per = []
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(calls):
                select_pole(1.1741e-3, W_M, KV, T, method=method)
            per.append((time.perf_counter() - t0) / calls)
        sp[method] = statistics.median(per)
    sel = select_pole(1.1741e-3, W_M, KV, T)

    b, a = compensator_tf(MU, KV, KP, T)
    t_comp = best_of(lambda: compensate(r, MU, KV, KP, T), args.repeat)
    t0 = time.perf_counter()
    u_loop = loop_compensate(r[:m], b, a)
    t_comp_loop = (time.perf_counter() - t0) * n / m
    diff_comp = float(np.max(np.abs(u_loop - compensate(r[:m], MU, KV, KP, T))))

    t_exact = best_of(lambda: simulated_peak(r, MU, KV, KP, T), args.repeat)
    t0 = time.perf_counter()
    peak_loop = loop_exact_check(r[:m], b, a)
    t_exact_loop = (time.perf_counter() - t0) * n / m
    diff_exact = float(np.max(np.abs(peak_loop - simulated_peak(r[:m], MU, KV, KP, T))))

    # commands from the fast zoh pole -1500 so that the saturation branch is exercised
    u = compensate(r, MU_FAST, KV, KP, T)
    t0 = time.perf_counter()
    _, _, w = simulate(u, KP, KV, T, W_M)
    t_sim = time.perf_counter() - t0
    sat = int(np.count_nonzero(np.abs(w) >= W_M * (1 - 1e-9)))
    t_sim_free = best_of(lambda: simulate(u, KP, KV, T), args.repeat)

    scaled = '' if m == n else f' (loop run on {m} samples, time scaled by {n / m:g})'
    rows = [
        ('select_pole newton  [us/call]', f'{sp["newton"] * 1e6:10.1f}',
         f'mu={sel.mu:.4f}, {sel.iterations} iterations'),
        ('select_pole bisection [us/call]', f'{sp["bisection"] * 1e6:8.1f}', ''),
        (f'compensate {n}x{j} [s]', f'{t_comp:10.4f}', f'best of {args.repeat}'),
        ('  python loop [s]', f'{t_comp_loop:10.3f}',
         f'speedup {t_comp_loop / t_comp:.0f}x, max|diff|={diff_comp:.1e}{scaled}'),
        (f'simulated_peak {n}x{j} [s]', f'{t_exact:10.4f}', f'best of {args.repeat}'),
        ('  python loop [s]', f'{t_exact_loop:10.3f}',
         f'speedup {t_exact_loop / t_exact:.0f}x, max|diff|={diff_exact:.1e}{scaled}'),
        (f'simulate w_max={W_M} {n}x{j} [s]', f'{t_sim:10.3f}',
         f'sequential, u at mu={MU_FAST}: {sat} saturated samples, {t_sim / n * 1e6:.2f} us/step'),
        (f'simulate w_max=None {n}x{j} [s]', f'{t_sim_free:10.4f}', 'lfilter fast path'),
    ]
    print(f'bench_core: N={n} J={j}, dr_m={dr_max:.3e} rad, mu={MU}, Kv={KV}, Kp={KP}, T={T};'
          f' python {platform.python_version()}, numpy {np.__version__}')
    width = max(len(row[0]) for row in rows)
    for name, value, note in rows:
        print(f'{name:<{width}} {value}  {note}')
    result = {
        'bench': 'core', 'samples': n, 'joints': j, 'baseline_samples': m,
        'select_pole_newton_s': sp['newton'], 'select_pole_bisection_s': sp['bisection'],
        'compensate_s': t_comp, 'compensate_loop_s': t_comp_loop,
        'compensate_speedup': t_comp_loop / t_comp,
        'exact_check_s': t_exact, 'exact_check_loop_s': t_exact_loop,
        'exact_check_speedup': t_exact_loop / t_exact,
        'simulate_saturated_s': t_sim, 'simulate_saturated_samples': sat,
        'simulate_unsaturated_s': t_sim_free,
    }
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
