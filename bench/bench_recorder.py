"""Recorder CPU, 3 streams at 500 Hz: batched writes against the per-message recorder
(issue 12, target row "recorder CPU, 3 streams at 500 Hz": <= 10 % of a core).

What is measured
----------------
The CPU time of one recorder process (``ff_bringup record``, the recorder only: no
other pipeline node runs) while it records three topics at 500 Hz each, like a
demo run's ``/modified_taught_data``, ``/joint_states`` and ``/control_input``:
``sensor_msgs/JointState`` with 6 joints (names, position, velocity, effort),
reliable, volatile, keep-last depth 1000 (the compensator's and the servo's
QoS). This process publishes them from a :class:`ff_common.deadline.DeadlineStreamer`
thread (one tick every 2 ms, three pre-serialized messages per tick with a fresh
header stamp, ``Publisher.publish(bytes)``); its own CPU is not counted.

Two recorder paths run in the same run, the same way (``python runner.py --ros-args
-p output:=... -p topics:=[the three]``, spun by :func:`ff_common.ros.spin_node` of
this checkout, so both get the same executor; ``--executor`` sets ``FF_EXECUTOR``
for both):

* **batched** (this checkout's ``ff_bringup/record.py``): no executor waits on the
  topics; a timer every ``batch_period`` (default 50 ms) takes the raw bytes and
  their DDS receive times and writes the batch.
* **per-message** (the baseline): ``record.py`` and ``record_config.py`` of commit
  ``BASELINE_COMMIT`` (``git show``, saved into a temporary package that imports
  this checkout's ``ff_bringup.bag``): one raw subscription callback per message
  writing into the rosbags writer. Kept out of the shipped recorder on purpose:
  a second write path there would be code to maintain for a benchmark only.
  Without git (or the commit) only the batched path runs.

Per run: start the recorder, wait until it subscribes to all three topics, wait
``--settle`` s (1.0), then read the recorder's ``utime + stime`` (all its threads,
DDS included) from ``/proc/<pid>/stat``, publish for ``--seconds`` (default 20),
and read it again: CPU % = CPU time / wall time of that window, in % of one core
(the clock tick is 10 ms: +-0.1 % over 20 s); "main thread" is the same for the
recorder's main thread alone (Python: executor, timers, takes and writes; the rest is
the DDS threads). Then SIGINT, and the bag is read
back: "recorded" is the messages in the bag over those published (every one must be
there), "inversions" the messages whose log time is before the previous one's in
file order (0: the file is in log-time order).

Three repeats by default (``--repeat``), the two paths alternating (old, new, new,
old, ...); each row is the median with the spread (min-max). ``--profile`` runs each
path once more under cProfile (``python -m cProfile``, the recorder's main thread)
and prints the top entries by own time.

This is a small loaded 2-core VM: compare the two paths measured in the same run;
absolute figures are context. Prints a table and one JSON line::

    tools/with_env python bench/bench_recorder.py [--seconds 20] [--repeat 3]
        [--executor events|single] [--profile]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
for _pkg in ('ff_common', 'ff_bringup'):
    sys.path.insert(0, str(ROOT / 'src' / _pkg))

from ff_bringup.pipeline import foreign_pipeline

#: The last commit with the per-message recorder (the baseline path).
BASELINE_COMMIT = '42c0dd12aeebf0ad8069c3568e10fa45d25654bc'
TOPICS = ('/modified_taught_data', '/joint_states', '/control_input')
JOINTS = 6
PERIOD = 0.002
TARGET_PERCENT = 10.0
PATHS = ('per-message', 'batched')

RUNNER = """import sys
sys.path.insert(0, {path!r})
from {module} import main
main()
"""


def free_domain(tries: int = 5) -> int:
    """A random ROS_DOMAIN_ID in 150-200 with no pipeline on it."""
    for _ in range(tries):
        domain = random.SystemRandom().randint(150, 200)
        if not foreign_pipeline(domain):
            return domain
    raise SystemExit(f'no free ROS_DOMAIN_ID in 150-200 after {tries} tries')


def make_runners(tmp: Path, baseline: str) -> dict[str, Path]:
    """A runner script per path; the baseline from ``git show`` into a temporary package."""
    runners = {'batched': tmp / 'run_batched.py'}
    runners['batched'].write_text(RUNNER.format(path=str(tmp), module='ff_bringup.record'))
    pkg = tmp / 'ff_record_baseline'
    pkg.mkdir()
    try:
        for name in ('record.py', 'record_config.py'):
            text = subprocess.run(['git', 'show', f'{baseline}:src/ff_bringup/ff_bringup/{name}'],
                                  cwd=ROOT, capture_output=True, text=True, check=True).stdout
            (pkg / name).write_text(text)
    except (OSError, subprocess.CalledProcessError) as exc:
        print(f'baseline {baseline} not available ({exc}): batched path only', file=sys.stderr)
        return runners
    (pkg / '__init__.py').write_text('')
    (pkg / 'bag.py').write_text('from ff_bringup.bag import *  # noqa: F403\n')
    runners['per-message'] = tmp / 'run_per_message.py'
    runners['per-message'].write_text(RUNNER.format(path=str(tmp),
                                                    module='ff_record_baseline.record'))
    return runners


def cpu_seconds(pid: int, thread: int | None = None) -> float:
    """utime + stime of a process (all its threads), or of one of its threads [s]."""
    stat = Path(f'/proc/{pid}/stat' if thread is None else f'/proc/{pid}/task/{thread}/stat')
    fields = stat.read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class Source:
    """Three JointState publishers in this process, fed from a DeadlineStreamer thread."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import serialize_message
        from sensor_msgs.msg import JointState

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node('bench_recorder_source', context=self.context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
        self.pubs = [self.node.create_publisher(JointState, t, qos) for t in TOPICS]
        msg = JointState(name=[f'joint_{k + 1}' for k in range(JOINTS)],
                         position=[0.1] * JOINTS, velocity=[0.2] * JOINTS, effort=[0.0] * JOINTS)
        self.template = bytes(serialize_message(msg))

    def wait_subscribed(self, proc: subprocess.Popen[bytes], timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while not all(p.get_subscription_count() >= 1 for p in self.pubs):
            if proc.poll() is not None or time.monotonic() > end:
                raise RuntimeError('the recorder did not subscribe to every topic')
            time.sleep(0.05)

    def stream(self, seconds: float) -> int:
        """Publish every topic every 2 ms for ``seconds``; the samples published."""
        from ff_common.deadline import DeadlineStreamer

        buffers = [bytearray(self.template) for _ in self.pubs]

        def publish(n: int, ns: int) -> None:
            for pub, buf in zip(self.pubs, buffers, strict=True):
                struct.pack_into('<iI', buf, 4, ns // 1_000_000_000, ns % 1_000_000_000)
                pub.publish(bytes(buf))

        streamer = DeadlineStreamer(PERIOD, round(seconds / PERIOD), publish)
        streamer.start()
        streamer.join(seconds + 30.0)
        return int(streamer.stats.published)

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def start_recorder(runner: Path, bag: Path, env: dict[str, str], log: Path,
                   profile: Path | None = None) -> subprocess.Popen[bytes]:
    prefix = ['-m', 'cProfile', '-o', str(profile)] if profile else []
    args = [sys.executable, *prefix, str(runner), '--ros-args', '-p', f'output:={bag}',
            '-p', f'topics:=[{",".join(TOPICS)}]']
    with open(log, 'wb') as out:
        return subprocess.Popen(args, env=env, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)


def stop_process(proc: subprocess.Popen[bytes], timeout: float = 15.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.wait(3.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def read_bag(bag: Path) -> dict[str, Any]:
    """Messages per topic, and log-time inversions in file order."""
    from mcap.reader import make_reader

    counts = dict.fromkeys(TOPICS, 0)
    inversions, previous = 0, -1
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            inversions += message.log_time < previous
            previous = max(previous, message.log_time)
    return {'counts': counts, 'inversions': inversions}


def run_once(source: Source, runner: Path, work: Path, env: dict[str, str], seconds: float,
             settle: float, tag: str, profile: Path | None = None) -> dict[str, Any]:
    bag, log = work / f'bag_{tag}', work / f'{tag}.log'
    proc = start_recorder(runner, bag, env, log, profile)
    try:
        source.wait_subscribed(proc)
        time.sleep(settle)
        cpu0, main0, t0 = cpu_seconds(proc.pid), cpu_seconds(proc.pid, proc.pid), time.monotonic()
        published = source.stream(seconds)
        cpu1, main1, t1 = cpu_seconds(proc.pid), cpu_seconds(proc.pid, proc.pid), time.monotonic()
        time.sleep(0.3)
    finally:
        stop_process(proc)
    text = log.read_text(errors='replace')
    executor = next((line.split('executor: ', 1)[1] for line in text.splitlines()
                     if 'executor: ' in line), 'unknown')
    found = read_bag(bag)
    return {'cpu_percent': 100.0 * (cpu1 - cpu0) / (t1 - t0),
            'main_thread_percent': 100.0 * (main1 - main0) / (t1 - t0), 'wall_s': t1 - t0,
            'published': published, 'recorded': found['counts'],
            'lost': sum(max(0, published - found['counts'].get(t, 0)) for t in TOPICS),
            'inversions': found['inversions'], 'returncode': proc.returncode,
            'executor': executor.split(' ', 1)[0], 'log': str(log)}


def summary(values: list[float]) -> dict[str, float]:
    return {'median': statistics.median(values), 'min': min(values), 'max': max(values)}


def print_profile(path: str, prof: Path, top: int = 12) -> None:
    import pstats

    print(f'\nprofile, {path} recorder (main thread, cProfile, sorted by own time):')
    pstats.Stats(str(prof)).sort_stats('tottime').print_stats(top)


def print_table(results: dict[str, dict[str, Any]], args: argparse.Namespace) -> None:
    print(f'bench_recorder: recorder CPU, {len(TOPICS)} topics x JointState ({JOINTS} joints) '
          f'at {1 / PERIOD:.0f} Hz, {args.seconds:g} s per run, {args.repeat} runs per path')
    head = (f'{"path":<12} {"executor":<9} {"CPU % of a core":>20} {"main thread %":>18} '
            f'{"recorded":>14} {"inversions":>10}')
    print(head)
    print('-' * len(head))
    for path, r in results.items():
        spread, main = (f'{c["median"]:.1f} ({c["min"]:.1f}-{c["max"]:.1f})'
                        for c in (r['cpu_percent'], r['main_thread_percent']))
        got = sum(sum(x['recorded'].values()) for x in r['runs'])
        want = sum(x['published'] * len(TOPICS) for x in r['runs'])
        inv = sum(x['inversions'] for x in r['runs'])
        print(f'{path:<12} {r["executor"]:<9} {spread:>20} {main:>18} {f"{got}/{want}":>14} '
              f'{inv:>10}')
    if len(results) == 2:
        ratio = (results['per-message']['cpu_percent']['median']
                 / max(results['batched']['cpu_percent']['median'], 1e-9))
        print(f'ratio per-message / batched (medians): {ratio:.1f}x')
    met = results['batched']['cpu_percent']['median'] <= TARGET_PERCENT
    print(f'target batched <= {TARGET_PERCENT:g} % of a core: {"met" if met else "MISSED"}')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=20.0)
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--settle', type=float, default=1.0)
    parser.add_argument('--executor', choices=('events', 'single'), default=None,
                        help='FF_EXECUTOR for both recorders (default: spin_node default)')
    parser.add_argument('--baseline', default=BASELINE_COMMIT,
                        help='commit of the per-message recorder')
    parser.add_argument('--profile', action='store_true',
                        help='one more run per path under cProfile, top entries printed')
    args = parser.parse_args()
    domain = free_domain()
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env = {**os.environ, 'PYTHONUNBUFFERED': '1'}
    if args.executor:
        env['FF_EXECUTOR'] = args.executor
    work = Path(tempfile.mkdtemp(prefix='bench_recorder_'))
    runners = make_runners(work, args.baseline)
    paths = [p for p in PATHS if p in runners]
    runs: dict[str, list[dict[str, Any]]] = {p: [] for p in paths}
    source = Source()
    try:
        for k in range(args.repeat):
            for path in (paths if k % 2 == 0 else paths[::-1]):
                runs[path].append(run_once(source, runners[path], work, env, args.seconds,
                                           args.settle, f'{path}_{k}'))
        profiles = {}
        if args.profile:
            for path in paths:
                profiles[path] = work / f'{path}.prof'
                run_once(source, runners[path], work, env, args.seconds, args.settle,
                         f'{path}_profile', profiles[path])
    finally:
        source.close()
    results = {p: {'cpu_percent': summary([r['cpu_percent'] for r in runs[p]]),
                   'main_thread_percent': summary([r['main_thread_percent'] for r in runs[p]]),
                   'executor': runs[p][0]['executor'], 'runs': runs[p]} for p in paths}
    print_table(results, args)
    for path, prof in (profiles.items() if args.profile else ()):
        print_profile(path, prof)
    print(json.dumps({'bench': 'recorder', 'seconds': args.seconds, 'repeat': args.repeat,
                      'topics': list(TOPICS), 'rate_hz': 1 / PERIOD, 'joints': JOINTS,
                      'domain': domain, 'baseline': args.baseline, 'work': str(work),
                      'target_percent': TARGET_PERCENT,
                      'met': results['batched']['cpu_percent']['median'] <= TARGET_PERCENT,
                      'results': results}))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
