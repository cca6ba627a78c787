"""Benchmark of the pole selections at start-up (issue 11): what `optimal` (and the robust
variant) costs against the paper's selection, measured in the same run.

Times :func:`ff_compensator.prepare.prepare` (selection, exact check and compensation:
what the compensator does before the first sample) per selection, on the reference
scenario and on a 6-joint, 60 s synthetic trajectory; best of ``--repeat`` runs, with
the ratio to ``paper`` in the same run.

Prints a table and one JSON line. Usage::

    .venv/bin/python bench/bench_selection.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for pkg in ('ff_common', 'ff_compensator', 'trajectory_planner'):
    sys.path.insert(0, str(ROOT / 'src' / pkg))

from ff_common.taught import TaughtData
from ff_compensator.config import CompensatorConfig
from ff_compensator.prepare import prepare

SELECTIONS = {
    'paper': {'selection': 'paper'},
    'exact': {'selection': 'exact'},
    'optimal': {'selection': 'optimal'},
    'robust (20 %)': {'selection': 'optimal', 'gain_uncertainty': 0.2},
}


def _reference() -> TaughtData:
    from trajectory_planner.planning import plan
    from trajectory_planner.scenario import default_scenario_path, load_scenario

    return plan(load_scenario(default_scenario_path())).taught


def _six_joints(seconds: float = 60.0, period: float = 0.002) -> TaughtData:
    """Slow sinusoids, feasible at w_max 0.7 (dr well below 1e-3 rad)."""
    t = np.arange(int(seconds / period) + 1)[:, None] * period
    freq = np.array([0.05, 0.07, 0.11, 0.13, 0.17, 0.19])
    amp = 0.4 / (2 * np.pi * freq) * 0.5
    r = amp * (1 - np.cos(2 * np.pi * freq * t))
    return TaughtData(tuple(f'joint{j + 1}' for j in range(6)), period, r)


def _best(taught: TaughtData, options: dict[str, object], repeat: int) -> tuple[float, float]:
    cfg = CompensatorConfig(**options)  # type: ignore[arg-type]
    times, mu = [], 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        prep = prepare(taught, cfg)
        times.append(time.perf_counter() - t0)
        mu = float(prep.mu) if prep.mu is not None else float('nan')
    return min(times), mu


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=5, help='runs per cell (best is kept)')
    args = parser.parse_args(argv)
    cases = {'reference (3 x 1782)': _reference(), '6 joints x 60 s (30001)': _six_joints()}
    rows = []
    for case, taught in cases.items():
        base = None
        for name, options in SELECTIONS.items():
            seconds, mu = _best(taught, options, args.repeat)
            base = seconds if base is None else base
            rows.append({'case': case, 'selection': name, 'mu': mu, 'prepare_ms': seconds * 1e3,
                         'ratio_to_paper': seconds / base})
    print(f'bench_selection: prepare() per selection, best of {args.repeat}; '
          f'ratio against paper in the same run')
    print(f'{"case":<26}{"selection":<16}{"mu [1/s]":>10}{"prepare [ms]":>14}{"x paper":>9}')
    for row in rows:
        print(f'{row["case"]:<26}{row["selection"]:<16}{row["mu"]:>10.2f}'
              f'{row["prepare_ms"]:>14.2f}{row["ratio_to_paper"]:>9.1f}')
    print(json.dumps({'bench': 'selection', 'repeat': args.repeat, 'rows': rows}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
