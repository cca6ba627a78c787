"""Timing of the 2 ms command stream beside cyclictest and an rclpy timer (issue 4, "Speed").

What is measured
----------------
Three ways of doing something every T = 2 ms, one after the other in the
same run, each for ``--samples N`` periods (default 5000, i.e. 10 s each):

1. **DeadlineStreamer** (ours): a child process with an rclpy node publishing
   ``sensor_msgs/JointState`` (3 joints) on a reliable, keep-last depth-1000
   topic from :class:`ff_common.deadline.DeadlineStreamer`'s own thread,
   while the main thread spins a SingleThreadedExecutor (as the compensator
   node does). Lateness is the streamer's own per-sample record: publish
   start time minus due time ``t0 + n T`` on the monotonic clock.
2. **create_timer**: a child process with the same node, publisher and
   message, publishing from ``create_timer(0.002, cb)`` spun by a
   SingleThreadedExecutor (what ``rclpy.spin`` runs) until N callbacks have
   run. Lateness of callback n (n = 0, 1, ...) is its start time minus the
   ideal time ``t0 + n T`` (t0 = timer creation + T), clamped at 0 as the
   streamer clamps; the period error is the interval between consecutive
   callbacks minus T. rcl timers do not catch up: a stall drops ticks
   instead of firing them late, so sample n of a stream driven by it is
   published at callback n, and every dropped tick makes all later samples
   one period later. "missed" counts the ticks the wall time covered
   (``floor((t_last - t0) / T) + 1``) minus the callbacks that ran.
3. **cyclictest** (Debian rt-tests): ``cyclictest -m -i 2000 -l N -q -h H``,
   one C thread sleeping to absolute deadlines with ``clock_nanosleep``. Its
   latency (wakeup time minus due time) is the same quantity as our
   lateness, for a C thread instead of a Python one: it is the floor that
   the scheduler of this machine allows. Percentiles come from its 1 us
   histogram (samples beyond H us count as overflow; max is its own). When
   cyclictest is missing it is installed with apt-get if running as root,
   otherwise skipped with a message. It runs at the default policy
   (SCHED_OTHER, no ``-p``), as our Python threads do.

cyclictest skips the cycles a stall made it miss (one long sample per
stall), while the streamer publishes every overdue sample at once (a stall
of S ms leaves about S / T late samples). So besides all samples the table
has a "wakeups only" row for the streamer: the samples its thread slept for
(the previous publish ended before the sample was due), leaving out the
catch-up samples; that row is the like-for-like one beside cyclictest.

Delivery: each ROS case has a subscriber in a separate process (same QoS)
counting messages; "delivered" is received / N. The publisher waits until
the subscriber is matched before starting, and for all samples to be acked
before it exits.

CPU: each ROS publisher child reads ``os.times()`` (user + sys, all threads
of the process, DDS threads included) at the first and last sample and
reports the difference over the same wall interval, as % of one core.
For cyclictest it is the ``RUSAGE_CHILDREN`` user + sys of its whole run.

This is a small noisy 2-core VM: compare the ratios of the methods measured
in the same run, not the absolute numbers.

Output: a table (method | p50 | p90 | p99 | p99.9 | max (ms) | late>T/2 |
delivered | CPU %), the ratios, and, last, one JSON line (also written to
``--json PATH`` when given).

Run::

    make build && tools/with_env python bench/bench_stream.py [--samples N] [--json PATH]

The ROS domain is ``ROS_DOMAIN_ID`` from the environment, or a random one in
150..200; discovery is limited to localhost.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import platform
import random
import re
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for _pkg in ('ff_common', 'servo_sim'):
    sys.path.insert(0, str(ROOT / 'src' / _pkg))

PERIOD = 0.002
PERIOD_NS = 2_000_000
TOPIC = 'bench_stream'
QOS_DEPTH = 1000
JOINTS = ['joint_1', 'joint_2', 'joint_3']
QUANTILES = (50.0, 90.0, 99.0, 99.9)
HIST_US = 100_000          # cyclictest histogram range, us
START_DELAY = 0.2          # s between subscriber match and the first sample


# --------------------------------------------------------------------------- helpers

def percentiles(values: list[float]) -> dict[str, float]:
    """p50/p90/p99/p99.9/max of ``values`` (seconds in, milliseconds out)."""
    import numpy as np
    if not values:
        return dict.fromkeys(('p50', 'p90', 'p99', 'p99.9', 'max'), math.nan)
    arr = np.asarray(values) * 1e3
    out = {f'p{q:g}': float(np.percentile(arr, q)) for q in QUANTILES}
    out['max'] = float(arr.max())
    return out


def cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system


def _ros_setup():
    """Import rclpy and the messages (the environment is set by the parent)."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    qos = QoSProfile(depth=QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
    return rclpy, qos


def _make_rows(n: int) -> list[list[float]]:
    import numpy as np
    t = np.arange(n) * PERIOD
    return np.column_stack([np.sin(t), np.cos(t), 0.1 * t]).tolist()


def _stamp(ns: int):
    from builtin_interfaces.msg import Time
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _wait_for_subscriber(node, pub, executor, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while pub.get_subscription_count() < 1:
        if time.monotonic() > end:
            raise RuntimeError(f'no subscriber matched on {pub.topic_name} within {timeout:g} s')
        executor.spin_once(timeout_sec=0.05)


def _wait_acked(pub, timeout: float = 10.0) -> bool:
    from rclpy.duration import Duration
    try:
        return bool(pub.wait_for_all_acked(Duration(seconds=timeout)))
    except Exception:  # not every RMW implements it; fall back to a grace period
        time.sleep(1.0)
        return False


# --------------------------------------------------------------------------- children

def child_subscriber() -> int:
    """Count messages on TOPIC; print READY, then a JSON result when stdin closes."""
    rclpy, qos = _ros_setup()
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('bench_stream_sub')
    count = [0]
    delays: list[float] = []

    def on_msg(msg: JointState) -> None:
        now = time.time_ns()
        count[0] += 1
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        delays.append((now - stamp) * 1e-9)

    node.create_subscription(JointState, TOPIC, on_msg, qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    done = threading.Event()

    def watch_stdin() -> None:
        sys.stdin.read()          # returns at EOF: the parent closed our stdin
        done.set()

    threading.Thread(target=watch_stdin, daemon=True).start()
    print('READY', flush=True)
    try:
        while not done.is_set():
            executor.spin_once(timeout_sec=0.05)
        # Drain what is already queued.
        for _ in range(200):
            executor.spin_once(timeout_sec=0.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    result = {'received': count[0], 'receive_delay_ms': percentiles(delays),
              'cpu_total_s': cpu_seconds()}
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    print('RESULT ' + json.dumps(result), flush=True)
    return 0


def child_deadline(samples: int) -> int:
    """Stream ``samples`` JointStates with DeadlineStreamer; print a JSON result."""
    rclpy, qos = _ros_setup()
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.task import Future
    from sensor_msgs.msg import JointState

    from ff_common.deadline import DeadlineStreamer
    rclpy.init()
    node = rclpy.create_node('bench_stream_deadline')
    pub = node.create_publisher(JointState, TOPIC, qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    _wait_for_subscriber(node, pub, executor)
    rows = _make_rows(samples)
    cpu = {}
    starts: list[int] = []
    ends: list[int] = []

    def publish(n: int, due_ns: int) -> None:
        starts.append(time.monotonic_ns())
        if n == 0:
            cpu['t0'], cpu['c0'] = time.monotonic(), cpu_seconds()
        msg = JointState()
        msg.header.stamp = _stamp(due_ns)
        msg.name = JOINTS
        msg.position = rows[n]
        pub.publish(msg)
        ends.append(time.monotonic_ns())
        if n == samples - 1:
            cpu['t1'], cpu['c1'] = time.monotonic(), cpu_seconds()

    done = Future()
    streamer = DeadlineStreamer(PERIOD, samples, publish,
                                on_done=lambda stats: done.set_result(stats))
    streamer.start(delay=START_DELAY)
    # The main thread spins the executor while the stream thread publishes,
    # as the compensator node does.
    executor.spin_until_future_complete(done, timeout_sec=samples * PERIOD * 20 + 30)
    streamer.stop()
    streamer.join(5.0)
    acked = _wait_acked(pub)
    stats = streamer.stats
    wall = cpu.get('t1', math.nan) - cpu.get('t0', math.nan)
    # Wakeups: samples the thread slept for (the previous publish ended before
    # this one was due); the others are catch-up samples after a stall. The
    # wakeups are what cyclictest counts, since it skips overdue cycles.
    lat = stats.lateness
    wakeups = []
    if lat:
        t0 = starts[0] - round(lat[0] * 1e9)
        wakeups = [x for n, x in enumerate(lat)
                   if n == 0 or ends[n - 1] < t0 + n * PERIOD_NS]
    result = {
        'published': stats.published, 'late': stats.late,
        'lateness_ms': percentiles(stats.lateness),
        'wakeups': len(wakeups), 'wakeup_late': sum(x > stats.late_threshold for x in wakeups),
        'wakeup_lateness_ms': percentiles(wakeups),
        # ends is one short when a publish raised (reported as 'error')
        'publish_call_ms': percentiles([(e - b) * 1e-9
                                        for b, e in zip(starts, ends, strict=False)]),
        'cpu_s': cpu.get('c1', math.nan) - cpu.get('c0', math.nan), 'wall_s': wall,
        'acked': acked, 'error': repr(streamer.error) if streamer.error else None,
        'cpu_total_s': cpu_seconds(),
    }
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    print('RESULT ' + json.dumps(result), flush=True)
    return 0


def child_timer(samples: int) -> int:
    """Publish ``samples`` JointStates from create_timer(T); print a JSON result."""
    rclpy, qos = _ros_setup()
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.task import Future
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('bench_stream_timer')
    pub = node.create_publisher(JointState, TOPIC, qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    _wait_for_subscriber(node, pub, executor)
    time.sleep(START_DELAY)
    rows = _make_rows(samples)
    calls: list[int] = []
    done = Future()
    cpu = {}
    state = {}

    def cb() -> None:
        now = time.monotonic_ns()
        n = len(calls)
        if n >= samples:
            return
        if n == 0:
            cpu['c0'] = cpu_seconds()
        calls.append(now)
        msg = JointState()
        msg.header.stamp = _stamp(state['t0_stamp'] + n * PERIOD_NS)
        msg.name = JOINTS
        msg.position = rows[n]
        pub.publish(msg)
        if n == samples - 1:
            cpu['c1'] = cpu_seconds()
            state['timer'].cancel()
            done.set_result(True)

    state['t0_mono'] = time.monotonic_ns() + PERIOD_NS
    state['t0_stamp'] = time.time_ns() + PERIOD_NS
    state['timer'] = node.create_timer(PERIOD, cb)
    executor.spin_until_future_complete(done, timeout_sec=samples * PERIOD * 20 + 30)
    acked = _wait_acked(pub)
    t0 = state['t0_mono']
    lateness = [max(c - (t0 + n * PERIOD_NS), 0) * 1e-9 for n, c in enumerate(calls)]
    period_err = [(b - a - PERIOD_NS) * 1e-9 for a, b in itertools.pairwise(calls)]
    ticks = (calls[-1] - t0) // PERIOD_NS + 1 if calls else 0
    result = {
        'published': len(calls),
        'late': sum(x > 0.5 * PERIOD for x in lateness),
        'lateness_ms': percentiles(lateness),
        'period_error_ms': percentiles(period_err),
        'period_error_abs_ms': percentiles([abs(x) for x in period_err]),
        'ticks_elapsed': int(ticks), 'missed_ticks': int(ticks - len(calls)),
        'cpu_s': cpu.get('c1', math.nan) - cpu.get('c0', math.nan),
        'wall_s': (calls[-1] - calls[0]) * 1e-9 if len(calls) > 1 else math.nan,
        'acked': acked, 'cpu_total_s': cpu_seconds(),
    }
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    print('RESULT ' + json.dumps(result), flush=True)
    return 0


# --------------------------------------------------------------------------- parent

def _stop(proc: subprocess.Popen, name: str) -> None:
    """End a child we started: SIGINT, then SIGTERM, then SIGKILL."""
    if proc.poll() is not None:
        return
    for sig, wait in ((signal.SIGINT, 5), (signal.SIGTERM, 3), (signal.SIGKILL, 3)):
        try:
            proc.send_signal(sig)
            proc.wait(wait)
            return
        except subprocess.TimeoutExpired:
            continue
        except ProcessLookupError:
            return
    print(f'warning: {name} (pid {proc.pid}) did not exit', file=sys.stderr)


def _result_of(text: str) -> dict | None:
    for line in text.splitlines():
        if line.startswith('RESULT '):
            return json.loads(line[len('RESULT '):])
    return None


def run_ros_case(kind: str, samples: int, env: dict) -> dict:
    """Run one publisher child (``deadline`` or ``timer``) against a subscriber child."""
    me = [sys.executable, str(Path(__file__).resolve())]
    timeout = samples * PERIOD * 10 + 90
    sub = subprocess.Popen([*me, '--child', 'sub'], env=env, stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pub = None
    try:
        line = sub.stdout.readline()
        if line.strip() != 'READY':
            raise RuntimeError(f'subscriber did not start: {line!r} {sub.stderr.read()[-2000:]}')
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        pub = subprocess.Popen([*me, '--child', kind, '--samples', str(samples)], env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        out, err = pub.communicate(timeout=timeout)
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        res = _result_of(out)
        if pub.returncode != 0 or res is None:
            raise RuntimeError(f'{kind} child failed (rc {pub.returncode}): {err[-3000:]}')
        res['cpu_process_life_s'] = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
        sub_out, sub_err = sub.communicate(input='', timeout=30)
        sub_res = _result_of(sub_out)
        if sub_res is None:
            raise RuntimeError(f'subscriber gave no result (rc {sub.returncode}): '
                               f'{sub_err[-2000:]}')
        res['received'] = sub_res['received']
        res['receive_delay_ms'] = sub_res['receive_delay_ms']
        res['cpu_pct'] = 100.0 * res['cpu_s'] / res['wall_s'] if res['wall_s'] > 0 else math.nan
        return res
    finally:
        if pub is not None:
            _stop(pub, kind)
        _stop(sub, 'subscriber')


def ensure_cyclictest() -> tuple[str | None, str]:
    """Path of cyclictest, installing rt-tests with apt-get when root; else (None, why)."""
    path = shutil.which('cyclictest')
    if path:
        return path, ''
    if os.geteuid() != 0:
        return None, 'cyclictest not found and not root: skipped (apt-get install rt-tests)'
    if not shutil.which('apt-get'):
        return None, 'cyclictest not found and no apt-get: skipped'
    print('cyclictest not found: apt-get update && apt-get install -y rt-tests ...', flush=True)
    env = dict(os.environ, DEBIAN_FRONTEND='noninteractive')
    for cmd in (['apt-get', 'update', '-qq'], ['apt-get', 'install', '-y', '-qq', 'rt-tests']):
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
        if r.returncode != 0:
            return None, f'{" ".join(cmd)} failed: {r.stderr.strip()[-300:]}: cyclictest skipped'
    path = shutil.which('cyclictest')
    return (path, '') if path else (None, 'rt-tests installed but no cyclictest: skipped')


def parse_cyclictest(text: str) -> dict:
    """Histogram, summary and overflow counts of ``cyclictest -q -h H`` output."""
    hist: dict[int, int] = {}
    info: dict[str, int] = {}
    for line in text.splitlines():
        m = re.match(r'^(\d+)\s+(\d+)\s*$', line)
        if m:
            hist[int(m.group(1))] = int(m.group(2))
            continue
        m = re.match(r'^# (Total|Min Latencies|Avg Latencies|Max Latencies|Histogram Overflows):'
                     r'\s+(\d+)', line)
        if m:
            info[m.group(1)] = int(m.group(2))
        m = re.search(r'C:\s*(\d+)\s+Min:\s*(\d+)\s+Act:\s*(\d+)\s+Avg:\s*(\d+)'
                      r'\s+Max:\s*(\d+)', line)
        if m:  # summary line of a run without -h
            info.update({'Total': int(m.group(1)), 'Min Latencies': int(m.group(2)),
                         'Avg Latencies': int(m.group(4)), 'Max Latencies': int(m.group(5))})
    return {'hist': hist, **info}


def late_wakeups(parsed: dict, threshold_us: float) -> tuple[int, int]:
    """(late, total) wake-ups of a :func:`parse_cyclictest` histogram: later than
    ``threshold_us`` [us], the histogram's overflows counted late."""
    hist, overflow = parsed['hist'], parsed.get('Histogram Overflows', 0)
    late = sum(c for us, c in hist.items() if us > threshold_us) + overflow
    return late, sum(hist.values()) + overflow


def run_cyclictest(samples: int) -> dict:
    path, why = ensure_cyclictest()
    if path is None:
        return {'skipped': why}
    cmd = [path, '-m', '-i', '2000', '-l', str(samples), '-q', '-h', str(HIST_US)]
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=samples * PERIOD * 10 + 60)
    finally:
        _stop(proc, 'cyclictest')
    wall = time.monotonic() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        return {'skipped': f'cyclictest failed (rc {proc.returncode}): {err.strip()[-300:]}'}
    p = parse_cyclictest(out)
    hist, overflow = p['hist'], p.get('Histogram Overflows', 0)
    late, n = late_wakeups(p, PERIOD * 0.5e6)
    lat = {}
    if hist:
        # Percentiles from the 1 us histogram (nearest rank); overflow bins sit at H.
        keys = sorted(hist)
        for q in QUANTILES:
            rank, acc, val = math.ceil(q / 100 * n), 0, float(HIST_US)
            for k in keys:
                acc += hist[k]
                if acc >= rank:
                    val = float(k)
                    break
            lat[f'p{q:g}'] = val * 1e-3
    else:
        lat.update({f'p{q:g}': math.nan for q in QUANTILES})
        late = None
    lat['max'] = p.get('Max Latencies', math.nan) * 1e-3
    cpu_s = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
    return {'command': ' '.join(cmd), 'loops': n, 'late': late, 'overflows': overflow,
            'lateness_ms': lat, 'avg_ms': p.get('Avg Latencies', math.nan) * 1e-3,
            'min_ms': p.get('Min Latencies', math.nan) * 1e-3,
            'cpu_s': cpu_s, 'wall_s': wall, 'cpu_pct': 100.0 * cpu_s / wall}


def _fmt(x, spec: str = '.3f') -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return 'n/a'
    return format(x, spec)


def _ratio(a, b) -> float:
    if a is None or b is None or not b or math.isnan(a) or math.isnan(b):
        return math.nan
    return a / b


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--samples', type=int, default=5000,
                        help='samples (periods of 2 ms) per method (default 5000 = 10 s)')
    parser.add_argument('--json', type=Path, help='also write the JSON result to this file')
    parser.add_argument('--child', choices=('sub', 'deadline', 'timer'), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.samples < 2:
        parser.error('--samples must be >= 2')
    if args.child == 'sub':
        return child_subscriber()
    if args.child == 'deadline':
        return child_deadline(args.samples)
    if args.child == 'timer':
        return child_timer(args.samples)

    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(random.randint(150, 200)))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    n = args.samples
    print(f'bench_stream: T = {PERIOD * 1e3:g} ms, {n} samples per method '
          f'({n * PERIOD:g} s each), ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}, '
          f'{os.cpu_count()} CPUs, {platform.python_implementation()} {platform.python_version()}',
          flush=True)
    t_start = time.monotonic()
    results: dict[str, dict] = {}
    for name, fn in (('deadline_streamer', lambda: run_ros_case('deadline', n, env)),
                     ('create_timer', lambda: run_ros_case('timer', n, env)),
                     ('cyclictest', lambda: run_cyclictest(n))):
        print(f'  running {name} ...', flush=True)
        try:
            results[name] = fn()
        except Exception as exc:  # report and go on with the other methods
            results[name] = {'skipped': f'failed: {exc}'}
        if 'skipped' in results[name]:
            print(f'  {name}: {results[name]["skipped"]}', flush=True)

    head = (f'{"method":<18} | {"p50":>7} | {"p90":>7} | {"p99":>7} | {"p99.9":>7} | '
            f'{"max (ms)":>8} | {"late>T/2":>8} | {"delivered":>11} | {"CPU %":>6}')
    print()
    print('lateness (start of publish / callback / wakeup minus due time), ms')
    print(head)
    print('-' * len(head))
    for name, r in results.items():
        if 'skipped' in r:
            print(f'{name:<18} | skipped: {r["skipped"]}')
            continue
        lat = r['lateness_ms']
        if 'received' in r:
            delivered = f'{r["received"]}/{n}'
        else:
            delivered = 'n/a'
        print(f'{name:<18} | {_fmt(lat["p50"]):>7} | {_fmt(lat["p90"]):>7} | '
              f'{_fmt(lat["p99"]):>7} | {_fmt(lat["p99.9"]):>7} | {_fmt(lat["max"], ".2f"):>8} | '
              f'{_fmt(r.get("late"), "d"):>8} | {delivered:>11} | '
              f'{_fmt(r.get("cpu_pct"), ".1f"):>6}')
        if 'wakeup_lateness_ms' in r:
            w = r['wakeup_lateness_ms']
            print(f'{"  wakeups only":<18} | {_fmt(w["p50"]):>7} | {_fmt(w["p90"]):>7} | '
                  f'{_fmt(w["p99"]):>7} | {_fmt(w["p99.9"]):>7} | {_fmt(w["max"], ".2f"):>8} | '
                  f'{_fmt(r["wakeup_late"], "d"):>8} | {str(r["wakeups"]) + " wakeups":>11} |')
    ct = results.get('create_timer', {})
    if 'period_error_ms' in ct:
        pe = ct['period_error_ms']
        print(f'\ncreate_timer period error (interval - T), ms: p50 {_fmt(pe["p50"])}, '
              f'p90 {_fmt(pe["p90"])}, p99 {_fmt(pe["p99"])}, p99.9 {_fmt(pe["p99.9"])}, '
              f'max {_fmt(pe["max"], ".2f")}')
        print(f'create_timer: {ct["published"]} callbacks over {ct["wall_s"]:.3f} s = '
              f'{ct["ticks_elapsed"]} ticks of T: {ct["missed_ticks"]} ticks missed '
              '(rcl timers skip, never catch up), so every later sample is that much late')
    ds = results.get('deadline_streamer', {})
    if 'lateness_ms' in ds:
        print(f'deadline_streamer: {ds["published"]} published over {ds["wall_s"]:.3f} s '
              f'(ideal {(n - 1) * PERIOD:.3f} s), every overdue sample published, in order; '
              f'{ds["published"] - ds["wakeups"]} were catch-up samples after a stall; '
              f'publish() call p50 {_fmt(ds["publish_call_ms"]["p50"])} ms, '
              f'p99 {_fmt(ds["publish_call_ms"]["p99"])} ms')
    cy = results.get('cyclictest', {})
    if 'lateness_ms' in cy:
        print(f'cyclictest: {cy["command"]}; avg {cy["avg_ms"]:.3f} ms, '
              f'{cy["overflows"]} beyond {HIST_US / 1000:g} ms')
    for name in ('deadline_streamer', 'create_timer'):
        r = results.get(name, {})
        if 'receive_delay_ms' in r:
            d = r['receive_delay_ms']
            print(f'{name}: subscriber receive time - due stamp, ms: p50 {_fmt(d["p50"])}, '
                  f'p99 {_fmt(d["p99"])}, max {_fmt(d["max"], ".2f")}')

    ratios: dict[str, float] = {}
    if 'lateness_ms' in ds:
        for base in ('create_timer', 'cyclictest'):
            b = results.get(base, {})
            if 'lateness_ms' not in b:
                continue
            for q in ('p50', 'p99', 'max'):
                ratios[f'ours_vs_{base}_{q}'] = _ratio(ds['lateness_ms'][q], b['lateness_ms'][q])
            ratios[f'ours_vs_{base}_cpu'] = _ratio(ds.get('cpu_pct'), b.get('cpu_pct'))
        if 'lateness_ms' in cy:
            for q in ('p99', 'max'):
                ratios[f'ours_wakeups_vs_cyclictest_{q}'] = _ratio(ds['wakeup_lateness_ms'][q],
                                                                   cy['lateness_ms'][q])
        if 'late' in ct:
            ratios['ours_vs_create_timer_late'] = _ratio(float(ds['late']), float(ct['late']))
    print('\nratios (ours = deadline_streamer; < 1 means ours is less late / cheaper):')
    for label, prefix in (('all samples vs create_timer', 'ours_vs_create_timer_'),
                          ('all samples vs cyclictest', 'ours_vs_cyclictest_'),
                          ('wakeups only vs cyclictest', 'ours_wakeups_vs_cyclictest_')):
        keys = [k for k in ratios if k.startswith(prefix)]
        if keys:
            print(f'  {label:<27}: ' + ', '.join(
                f'{k[len(prefix):]} x{_fmt(ratios[k], ".3g")}' for k in keys))
    print(f'(total {time.monotonic() - t_start:.1f} s; '
          'one noisy VM: compare ratios, not absolutes)')

    record = {'bench': 'stream', 'period_s': PERIOD, 'samples': n, 'qos_depth': QOS_DEPTH,
              'cpus': os.cpu_count(), 'python': platform.python_version(),
              'ros_domain_id': int(env['ROS_DOMAIN_ID']), 'results': results, 'ratios': ratios}
    line = json.dumps(record, allow_nan=True)
    # NaN is not JSON: write null instead.
    line = re.sub(r'\bNaN\b', 'null', line)
    print(line)
    if args.json:
        args.json.write_text(line + '\n')
    failed = [k for k in ('deadline_streamer', 'create_timer') if 'skipped' in results[k]]
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
