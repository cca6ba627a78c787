"""A 10^6-point trajectory (issue 9): the services keep answering, the memory comes back.

The compensator process (max_samples raised to 2 000 000) gets a 2-joint,
10^6-point JointTrajectory (40 MB of CDR, built with numpy in ~0.2 s and
published as serialized bytes in ~0.05 s: rclpy would build 10^6 point
objects). From the publish until the first sample streams,
/ff_compensator/get_state is called back to back from a participant of its
own; once streaming, ~/stop ends the stream. VmRSS of the process is read
before, at the peak (VmHWM) and afterwards.

* memory: the RSS after the stopped stream exceeds the baseline by no more
  than what the node keeps on purpose (its Prepared trajectory, for a later
  ~/start, computed here in-process with the same code) plus one message's
  bytes (the DDS reader's payload buffer) plus 50 MB, and is below the peak;
* services: calls made while the trajectory is prepared (from the
  compensator's 'preparing' stream status, published when the message has
  arrived, to the first sample) are answered before that first sample: the
  executor is not blocked by the worker. How fast they answer is printed (with
  the machine's own stalls, recorded by a process that only sleeps 1 ms at a
  time), not asserted: this VM alone stalls for tens of ms, over 100 ms at
  times (bench_stream), and a busy machine more. The 40 MB are published from
  a process of their own: sent from the test process, they delay its own DDS
  traffic (the calls it times) by ~2 s.

The robot here is the test process's FakeRobot (100 Hz), so ``start_cell`` gives
the compensator ``feedback_timeout`` 1 s (``cell.FAKE_ROBOT_FEEDBACK_TIMEOUT``).
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
from lifecycle_msgs.srv import GetState
from std_srvs.srv import Trigger

from faults.cell import STREAM, Probe, joint_trajectory_cdr, start_cell
from ros_helpers import FakeRobot, Graph, ramp_trajectory

pytestmark = [pytest.mark.ros, pytest.mark.slow]

N = 10**6
MB = 1024        # kB


def _prepared_bytes(data: bytes) -> int:
    """Bytes of the arrays the node keeps after preparing ``data`` (same code, in-process)."""
    from ff_common.taught import from_cdr
    from ff_compensator.config import CompensatorConfig
    from ff_compensator.prepare import prepare

    cfg = CompensatorConfig(max_samples=2_000_000)
    taught = from_cdr(data, cfg.period, max_samples=cfg.max_samples)
    prep = prepare(taught, cfg, start=taught.positions[0])
    arrays = [v for v in vars(prep).values() if isinstance(v, np.ndarray)]
    arrays += [v for v in vars(taught).values() if isinstance(v, np.ndarray)]
    return sum(a.nbytes for a in arrays)


_PUBLISHER = r'''
import sys, time
import rclpy
from ff_compensator.node import TAUGHT_QOS
from trajectory_msgs.msg import JointTrajectory
data = open(sys.argv[1], 'rb').read()
rclpy.init()
node = rclpy.create_node('big_taught_data')
pub = node.create_publisher(JointTrajectory, 'taught_data', TAUGHT_QOS)
while pub.get_subscription_count() < 1:
    time.sleep(0.01)
print(time.monotonic(), flush=True)
pub.publish(data)
time.sleep(float(sys.argv[2]))
'''


def _publish_elsewhere(data: bytes, tmp_path) -> tuple[subprocess.Popen, float]:
    """Publish ``data`` from a process of its own, so that sending 40 MB does not slow the
    test process's own DDS traffic (the service calls and the commands it measures).
    Returns the process and the monotonic time of its publish call."""
    path = tmp_path / 'taught.cdr'
    path.write_bytes(data)
    # It stays until the test kills it: a latched sample lives only as long as its writer,
    # and 40 MB to a reader still matching on a loaded machine can take longer than 10 s.
    proc = subprocess.Popen([sys.executable, '-c', _PUBLISHER, str(path), '300'],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    return proc, float(proc.stdout.readline())


_STALL_MONITOR = r'''
import sys, time
gap = float(sys.argv[1])
print('ready', flush=True)
last = time.monotonic()
while True:
    time.sleep(0.001)
    now = time.monotonic()
    if now - last >= gap:
        print(last, now, flush=True)
    last = now
'''


class StallMonitor:
    """A process that sleeps 1 ms at a time and reports each gap of ``gap`` s or more:
    the machine's own stalls, on the monotonic clock every process shares."""

    def __init__(self, gap: float = 0.05) -> None:
        self.proc = subprocess.Popen([sys.executable, '-c', _STALL_MONITOR, str(gap)],
                                     stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None and self.proc.stdout.readline() == 'ready\n'

    def stop(self) -> list[tuple[float, float]]:
        """End it; the stalls it saw, as (start, end) monotonic times."""
        self.proc.terminate()
        out, _ = self.proc.communicate(timeout=10)
        return [(float(a), float(b)) for a, b in (line.split() for line in out.splitlines())]


def _machine_stalled(start: float, latency: float, stalls: list[tuple[float, float]]) -> bool:
    """Whether a stall of the machine overlapped the call made at ``start``."""
    return any(a < start + latency and b > start for a, b in stalls)


def _settled_rss(proc, window: float = 0.2, tolerance_kb: int = 1024) -> int:
    """VmRSS [kB] once two reads ``window`` s apart differ by less than ``tolerance_kb``
    (the allocator has given back what it will; no fixed wait)."""
    last = proc.status_kb('VmRSS')
    end = time.monotonic() + 60.0
    while time.monotonic() < end:
        time.sleep(window)
        now = proc.status_kb('VmRSS')
        if abs(now - last) < tolerance_kb:
            return now
        last = now
    pytest.fail(f'VmRSS of {proc.name} did not settle within 60 s (last {last} kB)')


def _run(launch, probe, tmp_path):
    t = time.perf_counter()
    r = ramp_trajectory(N)
    data = joint_trajectory_cdr(r)
    build = time.perf_counter() - t
    FakeRobot(probe.node, positions=r[0])
    _, comp = start_cell(launch, probe, None, compensator={'max_samples': 2_000_000})
    # A second participant for the service calls, so that the probe's own (which sends
    # the 40 MB) is not what delays them (it is not: the latency is the same from both).
    caller_graph = Graph()
    try:
        caller = Probe(caller_graph, 'latency_probe')
        caller.call(GetState, '/ff_compensator/get_state')       # the client is ready
        baseline = _settled_rss(comp)
        monitor = StallMonitor()
        sender, t0 = _publish_elsewhere(data, tmp_path)
        publish = 0.0
        calls, rss = [], [baseline]
        while not probe.commands:
            if not comp.alive():
                pytest.fail(f'the compensator exited with {comp.popen.returncode}:\n'
                            f'{comp.output()[-3000:]}')
            if time.monotonic() - t0 > 120:
                pytest.fail(f'the stream did not start within 120 s:\n{comp.output()[-3000:]}')
            t_call = time.monotonic() - t0
            # 60 s: a bound on a hung call only; how long one takes is printed, and beside
            # two busy loops the 40 MB's receipt kept one waiting for more than 10 s.
            _, latency = caller.call(GetState, '/ff_compensator/get_state', timeout=60.0)
            calls.append((t_call, latency))
            rss.append(comp.status_kb('VmRSS'))
        started = time.monotonic() - t0
        for _ in range(5):                                        # while streaming
            calls.append((time.monotonic() - t0, caller.call(
                GetState, '/ff_compensator/get_state', timeout=60.0)[1]))
    finally:
        caller_graph.close()
        if 'sender' in locals():
            sender.kill()
            sender.wait(5)
        stalls = monitor.stop() if 'monitor' in locals() else []
    response, _ = probe.call(Trigger, '/ff_compensator/stop')
    final = probe.wait_status(STREAM, lambda s: s.values.get('state') == 'stopped', 30,
                              'the stream stopped', since=t0)
    # The stop ends the stream, unless the watchdog already has: beside two busy loops
    # this process's FakeRobot once paused for more than feedback_timeout (1 s).
    assert response.success or 'feedback lost' in final.values.get('stop reason', ''), (
        f'{response.message}:\n{comp.output()[-3000:]}')
    assert int(final.values['total']) < 10_000
    peak = max(comp.status_kb('VmHWM'), *rss)
    after = _settled_rss(comp)
    kept = _prepared_bytes(data) // 1024
    preparing = probe.status(STREAM, lambda s: s.values.get('state') == 'preparing', since=t0)
    assert preparing is not None, 'no preparing status'
    received = preparing.t - t0
    during = [(t_call, lat) for t_call, lat in calls if t_call >= received]
    # Calls made after the node said 'preparing' and answered before the first sample:
    # the executor served them while the worker prepared (an ordering, not a time).
    answered_while_preparing = [(t_call, lat) for t_call, lat in during
                                if t_call + lat < started]
    latencies = [lat for t_call, lat in during if not _machine_stalled(t0 + t_call, lat, stalls)]
    excused = [(round(t, 2), round(lat * 1e3, 1)) for t, lat in during
               if _machine_stalled(t0 + t, lat, stalls)]
    print(f'\n10^6 points: {len(data) / 1e6:.1f} MB of CDR built in {build:.2f} s, published '
          f'in {publish:.3f} s; received {received:.2f} s and first sample {started:.2f} s '
          f'after publishing; get_state '
          f'calls (s after publish, latency ms): '
          f'{[(round(a, 2), round(b * 1e3, 1)) for a, b in calls]}; VmRSS before '
          f'{baseline / MB:.0f} MB, peak {peak / MB:.0f} MB, after {after / MB:.0f} MB '
          f'(Prepared arrays kept: {kept / MB:.0f} MB); machine stalls >= 50 ms '
          f'(s after publish, ms): {[(round(a - t0, 2), round((b - a) * 1e3)) for a, b in stalls]}'
          f', calls that overlapped one: {excused}')
    return {'latencies': latencies, 'while_preparing': answered_while_preparing,
            'baseline': baseline, 'peak': peak, 'after': after,
            'kept': kept, 'message': len(data) // 1024}


def test_million_point_trajectory_memory_returns(launch, probe, tmp_path):
    res = _run(launch, probe, tmp_path)
    assert res['after'] < res['peak']
    assert res['after'] - res['baseline'] <= res['kept'] + res['message'] + 50 * MB


def test_million_point_trajectory_services_answer_while_it_is_prepared(launch, probe,
                                                                         tmp_path):
    """The node's services are not blocked by a 10^6-point preparation: calls made after
    it said 'preparing' are answered before its first sample. (How fast they answer is a
    figure for a bench, not a test: a busy machine stretches it.)"""
    res = _run(launch, probe, tmp_path)
    assert res['while_preparing'], 'no service call was answered while it was prepared'
