"""Benchmark of shutdown: how long each node takes to exit after SIGINT or SIGTERM, against
a bare rclpy node in the same run.

The design rule is that every node exits within 2 s of either signal, with exit code 0
and no traceback (``ff_common.ros.spin_node``); tests/nodes/test_shutdown.py checks the
exit code and the log, and this bench the time, which a busy machine stretches.

Each node is started as ``ros2 run`` starts it, with its defaults (the recorder into a
temporary folder), and signalled once it logs ``executor: ...`` (spin_node: the node
exists and spins). The time is from ``send_signal`` to the process's exit, as the parent
sees it. The baseline is a bare rclpy process (``rclpy.init``, one node,
``rclpy.spin``, rclpy's own signal handling) signalled once it prints that it spins:
the least any rclpy node does on the way out (destroy the node and the context, leave
the DDS domain).

Prints a table and one JSON line. Usage::

    .venv/bin/python bench/bench_shutdown.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ff_bringup.pipeline import executable, fresh_domain_env

NODES = (('ff_compensator', 'node'), ('servo_sim', 'node'), ('trajectory_planner', 'node'),
         ('ff_bringup', 'record'))
SIGNALS = {'SIGINT': signal.SIGINT, 'SIGTERM': signal.SIGTERM}
#: The design's bound on a node's exit after either signal [s].
TARGET_S = 2.0
READY = 'executor: '

_BARE = r'''
import rclpy
from rclpy.executors import ExternalShutdownException
rclpy.init()
node = rclpy.create_node('bare_shutdown_floor')
node.get_logger().info('executor: single (bare rclpy node)')
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
'''


def exit_time(command: list[str], sig: int, env: dict[str, str], cwd: Path) -> float:
    """Seconds from ``sig`` to the exit of ``command``, signalled once it logs READY."""
    log = cwd / 'log.txt'
    with log.open('wb') as out:
        proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=cwd)
    try:
        end = time.monotonic() + 60.0
        while READY not in log.read_text(errors='replace'):
            if proc.poll() is not None or time.monotonic() > end:
                raise RuntimeError(f'{command[0]} never logged {READY!r}:\n'
                                   f'{log.read_text(errors="replace")[-2000:]}')
            time.sleep(0.01)
        t0 = time.monotonic()
        proc.send_signal(sig)
        proc.wait(60)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f'{command[0]} exited with {proc.returncode}')
    return elapsed


def summary(values: list[float]) -> dict[str, float | list[float]]:
    return {'median': statistics.median(values), 'min': min(values), 'max': max(values),
            'runs': values}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeat', type=int, default=3, help='runs per node and signal')
    args = parser.parse_args(argv)
    env = fresh_domain_env({k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'})
    cases = {'bare rclpy node': [sys.executable, '-c', _BARE]}
    for package, name in NODES:
        cases[f'{package} {name}'] = [executable(package, name)]
    results: dict[str, dict[str, dict[str, float | list[float]]]] = {}
    medians: dict[str, list[float]] = {}
    print(f'{"node":<28} {"signal":<8} {"median [s]":>10} {"min":>7} {"max":>7}')
    for case, command in cases.items():
        results[case] = {}
        for sig_name, sig in SIGNALS.items():
            times = []
            for _ in range(args.repeat):
                with tempfile.TemporaryDirectory() as tmp:
                    extra = ['--ros-args', '-p', f'output:={tmp}/bag'] \
                        if case == 'ff_bringup record' else []
                    times.append(exit_time(command + extra, sig, env, Path(tmp)))
            s = summary(times)
            results[case][sig_name] = s
            medians.setdefault(case, []).append(statistics.median(times))
            print(f'{case:<28} {sig_name:<8} {s["median"]:>10.3f} {s["min"]:>7.3f} '
                  f'{s["max"]:>7.3f}')
    floor = max(medians.pop('bare rclpy node'))
    slowest = max(max(m) for m in medians.values())
    print(f'slowest node median {slowest:.3f} s (target < {TARGET_S} s), bare rclpy '
          f'{floor:.3f} s')
    print(json.dumps({'bench': 'shutdown', 'repeat': args.repeat, 'target_s': TARGET_S,
                      'results': results}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
