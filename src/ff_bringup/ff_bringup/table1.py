"""The paper's Table I, reproduced through the whole pipeline (``make table1``).

Runs the reference scenario once per row (planner, compensator, servo
simulator and recorder as processes, as in the demo), records each run, and
prints the paper's Table I beside ours. Rows: the uncompensated loop, and
for each discretization (zoh, tustin) mu = -40, the paper's mu_m, the exact
selection's mu and -1500. Columns: RMS contouring error over our interval of
maximum deceleration (:func:`ff_bringup.run_data.deceleration_window`) and
over the whole run, the time-synchronous Cartesian RMS error, peak |w| and
saturated samples.

``--reference`` writes the bags to ``bags/reference/<row>`` (the committed
reference runs), each with its report beside it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Sequence
from typing import Any

from .bag import BagError
from .cli import command_line, strip_ros_args
from .pipeline import run_pipeline
from .run_data import deceleration_window, evaluate, load_run

__all__ = ['ROWS', 'PAPER_TABLE_I', 'Row', 'main', 'format_table']

#: The paper's Table I: RMS contouring error in mm over [1.576 s, 1.976 s] (real robot).
PAPER_TABLE_I = {-40.0: 3.03, -165.0: 0.64, -1500.0: 1.63}


@dataclass(frozen=True)
class Row:
    """One run of the table: a bag name and the compensator's parameters."""

    name: str
    label: str
    compensator: dict[str, Any]
    paper_mu: float | None = None


ROWS = (
    Row('uncompensated', 'uncompensated (u = r)', {'selection': 'none'}),
    *(row for disc in ('zoh', 'tustin') for row in (
        Row(f'{disc}_mu-40', f'{disc} mu = -40', {'pole': -40.0, 'discretization': disc}, -40.0),
        Row(f'{disc}_mu_m', f'{disc} mu_m (paper, eq. 22)',
            {'selection': 'paper', 'discretization': disc}, -165.0),
        Row(f'{disc}_mu_exact', f'{disc} mu (exact selection)',
            {'selection': 'exact', 'discretization': disc}),
        Row(f'{disc}_mu-1500', f'{disc} mu = -1500', {'pole': -1500.0, 'discretization': disc},
            -1500.0),
    )),
)


def _mm(bag: Path, name: str, value: float | None) -> float:
    """``value`` [m] in mm; a bag without the Cartesian error (no scenario) is an error."""
    if value is None:
        msg = f'bag {bag}: {name} is None (no scenario recorded?), the table needs it'
        raise BagError(msg)
    return value * 1e3


def _measure(bag: Path) -> dict[str, Any]:
    """One row's numbers from its bag (errors in mm, peak |w| in rad/s)."""
    run = load_run(bag)
    window = deceleration_window(run.taught, run.period)
    m = evaluate(run, window=window)
    mu = run.selection.get('mu [1/s]', 'none')
    return {
        'mu': None if mu.startswith('none') else float(mu),
        'window_s': list(window),
        'contour_rms_window_mm': _mm(bag, 'window_contour_rms', m.window_contour_rms),
        'contour_rms_mm': _mm(bag, 'contour_rms', m.contour_rms),
        'sync_rms_mm': _mm(bag, 'cartesian_rms', m.cartesian_rms),
        'peak_w': float(max(m.peak_w)),
        'saturated': int(sum(m.saturated)),
        'complete': m.complete,
    }


def format_table(results: list[tuple[Row, dict[str, Any]]]) -> str:
    """Render ours beside the paper's Table I."""
    head = (f'{"run":<28} {"mu [1/s]":>10} {"contour RMS":>11} {"contour RMS":>11} '
            f'{"sync RMS":>9} {"peak |w|":>9} {"saturated":>9} {"paper":>7}')
    sub = (f'{"":<28} {"":>10} {"window [mm]":>11} {"whole [mm]":>11} {"[mm]":>9} '
           f'{"[rad/s]":>9} {"samples":>9} {"[mm]":>7}')
    lines = [head, sub, '-' * len(head)]
    for row, r in results:
        mu = 'none' if r['mu'] is None else f'{r["mu"]:.1f}'
        paper = PAPER_TABLE_I.get(row.paper_mu) if row.paper_mu is not None else None
        lines.append(f'{row.label:<28} {mu:>10} {r["contour_rms_window_mm"]:>11.3f} '
                     f'{r["contour_rms_mm"]:>11.3f} {r["sync_rms_mm"]:>9.3f} {r["peak_w"]:>9.3f} '
                     f'{r["saturated"]:>9d} {"" if paper is None else f"{paper:.2f}":>7}')
    if results:
        w = results[0][1]['window_s']
        lines.append(f'window = our interval of maximum deceleration, [{w[0]:.3f}, {w[1]:.3f}] s '
                     '(the paper\'s is [1.576, 1.976] s on its own trajectory); '
                     'paper = Table I, real robot')
    return '\n'.join(lines)


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog='ros2 run ff_bringup table1',
        description="Run the reference scenario once per pole and print the paper's Table I "
                    'beside ours.')
    parser.add_argument('--output', default=None,
                        help='directory for the bags (default bags/table1_<UTC time>)')
    parser.add_argument('--reference', action='store_true',
                        help='write the committed reference runs to bags/reference '
                             '(replacing them), each with its report')
    parser.add_argument('--only', nargs='+', metavar='ROW', default=None,
                        choices=[r.name for r in ROWS], help='run only these rows')
    parser.add_argument('--timeout', type=float, default=120.0, help='per-run timeout [s]')
    return parser.parse_args(argv)


def _write_report(bag: Path) -> None:
    try:
        from .report import main as report_main
    except ImportError:  # pragma: no cover - report lands with the same issue
        return
    report_main([str(bag)])


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run ff_bringup table1``."""
    args = _parse(strip_ros_args(command_line(argv)))
    if args.reference:
        out = Path('bags/reference')
    else:
        out = Path(args.output or time.strftime('bags/table1_%Y%m%d_%H%M%S', time.gmtime()))
    out.mkdir(parents=True, exist_ok=True)
    rows = [r for r in ROWS if args.only is None or r.name in args.only]
    results: list[tuple[Row, dict[str, Any]]] = []
    failed = []
    for i, row in enumerate(rows, 1):
        bag = out / row.name
        if bag.exists():
            if not args.reference:
                print(f'error: {bag} exists', file=sys.stderr)
                return 1
            shutil.rmtree(bag)
        print(f'[{i}/{len(rows)}] {row.label} -> {bag}', file=sys.stderr, flush=True)
        result = run_pipeline(bag, compensator=row.compensator, timeout=args.timeout,
                              log_dir=Path('log') / out.name / row.name)
        if result.error or not result.completed:
            failed.append(f'{row.name}: {result.error or "incomplete"}')
            continue
        try:
            measured = _measure(bag)
        except BagError as exc:
            failed.append(f'{row.name}: {exc}')
            continue
        if not measured['complete']:
            failed.append(f'{row.name}: the bag lacks samples')
        results.append((row, measured))
        if args.reference:
            _write_report(bag)
    print(format_table(results))
    (out / 'table1.json').write_text(json.dumps(
        {row.name: r for row, r in results}, indent=2) + '\n', encoding='utf-8')
    (out / 'table1.txt').write_text(format_table(results) + '\n', encoding='utf-8')
    print(f'bags and table1.txt/json in {out}')
    for f in failed:
        print(f'error: {f}', file=sys.stderr)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
