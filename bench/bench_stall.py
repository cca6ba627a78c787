"""Benchmark of the stall policy (issue 9, "Measure"): how long after a stall the stream
is back on schedule under ``shift``, against ``catch_up`` in the same run.

A child process streams with :class:`ff_common.deadline.DeadlineStreamer` at T = 2 ms
and records, per sample, the monotonic time it was published and its lateness. The
parent stops the child with SIGSTOP for ``--stall`` seconds (default 0.3) in the middle
of the stream, as a machine stall would, then lets it go on. For each policy:

* back on schedule [ms]: from the first sample after the stall to the first of 10
  consecutive samples within T/2 of their (re-timed) due time;
* burst: of the 300 samples after the stall, those published less than T/4 after the
  previous one (what a wall-clock drive, which takes the newest command, skips over:
  a command jump);
* the stall as the streamer counted it.

Prints a table and one JSON line. Usage::

    .venv/bin/python bench/bench_stall.py [--stall 0.3] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PERIOD = 0.002
SAMPLES = 1500
#: On schedule again: this many consecutive samples within T/2 of their due time.
SETTLED = 10
#: Bursts are counted over this many samples after the stall.
AFTER = 300

_CHILD = r'''
import json, sys, time
sys.path.insert(0, {common!r})
from ff_common.deadline import DeadlineStreamer
times = []
s = DeadlineStreamer({period}, {samples}, lambda n, due: times.append(time.monotonic_ns()),
                     on_stall={policy!r}, stall_budget=0.02)
print('ready', flush=True)
s.start(delay=0.05)
s.join()
st = s.stats
print(json.dumps({{'times': times, 'lateness': st.lateness, 'stalls': st.stalls,
                  'worst_stall': st.worst_stall, 'shifted': st.shifted}}))
'''


def run_once(policy: str, stall: float) -> dict[str, float]:
    code = _CHILD.format(common=str(ROOT / 'src' / 'ff_common'), period=PERIOD,
                         samples=SAMPLES, policy=policy)
    proc = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == 'ready'
    time.sleep(0.05 + SAMPLES * PERIOD / 3)          # a third of the way in
    os.kill(proc.pid, signal.SIGSTOP)
    time.sleep(stall)
    os.kill(proc.pid, signal.SIGCONT)
    out, _ = proc.communicate(timeout=60)
    data = json.loads(out.splitlines()[-1])
    times, lateness = data['times'], data['lateness']
    # The SIGSTOP is the longest stall (a loaded machine adds short ones elsewhere).
    first = max(range(len(lateness)), key=lateness.__getitem__)
    settled = next((k for k in range(first + 1, len(lateness) - SETTLED)
                    if max(lateness[k:k + SETTLED]) <= PERIOD / 2), len(lateness) - 1)
    window = times[first:first + AFTER + 1]
    gaps = [(b - a) * 1e-9 for a, b in zip(window, window[1:], strict=False)]
    return {'back_on_schedule_ms': (times[settled] - times[first]) * 1e-6,
            'burst_samples': float(sum(1 for g in gaps if g < PERIOD / 4)),
            'stall_ms': lateness[first] * 1e3, 'shifted_ms': data['shifted'] * 1e3}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--stall', type=float, default=0.3, help='SIGSTOP length [s]')
    parser.add_argument('--repeat', type=int, default=3, help='runs per policy')
    args = parser.parse_args(argv)
    results: dict[str, dict[str, float]] = {}
    for policy in ('shift', 'catch_up'):
        runs = [run_once(policy, args.stall) for _ in range(args.repeat)]
        results[policy] = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        results[policy]['spread_back_ms'] = (max(r['back_on_schedule_ms'] for r in runs)
                                             - min(r['back_on_schedule_ms'] for r in runs))
    print(f'bench_stall: SIGSTOP {args.stall * 1e3:.0f} ms mid-stream, T = {PERIOD * 1e3:g} ms, '
          f'median of {args.repeat} runs per policy')
    header = ('policy', 'back on schedule [ms]', 'spread [ms]', 'burst samples', 'stall [ms]',
              're-timed [ms]')
    print('  '.join(f'{h:>22}' for h in header))
    for policy, r in results.items():
        cells = (policy, f'{r["back_on_schedule_ms"]:.2f}', f'{r["spread_back_ms"]:.2f}',
                 f'{r["burst_samples"]:.0f}', f'{r["stall_ms"]:.1f}', f'{r["shifted_ms"]:.1f}')
        print('  '.join(f'{c:>22}' for c in cells))
    shift, catch = results['shift'], results['catch_up']
    print(f'burst: shift {shift["burst_samples"]:.0f} samples against catch_up '
          f'{catch["burst_samples"]:.0f} in the same run')
    print(json.dumps({'bench': 'stall', 'stall_s': args.stall, 'results': results}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
