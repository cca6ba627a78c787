"""Planning time of the trajectory planner.

1. The reference scenario (``paper_reference.yaml``): the first (cold) run,
   then best and median of `--repeat` runs of
   :func:`trajectory_planner.planning.plan`, against the planning-time budget
   (`--budget`, default 0.5 s: the node plans at start-up and on every
   ``~/replan``).
2. Growth with the number of waypoints K: serpentine paths in front of the
   arm (wrist 0.33-0.37 m from the base axis, z from 0.10 to 0.35 m), corners
   rounded with 5 mm, the reference arm and limits. The path length grows with
   K, and so do the TOPP-RA grid and the number of samples.

Prints a table and, last, one JSON line. Run::

    .venv/bin/python bench/bench_planner.py [--repeat 7] [--budget 0.5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

for _pkg in ('ff_common', 'trajectory_planner'):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src' / _pkg))

import numpy as np
from numpy.typing import NDArray

from trajectory_planner.path import RoundedPath
from trajectory_planner.planning import PlannedTrajectory, plan, planning_grid
from trajectory_planner.scenario import Scenario, default_scenario_path, load_scenario

#: Default planning-time budget for the reference scenario, s.
BUDGET_S = 0.5


def zigzag_waypoints(k: int) -> NDArray[np.float64]:
    """K waypoints on a serpentine in front of the arm: rows of 8, 4-5 cm apart.

    Within a row the yaw steps by 0.13 rad and the distance from the base axis
    alternates between 0.33 and 0.37 m (every waypoint is a corner); rows climb
    from z = 0.10 to 0.35 m.
    """
    i = np.arange(k)
    row, col = i // 8, i % 8
    col = np.where(row % 2 == 0, col, 7 - col)
    rows = int(row.max()) + 1
    yaw = np.linspace(-0.45, 0.45, 8)[col]
    rho = np.where(i % 2 == 0, 0.33, 0.37)
    z = 0.10 + 0.25 * row / max(rows - 1, 1) + 0.002 * col
    return np.column_stack([rho * np.cos(yaw), rho * np.sin(yaw), z])


def timed(scenario: Scenario, repeat: int) -> tuple[list[float], PlannedTrajectory]:
    """Wall-clock seconds of `repeat` (>= 1) runs of ``plan(scenario)``, and the last plan."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        data = plan(scenario)
        times.append(time.perf_counter() - start)
    return times, data


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=7, help='runs per case (default 7)')
    parser.add_argument('--budget', type=float, default=BUDGET_S,
                        help=f'planning-time budget for the reference scenario in s '
                             f'(default {BUDGET_S})')
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f'--repeat must be >= 1, got {args.repeat}')

    reference = load_scenario(default_scenario_path())
    [first_s], _ = timed(reference, 1)  # cold: imports, caches
    ref_times, ref = timed(reference, args.repeat)
    ref_grid = len(planning_grid(RoundedPath(reference.waypoints, reference.radii)))
    ref_median = statistics.median(ref_times)
    within = max(first_s, ref_median) <= args.budget
    print(f'reference scenario: {ref.taught.n_samples} samples, grid {ref_grid} points, '
          f'first run {first_s * 1e3:.1f} ms, best {min(ref_times) * 1e3:.1f} ms, '
          f'median {ref_median * 1e3:.1f} ms ({args.repeat} runs); '
          f'budget {args.budget * 1e3:.0f} ms: {"kept" if within else "EXCEEDED"}')
    print()
    header = (f'{"K":>5} {"length m":>9} {"grid":>6} {"samples":>8} {"best ms":>9} '
              f'{"median ms":>10} {"us/grid pt":>11}')
    print(header)
    print('-' * len(header))
    rows = []
    for k in (2, 4, 8, 16, 32, 64, 128):
        wp = zigzag_waypoints(k)
        sc = reference.replace(name=f'zigzag{k}', waypoints=wp, radii=np.full(k - 2, 0.005))
        path = RoundedPath(sc.waypoints, sc.radii)
        grid = len(planning_grid(path))
        times, data = timed(sc, args.repeat)
        best, med = min(times), statistics.median(times)
        samples = data.taught.n_samples
        rows.append({'waypoints': k, 'path_length_m': round(path.length, 4), 'grid_points': grid,
                     'samples': samples, 'best_s': best, 'median_s': med})
        print(f'{k:>5} {path.length:>9.3f} {grid:>6} {samples:>8} {best * 1e3:>9.1f} '
              f'{med * 1e3:>10.1f} {best / grid * 1e6:>11.1f}')
    result = {
        'bench': 'planner',
        'reference': {'samples': ref.taught.n_samples, 'grid_points': ref_grid,
                      'first_s': first_s, 'best_s': min(ref_times), 'median_s': ref_median,
                      'budget_s': args.budget, 'within_budget': within},
        'waypoints': rows,
    }
    print()
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
