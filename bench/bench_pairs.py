"""Compensator + servo pairs on this machine's cores: how many stream on time (issue 12,
target row "pairs on 2 cores with < 1 % of samples late by > 1 ms": >= 6).

What is measured
----------------
For k = 1, 2, 4, 6, 8 (``--pairs``) pairs, each pair is two real processes in the
namespace ``/pair<i>`` (``--ros-args -r __ns:=/pair<i>``): ``ff_compensator node``
(``start: on_service``, ``wait_for_subscribers: 1``, ``start_delay: 0.5`` s,
``feedback_timeout`` = the simulated cell's ``SIM_FEEDBACK_TIMEOUT``, the rest the
defaults: ``selection: paper``, T = 2 ms) and ``servo_sim node`` (``mode: lockstep``,
``joint_names`` and ``initial_positions`` of the trajectory's 6 joints at r[0],
``command_timeout`` as in the demo). Their topics (``taught_data``,
``modified_taught_data``, ``joint_states``, ``control_input``) are relative names, so
each pair talks only to itself; only ``/diagnostics`` is shared, where the statuses
carry the fully qualified node names (``/pair<i>/ff_compensator: stream``,
``/pair<i>/servo_sim: drive``). No recorder, planner or FakeRobot runs: the servo is
the robot, and its ``joint_states`` are the compensator's feedback.

This process holds one rclpy node: per pair a latched publisher of
``/pair<i>/taught_data`` (``ff_compensator.node.TAUGHT_QOS``) that sends one 6-joint
trajectory of ``--seconds`` (default 10 s, slow raised cosines from rest, within
w_max) as CDR bytes (``ff_common.cdr.encode_joint_trajectory``), a ``~/start``
client per compensator, and a ``/diagnostics`` subscriber. Per k: start the servos,
then the compensators; wait until every pair is matched and 1 s more; publish every
trajectory; wait until every compensator has prepared it (its 'selection' status; a
trajectory refused for stale or missing ``joint_states`` is sent again, up to 3
times); call every ``~/start`` at once, so the k streams run together; wait until
each stream status says ``complete`` (or ``stopped``), and up to 5 s more until its
servo has counted every command (the statuses come once a second); then SIGINT every
process (SIGTERM after 10 s, SIGKILL after 3 more).

Per pair: **late %** = the stream status' ``late`` (samples published more than
T/2 = 1 ms after their due time, the DeadlineStreamer's own count) / ``published``;
**lost** = ``published`` - the servo's ``commands``. Per k, one row: median late %
over the pairs, the worst pair, total lost, how many pairs had < 1 % late, the worst
``max lateness``, the CPU of all 2k processes over the streaming window
(``/proc/<pid>/stat`` utime + stime, in % of one core; the machine has
``os.cpu_count()`` cores), and the processes that took more than 2 s to exit after
SIGINT. The figure of the issue is the largest k whose worst pair is under 1 %
late with nothing lost.

The machine's own share, measured beside them: ``cyclictest -m -i 2000`` (Debian
rt-tests, installed by ``bench_stream.ensure_cyclictest``; a C thread that only
sleeps to 2 ms deadlines, SCHED_OTHER as the nodes) runs for the length of every
k's streams, alongside them, and once alone before the first k (row ``0``). Its
**late %** counts wake-ups more than 1 ms late, as the streams' do: what this
machine gives any thread at that load, the floor under the pairs' figures.

``--repeat`` runs each k several times (default 1); the row then gives the
median of the runs' medians, the worst pair over all runs, the total lost and
the median cyclictest figure.

Fresh ROS_DOMAIN_ID (random in 150-200, checked free with
``ff_bringup.pipeline.foreign_pipeline``) and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST;
each process's log goes to a temporary directory (printed). This is a small
loaded 2-core VM: the figures move with whatever else runs. Prints a table and one
JSON line::

    tools/with_env python bench/bench_pairs.py [--seconds 10] [--pairs 1 2 4 6 8] [--repeat 1]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for _pkg in ('ff_common', 'ff_compensator', 'servo_sim', 'ff_bringup'):
    sys.path.insert(0, str(ROOT / 'src' / _pkg))

from probe import ProbeNode
from ff_bringup.pipeline import (LOCKSTEP_COMMAND_TIMEOUT, SIM_FEEDBACK_TIMEOUT, executable,
                                 foreign_pipeline, ros_args)
from ff_common.cdr import encode_joint_trajectory

PERIOD = 0.002
JOINTS = 6
NAMES = tuple(f'joint_{k + 1}' for k in range(JOINTS))
LATE_TARGET_PERCENT = 1.0
TARGET_PAIRS = 6
EXIT_BUDGET_S = 2.0
#: How often a trajectory refused for stale feedback is sent again.
RETRIES = 3
#: cyclictest histogram range [us]; later wake-ups count as overflows (late).
CYCLICTEST_HIST_US = 100_000


def free_domain(tries: int = 5) -> int:
    """A random ROS_DOMAIN_ID in 150-200 with no pipeline on it."""
    for _ in range(tries):
        domain = random.SystemRandom().randint(150, 200)
        if not foreign_pipeline(domain):
            return domain
    raise SystemExit(f'no free ROS_DOMAIN_ID in 150-200 after {tries} tries')


def trajectory(seconds: float) -> np.ndarray:
    """(N, 6) raised cosines from rest: joint k moves a_k (1 - cos 2 pi f_k t) about c_k."""
    t = PERIOD * np.arange(round(seconds / PERIOD) + 1)
    amplitude = 0.2 + 0.05 * np.arange(JOINTS)             # rad
    freq = 0.05 + 0.01 * np.arange(JOINTS)                  # Hz: dr well below 1e-3 rad
    centre = -0.3 + 0.1 * np.arange(JOINTS)
    return centre + amplitude * (1.0 - np.cos(2 * np.pi * freq * t[:, None]))


def cpu_seconds(pid: int) -> float:
    """utime + stime of a live process (all its threads) [s]; 0 if it is gone."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class Harness(ProbeNode):
    """This process's node: the taught_data publishers, ~/start clients, /diagnostics."""

    def __init__(self, k: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from std_srvs.srv import Trigger
        from trajectory_msgs.msg import JointTrajectory

        from ff_compensator.node import TAUGHT_QOS

        self.Trigger = Trigger
        super().__init__('bench_pairs')
        self.ns = [f'/pair{i + 1}' for i in range(k)]
        self.taught = [self.node.create_publisher(JointTrajectory, f'{ns}/taught_data',
                                                  TAUGHT_QOS) for ns in self.ns]
        self.start = [self.node.create_client(Trigger, f'{ns}/ff_compensator/start')
                      for ns in self.ns]
        self.lock = threading.Lock()
        self.status: dict[str, tuple[str, dict[str, str]]] = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)
        self.start_spinning()

    def _on_diag(self, msg: Any) -> None:
        with self.lock:
            for s in msg.status:
                self.status[s.name] = (s.message, {kv.key: kv.value for kv in s.values})

    def get(self, ns: str, node: str, task: str) -> tuple[str, dict[str, str]] | None:
        with self.lock:
            return self.status.get(f'{ns}/{node}: {task}')

    def wait(self, predicate: Any, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                raise RuntimeError(f'timed out after {timeout:g} s waiting for {what}')
            time.sleep(0.05)

    def ready(self) -> bool:
        return all(p.get_subscription_count() >= 1 and c.service_is_ready()
                   and self.node.count_subscribers(f'{ns}/modified_taught_data') >= 1
                   and self.node.count_publishers(f'{ns}/joint_states') >= 1
                   and self.node.count_subscribers(f'{ns}/joint_states') >= 1
                   for ns, p, c in zip(self.ns, self.taught, self.start, strict=True))

    def publish_all(self, data: bytes) -> None:
        self.data, self.sent = data, {ns: (time.monotonic(), 1) for ns in self.ns}
        for pub in self.taught:
            pub.publish(data)

    def prepared(self) -> bool:
        """Every compensator has prepared its trajectory. One refused for want of fresh
        joint_states (its servo not heard yet, or a gap on the loaded machine) gets it
        again, at most RETRIES times, a second apart."""
        found = [self.get(ns, 'ff_compensator', 'selection') for ns in self.ns]
        for ns, pub, s in zip(self.ns, self.taught, found, strict=True):
            if s is None or 'rejected' not in s[0]:
                continue
            last, tries = self.sent[ns]
            if 'joint_states' not in s[0] or tries > RETRIES:
                raise RuntimeError(f'{ns}: {s[0]}')
            if time.monotonic() - last > 1.0:
                self.sent[ns] = (time.monotonic(), tries + 1)
                pub.publish(self.data)
        return all(s is not None and s[0].startswith(('mu =', 'uncompensated')) for s in found)

    def start_all(self, timeout: float = 10.0) -> None:
        futures = [c.call_async(self.Trigger.Request()) for c in self.start]
        self.wait(lambda: all(f.done() for f in futures), timeout, '~/start answers')
        for ns, f in zip(self.ns, futures, strict=True):
            if not f.result().success:
                raise RuntimeError(f'{ns}/ff_compensator/start: {f.result().message}')

    def streamed(self) -> bool:
        """Every stream has ended (its status says complete or stopped)."""
        for ns in self.ns:
            stream = self.get(ns, 'ff_compensator', 'stream')
            if stream is None or stream[1].get('state') not in ('complete', 'stopped'):
                return False
        return True

    def answered(self) -> bool:
        """Every servo has counted every command its compensator published."""
        for ns in self.ns:
            stream, drive = (self.get(ns, 'ff_compensator', 'stream'),
                             self.get(ns, 'servo_sim', 'drive'))
            if stream is None or drive is None or int(drive[1].get('commands', 0)) < int(
                    stream[1].get('published', 0)):
                return False
        return True


def start_pair(i: int, r0: list[float], env: dict[str, str], logs: Path
               ) -> list[tuple[str, subprocess.Popen[bytes]]]:
    ns = {'__ns': f'/pair{i + 1}'}
    servo = {'mode': 'lockstep', 'joint_names': list(NAMES), 'initial_positions': r0,
             'command_timeout': LOCKSTEP_COMMAND_TIMEOUT}
    comp = {'start': 'on_service', 'wait_for_subscribers': 1, 'start_delay': 0.5,
            'feedback_timeout': SIM_FEEDBACK_TIMEOUT}
    procs = []
    for name, pkg, params in (('servo_sim', 'servo_sim', servo),
                              ('ff_compensator', 'ff_compensator', comp)):
        with open(logs / f'pair{i + 1}_{name}.log', 'wb') as out:
            procs.append((f'pair{i + 1}/{name}', subprocess.Popen(
                [executable(pkg, 'node'), *ros_args(params, ns)], env=env, stdout=out,
                stderr=subprocess.STDOUT, start_new_session=True)))
    return procs


def stop_all(procs: list[tuple[str, subprocess.Popen[bytes]]]) -> dict[str, float]:
    """SIGINT every process, SIGTERM after 10 s, SIGKILL after 3 more; exit times [s]."""
    t0 = time.monotonic()
    for _, p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    exits: dict[str, float] = {}
    for escalate, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 3.0), (None, 3.0)):
        end = time.monotonic() + wait
        while True:
            for name, p in procs:
                if name not in exits and p.poll() is not None:
                    exits[name] = time.monotonic() - t0
            if len(exits) == len(procs) or time.monotonic() > end:
                break
            time.sleep(0.02)
        if len(exits) == len(procs):
            break
        for name, p in procs:
            if name not in exits and escalate is not None:
                p.send_signal(escalate)
    for _, p in procs:
        p.wait()
    return exits


def pair_rows(h: Harness) -> list[dict[str, Any]]:
    rows = []
    for ns in h.ns:
        stream = h.get(ns, 'ff_compensator', 'stream')
        drive = h.get(ns, 'servo_sim', 'drive')
        s = stream[1] if stream else {}
        published, late = int(s.get('published', 0)), int(s.get('late', 0))
        commands = int(drive[1].get('commands', 0)) if drive else 0
        rows.append({'pair': ns, 'state': s.get('state', 'none'), 'published': published,
                     'total': int(s.get('total', 0)), 'late': late,
                     'late_percent': 100.0 * late / published if published else 100.0,
                     'lost': max(0, published - commands), 'commands': commands,
                     'max_lateness_ms': float(s.get('max lateness [ms]', 0.0)),
                     'p99_lateness_ms': float(s.get('p99 lateness [ms]', 0.0)),
                     'stalls': int(s.get('stalls', 0))})
    return rows


class Cyclictest:
    """``cyclictest -m -i 2000`` for ``seconds``, in the background; :meth:`late_percent`
    waits for it and gives the % of its wake-ups more than 1 ms late (None: none ran)."""

    def __init__(self, seconds: float) -> None:
        from bench_stream import ensure_cyclictest

        path, self.skipped = ensure_cyclictest()
        self.proc: subprocess.Popen[str] | None = None
        if path is not None:
            loops = max(1, round(seconds / PERIOD))
            self.proc = subprocess.Popen(
                [path, '-m', '-i', str(round(PERIOD * 1e6)), '-l', str(loops), '-q',
                 '-h', str(CYCLICTEST_HIST_US)],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def late_percent(self, timeout: float = 60.0) -> float | None:
        from bench_stream import late_wakeups, parse_cyclictest

        if self.proc is None:
            return None
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.communicate()
            return None
        late, n = late_wakeups(parse_cyclictest(out), 0.5 * PERIOD * 1e6)
        return 100.0 * late / n if n else None


def run_k(k: int, data: bytes, r0: list[float], seconds: float, env: dict[str, str],
          logs: Path) -> dict[str, Any]:
    """One run of k pairs: per-pair rows, CPU over the stream, exit times."""
    procs: list[tuple[str, subprocess.Popen[bytes]]] = []
    h = Harness(k)
    error = ''
    cpu0 = cpu1 = t0 = t1 = 0.0
    cyclictest: float | None = None
    try:
        for i in range(k):
            procs += start_pair(i, r0, env, logs)
        h.wait(h.ready, 30.0 + 5.0 * k, 'every pair to come up')
        time.sleep(1.0)             # the handshakes settle, the compensators hear the servos
        h.publish_all(data)
        h.wait(h.prepared, 30.0, 'every compensator to prepare its trajectory')
        cpu0, t0 = sum(cpu_seconds(p.pid) for _, p in procs), time.monotonic()
        h.start_all()
        probe = Cyclictest(seconds)
        h.wait(h.streamed, 2.0 * seconds + 30.0, 'every stream to end')
        cpu1, t1 = sum(cpu_seconds(p.pid) for _, p in procs), time.monotonic()
        cyclictest = probe.late_percent()
        # the servos' counts come once a second: wait for the last ones (a servo that
        # never counts every command lost some)
        with contextlib.suppress(RuntimeError):
            h.wait(h.answered, 5.0, 'every servo to count every command')
    except RuntimeError as exc:               # the pairs' rows show what happened
        error = str(exc)
        print(f'k = {k}: {error} (logs in {logs})', file=sys.stderr)
    finally:
        rows = pair_rows(h)
        h.close()
        exits = stop_all(procs)
    slow = sorted(n for n, t in exits.items() if t > EXIT_BUDGET_S)
    return {'k': k, 'pairs': rows, 'error': error,
            'cpu_percent': 100.0 * (cpu1 - cpu0) / (t1 - t0) if t1 > t0 else float('nan'),
            'window_s': t1 - t0, 'exit_s_max': max(exits.values(), default=0.0),
            'slow_exits': slow, 'returncodes': {n: p.returncode for n, p in procs},
            'cyclictest_late_percent': cyclictest}


def summarize(k: int, runs: list[dict[str, Any]]) -> dict[str, Any]:
    pairs = [p for r in runs for p in r['pairs']]
    worst = max(pairs, key=lambda p: p['late_percent'])
    ok = sum(p['late_percent'] < LATE_TARGET_PERCENT for p in pairs)
    return {'k': k, 'runs': len(runs),
            'median_late_percent': statistics.median(
                statistics.median(p['late_percent'] for p in r['pairs']) for r in runs),
            'worst_late_percent': worst['late_percent'], 'worst_pair': worst['pair'],
            'lost': sum(p['lost'] for p in pairs),
            'pairs_under_target': ok, 'pairs_total': len(pairs),
            'incomplete': sum(p['state'] != 'complete' for p in pairs),
            'max_lateness_ms': max(p['max_lateness_ms'] for p in pairs),
            'cpu_percent': statistics.median(r['cpu_percent'] for r in runs),
            'slow_exits': sum(len(r['slow_exits']) for r in runs),
            'errors': [r['error'] for r in runs if r['error']],
            'cyclictest_late_percent': _median_of(r['cyclictest_late_percent'] for r in runs),
            'met': worst['late_percent'] < LATE_TARGET_PERCENT and not any(
                p['lost'] for p in pairs) and not any(r['error'] for r in runs)}


def _median_of(values: Any) -> float | None:
    got = [v for v in values if v is not None]
    return statistics.median(got) if got else None


def _pct(value: float | None) -> str:
    return '-' if value is None else f'{value:.2f}'


def print_table(rows: list[dict[str, Any]], args: argparse.Namespace, cores: int,
                alone: float | None) -> None:
    print(f'bench_pairs: k compensator + servo pairs (6 joints, lockstep, T = 2 ms, '
          f'{args.seconds:g} s streams) on {cores} cores; late = > 1 ms after due; '
          f'{args.repeat} run(s) per k')
    head = (f'{"pairs":>5} {"median late %":>14} {"worst pair late %":>24} {"lost":>6} '
            f'{"< 1 % late":>11} {"max late [ms]":>14} {"CPU % (1 core)":>15} '
            f'{"exit > 2 s":>11} {"cyclictest late %":>18}')
    print(head)
    print('-' * len(head))
    print(f'{0:>5} {"-":>14} {"-":>24} {"-":>6} {"-":>11} {"-":>14} {"-":>15} {"-":>11} '
          f'{_pct(alone):>18}')
    for r in rows:
        worst = f'{r["worst_late_percent"]:.2f} ({r["worst_pair"]})'
        under = f'{r["pairs_under_target"]}/{r["pairs_total"]}'
        print(f'{r["k"]:>5} {r["median_late_percent"]:>14.2f} {worst:>24} {r["lost"]:>6} '
              f'{under:>11} {r["max_lateness_ms"]:>14.2f} {r["cpu_percent"]:>15.0f} '
              f'{r["slow_exits"]:>11} {_pct(r["cyclictest_late_percent"]):>18}')
        if r['incomplete']:
            print(f'      {r["incomplete"]} stream(s) did not complete (see the JSON)')
    best = max((r['k'] for r in rows if r['met']), default=0)
    print(f'largest k with every pair < {LATE_TARGET_PERCENT:g} % late and nothing lost: {best} '
          f'(target >= {TARGET_PAIRS}: {"met" if best >= TARGET_PAIRS else "MISSED"})')
    print('cyclictest late %: wake-ups of a C thread sleeping to 2 ms deadlines more than 1 ms '
          'late, beside the k pairs\' streams (row 0: alone); the machine\'s own floor')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--pairs', type=int, nargs='+', default=[1, 2, 4, 6, 8])
    parser.add_argument('--repeat', type=int, default=1)
    args = parser.parse_args()
    domain = free_domain()
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env = {**os.environ, 'PYTHONUNBUFFERED': '1'}
    r = trajectory(args.seconds)
    times = np.round(PERIOD * 1e9 * np.arange(r.shape[0])).astype(np.int64)
    data = encode_joint_trajectory(NAMES, r, times)
    r0 = [float(v) for v in r[0]]
    logs = Path(tempfile.mkdtemp(prefix='bench_pairs_'))
    print(f'domain {domain}, logs in {logs}', file=sys.stderr)
    runs: dict[int, list[dict[str, Any]]] = {k: [] for k in args.pairs}
    alone = Cyclictest(args.seconds).late_percent(timeout=args.seconds * 10 + 60)
    for rep in range(args.repeat):
        for k in args.pairs:
            run_logs = logs / f'k{k}_run{rep}'
            run_logs.mkdir()
            runs[k].append(run_k(k, data, r0, args.seconds, env, run_logs))
    rows = [summarize(k, runs[k]) for k in args.pairs]
    cores = os.cpu_count() or 0
    print_table(rows, args, cores, alone)
    best = max((row['k'] for row in rows if row['met']), default=0)
    print(json.dumps({'bench': 'pairs', 'seconds': args.seconds, 'repeat': args.repeat,
                      'cores': cores, 'domain': domain, 'logs': str(logs),
                      'late_target_percent': LATE_TARGET_PERCENT, 'target_pairs': TARGET_PAIRS,
                      'pairs_met': best, 'met': best >= TARGET_PAIRS, 'rows': rows,
                      'cyclictest_alone_late_percent': alone,
                      'runs': {str(k): v for k, v in runs.items()}}))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
