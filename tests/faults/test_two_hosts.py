"""A cell across two hosts (issue 18): the servo and the compensator in two network
namespaces joined by a veth pair, DDS over UDP only.

Each test makes its own pair of namespaces (``ip netns add``), one end of a veth pair in
each (10.77.x.1/24 for the servo's host, 10.77.x.2/24 for the compensator's), lo up in
both, and removes them afterwards; without root, or where ``ip netns add`` or veth
fails, the tests are skipped. Every process runs under ``ip netns exec`` with
:data:`DDS_ENV` on top of the session's environment: SUBNET discovery (its multicast
crosses the veth), Fast DDS's built-in UDPv4 transport only (no shared memory, which
would carry the samples past a link that is down), no Fast DDS profile file (not the
localhost one tools/with_env gives LOCALHOST runs), and the session's ROS_DOMAIN_ID.

This process is on neither host, so an observer runs on each: a small rclpy script
(:data:`OBSERVER`) that prints every /diagnostics status it receives as a JSON line with
its receipt time (CLOCK_MONOTONIC, shared by all namespaces), and on the compensator's
host also publishes the taught data when told so on its stdin.

* A full stream across the link: it completes, the drive received every command the
  stream published, the samples crossed the veth (its byte counters) and no node maps a
  Fast DDS shared-memory segment. The stream's lateness is printed.
* The link taken down mid-stream (``ip -n <servo ns> link set <veth> down``): the
  compensator's watchdog sees its feedback go stale and ends the stream with a
  controlled stop ('feedback lost'), and the drive raises its ERROR 'commands stopped
  mid-motion' and holds. The detection times are printed, not asserted.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from faults.cell import (CELL_COMMAND_TIMEOUT, DRIVE, ERROR, NAMES, STREAM, Process, Status,
                         stop_processes, wait_alive)
from ros_helpers import ramp_trajectory

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
#: Seconds a process gets to exit after SIGINT before it is killed.
STOP_TIMEOUT = 5.0
#: The watchdog patience of the simulated cell (ff_bringup.pipeline.SIM_FEEDBACK_TIMEOUT):
#: a Python drive's broadcast pauses past the product's 0.1 s on a busy machine.
FEEDBACK_TIMEOUT = 0.5
#: Bounds that only end a hung test: four rclpy processes start on a loaded 2-core VM.
START_TIMEOUT = 90.0
STREAM_TIMEOUT = 120.0
#: Environment variables that would change the transports or the discovery of a node.
DROPPED_ENV = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
               'RMW_FASTRTPS_USE_QOS_FROM_XML', 'ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS',
               'ROS_DISCOVERY_SERVER', 'FASTDDS_ENVIRONMENT_FILE')
#: DDS across the link: rcl's SUBNET range (rmw_fastrtps adds no transport of its own),
#: Fast DDS 2.14's built-in transports narrowed to UDPv4 (no shared memory).
DDS_ENV = {'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
           'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4', 'PYTHONUNBUFFERED': '1'}

#: The observer on each host: every /diagnostics status as one JSON line
#: {t, name, level, message, values}, t its receipt time (time.monotonic). A line
#: 'taught N' on stdin publishes ramp_trajectory(N) on taught_data (TAUGHT_QOS); the
#: observer answers {'published': N, 't': ...}.
OBSERVER = r'''
import json, sys, threading, time
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from trajectory_msgs.msg import JointTrajectory
from ff_compensator.node import TAUGHT_QOS

sys.path.insert(0, sys.argv[1])
rclpy.init()
node = rclpy.create_node(sys.argv[2])
lock = threading.Lock()

def emit(record):
    with lock:
        sys.stdout.write(json.dumps(record) + '\n')
        sys.stdout.flush()

def on_diagnostics(msg):
    now = time.monotonic()
    for s in msg.status:
        level = s.level[0] if isinstance(s.level, bytes) else int(s.level)
        emit({'t': now, 'name': s.name, 'level': level, 'message': s.message,
              'values': {kv.key: kv.value for kv in s.values}})

node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 100)
taught = node.create_publisher(JointTrajectory, 'taught_data', TAUGHT_QOS)

def commands():
    from ros_helpers import ramp_trajectory, trajectory_msg
    for line in sys.stdin:
        word, _, arg = line.partition(' ')
        if word == 'taught':
            taught.publish(trajectory_msg(ramp_trajectory(int(arg))))
            emit({'published': int(arg), 't': time.monotonic()})

threading.Thread(target=commands, daemon=True).start()
try:
    rclpy.spin(node)
except (KeyboardInterrupt, Exception):      # SIGINT from the test, or shut down
    pass
'''

_TESTS = itertools.count(1)


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['ip', *args], capture_output=True, text=True, check=check,
                          timeout=30)


@dataclass(frozen=True)
class Host:
    """One network namespace, its end of the veth pair and its address."""

    ns: str
    veth: str
    address: str

    def link_stats(self) -> dict[str, int]:
        """The veth end's byte and packet counters (``ip -s -j link``)."""
        out = _ip('-n', self.ns, '-s', '-j', 'link', 'show', 'dev', self.veth).stdout
        stats = json.loads(out)[0]['stats64']
        return {f'{way} {what}': int(stats[way][what])
                for way in ('rx', 'tx') for what in ('bytes', 'packets')}


@dataclass(frozen=True)
class Link:
    """Two hosts joined by a veth pair."""

    servo: Host
    compensator: Host


@pytest.fixture
def link() -> Iterator[Link]:
    """Two fresh namespaces and a veth pair between them, removed after the test."""
    if os.geteuid() != 0:
        pytest.skip('making network namespaces (ip netns add) needs root')
    if shutil.which('ip') is None:
        pytest.skip('no ip command (iproute2) to make network namespaces')
    k = next(_TESTS)
    tag = f'{os.getpid()}{k}'
    subnet = f'10.77.{(os.getpid() + k) % 250 + 1}'
    servo = Host(f'ff2h-{tag}-servo', f'ff{tag}s', f'{subnet}.1')
    comp = Host(f'ff2h-{tag}-comp', f'ff{tag}c', f'{subnet}.2')
    made: list[str] = []
    try:
        for host in (servo, comp):
            done = _ip('netns', 'add', host.ns, check=False)
            if done.returncode != 0:
                pytest.skip(f'ip netns add failed (no privilege for network namespaces?): '
                            f'{done.stderr.strip()}')
            made.append(host.ns)
        done = _ip('link', 'add', servo.veth, 'type', 'veth', 'peer', 'name', comp.veth,
                   check=False)
        if done.returncode != 0:
            pytest.skip(f'no veth pair: {done.stderr.strip()}')
        for host in (servo, comp):
            _ip('link', 'set', host.veth, 'netns', host.ns)
            _ip('-n', host.ns, 'addr', 'add', f'{host.address}/24', 'dev', host.veth)
            _ip('-n', host.ns, 'link', 'set', host.veth, 'up')
            _ip('-n', host.ns, 'link', 'set', 'lo', 'up')
        yield Link(servo, comp)
    finally:
        for ns in made:          # deleting a namespace deletes its end of the veth, and so both
            _ip('netns', 'del', ns, check=False)


class Observer:
    """The statuses an observer process printed, parsed as they come."""

    def __init__(self, proc: Process) -> None:
        self.proc = proc
        self._seen = 0
        self.statuses: list[Status] = []
        self.events: list[dict[str, Any]] = []

    def _read(self) -> None:
        text = self.proc.output()
        end = text.rfind('\n') + 1
        for line in text[self._seen:end].splitlines():
            if not line.startswith('{'):
                continue                    # a log line of rclpy
            record = json.loads(line)
            if 'name' in record:
                self.statuses.append(Status(record['t'], record['name'], record['level'],
                                            record['message'], record['values']))
            else:
                self.events.append(record)
        self._seen = end

    def status(self, name: str, predicate: Callable[[Status], bool] = lambda s: True,
               since: float = -math.inf) -> Status | None:
        """The first status named ``name`` received at or after ``since`` that matches."""
        self._read()
        return next((s for s in self.statuses
                     if s.name == name and s.t >= since and predicate(s)), None)

    def event(self, key: str) -> dict[str, Any] | None:
        self._read()
        return next((e for e in self.events if key in e), None)

    def publish_taught(self, samples: int) -> None:
        stdin = self.proc.popen.stdin
        assert stdin is not None
        stdin.write(f'taught {samples}\n'.encode())
        stdin.flush()


@dataclass
class Cell:
    """The processes of one cell across the link."""

    link: Link
    servo: Process
    compensator: Process
    #: The observers on the servo's host and on the compensator's host.
    at_servo: Observer
    at_compensator: Observer

    @property
    def procs(self) -> list[Process]:
        return [self.servo, self.compensator, self.at_servo.proc, self.at_compensator.proc]

    def wait(self, observer: Observer, name: str, predicate: Callable[[Status], bool],
             what: str, timeout: float = STREAM_TIMEOUT, since: float = -math.inf) -> Status:
        found: Status = wait_alive(self.procs, lambda: observer.status(name, predicate, since),
                                   timeout, f'{name}: {what}')
        return found


def _dds_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in DROPPED_ENV}
    env.update(DDS_ENV)
    env['ROS_DOMAIN_ID'] = os.environ['ROS_DOMAIN_ID']      # the session's (tests/conftest.py)
    return env


@pytest.fixture
def on_host(link: Link, tmp_path: Path) -> Iterator[Callable[..., Process]]:
    """``on_host(host, name, argv, stdin=False)`` starts ``argv`` in ``host``'s namespace;
    every process is stopped (SIGINT, then SIGKILL) before the namespaces go (``link``
    is torn down after this fixture)."""
    procs: list[Process] = []

    def start(host: Host, name: str, argv: Sequence[str], *, stdin: bool = False) -> Process:
        log = tmp_path / f'{name}.log'
        with log.open('wb') as out:
            popen = subprocess.Popen(['ip', 'netns', 'exec', host.ns, *argv],
                                     stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                                     stdout=out, stderr=subprocess.STDOUT,
                                     env=_dds_env(), start_new_session=True)
        proc = Process(name, popen, log)
        procs.append(proc)
        return proc

    try:
        yield start
    finally:
        stop_processes(procs, STOP_TIMEOUT)
        for proc in procs:
            if proc.popen.stdin is not None:
                proc.popen.stdin.close()


def _node(package: str) -> str:
    from ff_bringup.pipeline import executable

    try:
        return executable(package, 'node')
    except Exception as exc:      # any lookup failure means: not built
        pytest.skip(f'workspace not built/sourced: {exc}')


def start_cell(link: Link, on_host: Callable[..., Process], r0: Sequence[float],
               servo: Mapping[str, Any] | None = None,
               compensator: Mapping[str, Any] | None = None) -> Cell:
    """The servo resting on ``r0`` on one host, the compensator on the other, an observer
    on each; returns once each observer hears the other host's node (DDS crosses the
    link both ways)."""
    from ff_bringup.pipeline import ros_args

    servo_node, comp_node = _node('servo_sim'), _node('ff_compensator')
    drive = {'joint_names': list(NAMES), 'initial_positions': [float(v) for v in r0],
             'mode': 'lockstep', 'command_timeout': CELL_COMMAND_TIMEOUT, **(servo or {})}
    comp = {'start_delay': 0.1, 'wait_for_subscribers': 1,
            'feedback_timeout': FEEDBACK_TIMEOUT,
            'robot_command_timeout': drive['command_timeout'], **(compensator or {})}
    observer = [sys.executable, '-c', OBSERVER, str(ROOT / 'tests')]
    cell = Cell(link,
                on_host(link.servo, 'servo_sim', [servo_node, *ros_args(drive)]),
                on_host(link.compensator, 'ff_compensator', [comp_node, *ros_args(comp)]),
                Observer(on_host(link.servo, 'observer-servo-host',
                                 [*observer, 'observer_servo_host'])),
                Observer(on_host(link.compensator, 'observer-compensator-host',
                                 [*observer, 'observer_compensator_host'], stdin=True)))
    t0 = time.monotonic()
    cell.wait(cell.at_compensator, DRIVE, lambda s: True, "the servo's status across the link",
              START_TIMEOUT)
    cell.wait(cell.at_servo, STREAM, lambda s: True, "the compensator's status across the link",
              START_TIMEOUT)
    print(f'\n[two hosts] {link.servo.ns} ({link.servo.address}) and {link.compensator.ns} '
          f'({link.compensator.address}): both sides heard across the link '
          f'{time.monotonic() - t0:.2f} s after start')
    return cell


def shm_segments(proc: Process) -> list[str]:
    """The Fast DDS shared-memory segments a process maps (/dev/shm/fastrtps_*)."""
    maps = Path(f'/proc/{proc.pid}/maps').read_text()
    return sorted({line.split()[-1] for line in maps.splitlines() if '/dev/shm/fast' in line})


def _stream_started(cell: Cell, samples: int) -> tuple[float, Status]:
    """Publish ramp_trajectory(samples) from the compensator's host; (publish time, the
    first 'streaming' status)."""
    cell.at_compensator.publish_taught(samples)
    sent = wait_alive(cell.procs, lambda: cell.at_compensator.event('published'), 30,
                      'the observer publishing the taught data')
    streaming = cell.wait(cell.at_compensator, STREAM,
                          lambda s: s.values.get('state') == 'streaming', 'the stream started')
    return float(sent['t']), streaming


def _lateness(s: Status) -> str:
    v = s.values
    return (f"{v['late']} late of {v['published']}, max lateness {v['max lateness [ms]']} ms, "
            f"p99 {v['p99 lateness [ms]']} ms, {v['stalls']} stall(s)")


def test_stream_holds_its_schedule_across_the_link(link, on_host):
    r = ramp_trajectory(2000)
    cell = start_cell(link, on_host, r[0])
    before = {h.ns: h.link_stats() for h in (link.servo, link.compensator)}
    t_sent, _ = _stream_started(cell, r.shape[0])
    # Data crosses the veth, not a shared-memory segment both namespaces could map.
    for proc in (cell.servo, cell.compensator):
        assert shm_segments(proc) == [], f'{proc.name} maps Fast DDS shared memory'
    final = cell.wait(cell.at_compensator, STREAM,
                      lambda s: s.values.get('state') in ('complete', 'stopped'),
                      'the stream ended')
    assert final.values['state'] == 'complete', final.values
    assert 'stop reason' not in final.values, final.values
    published, total = int(final.values['published']), int(final.values['total'])
    assert published == total > r.shape[0]            # r and its settling tail
    # The drive counts the commands it received; its next status after the end shows all.
    drive = cell.wait(cell.at_servo, DRIVE, lambda s: int(s.values['commands']) >= published,
                      f'the drive counting {published} commands', since=final.t)
    assert int(drive.values['commands']) == published, drive.values
    assert int(drive.values['rejected commands']) == 0, drive.values
    assert int(drive.values['mid-motion command timeouts']) == 0, drive.values
    assert int(drive.values['steps']) >= published       # lockstep: one step per command (+ hold)
    assert drive.level != ERROR, drive.message
    wait_alive(cell.procs, lambda: 'stream complete' in cell.compensator.output(), 30,
               "the compensator's 'stream complete' log line")
    after = {h.ns: h.link_stats() for h in (link.servo, link.compensator)}
    sent = after[link.compensator.ns]['tx bytes'] - before[link.compensator.ns]['tx bytes']
    answered = after[link.servo.ns]['tx bytes'] - before[link.servo.ns]['tx bytes']
    packets = (after[link.compensator.ns]['tx packets']
               - before[link.compensator.ns]['tx packets'])
    # A JointState of two joints is more than 64 bytes on the wire: the stream crossed.
    assert sent > 64 * published and answered > 64 * published, (sent, answered, published)
    print(f'[two hosts] taught data published -> stream complete at the compensator: '
          f'{final.t - t_sent:.2f} s for {published} samples ({published * 0.002:.2f} s due)')
    print(f'[two hosts] stream: {_lateness(final)}')
    print(f"[two hosts] drive: {drive.values['commands']} commands, {drive.values['steps']} "
          f'steps')
    print(f'[two hosts] veth: compensator -> servo {sent} B in {packets} packets '
          f'({sent / published:.0f} B/command), servo -> compensator {answered} B')


def test_link_down_mid_stream_both_sides_stop(link, on_host):
    r = ramp_trajectory(4000)            # 8 s: the link goes down well before the end
    # The model watchdog stays on: a frozen reading is compared with the prediction of
    # its own time (ModelWatch.residual's age), so the loss is named by the feedback
    # timeout. (Judged as if fresh, it once named it 'model residual ... the robot does
    # not follow its commands', 1 run in 5, after a stall postponed the staleness check.)
    cell = start_cell(link, on_host, r[0])
    _stream_started(cell, r.shape[0])
    under_way = cell.wait(cell.at_servo, DRIVE,
                          lambda s: s.values.get('state') == 'streaming'
                          and int(s.values['commands']) >= 1000,
                          'the drive 1000 commands into the stream')
    _ip('-n', link.servo.ns, 'link', 'set', link.servo.veth, 'down')
    t_down = time.monotonic()
    print(f"[two hosts] link down at drive command {under_way.values['commands']} "
          f'({t_down - under_way.t:.3f} s after that status)')

    # The compensator: stale feedback -> ERROR naming it, then a controlled stop.
    err = cell.wait(cell.at_compensator, STREAM,
                    lambda s: s.level == ERROR and s.message.startswith('aborted:'),
                    'an ERROR', since=t_down)
    assert 'feedback lost' in err.message, err.message
    final = cell.wait(cell.at_compensator, STREAM,
                      lambda s: s.values.get('state') in ('complete', 'stopped'),
                      'the stream ended', since=t_down)
    assert final.values['state'] == 'stopped', final.values
    assert 'feedback lost' in final.values['stop reason'], final.values
    assert int(final.values['stop from sample']) < r.shape[0]        # mid-stream
    wait_alive(cell.procs, lambda: 'stream aborted, stopping: feedback lost'
               in cell.compensator.output(), 30, "the compensator's 'stream aborted' log line")

    # The drive: no command within command_timeout while moving -> ERROR, and it holds.
    stopped = cell.wait(cell.at_servo, DRIVE, lambda s: s.level == ERROR, 'an ERROR',
                        since=t_down)
    assert 'commands stopped mid-motion' in stopped.message, stopped.message
    held = cell.wait(cell.at_servo, DRIVE,
                     lambda s: s.t > stopped.t and s.values.get('state') in ('holding', 'at rest'),
                     'the drive holding', since=stopped.t)
    assert held.level == ERROR and 'holding the last command' in held.message, held.message
    assert int(held.values['mid-motion command timeouts']) == 1, held.values
    assert held.values['commands'] == stopped.values['commands'], held.values   # none since
    assert int(held.values['commands']) < int(final.values['published'])   # the rest was lost
    wait_alive(cell.procs, lambda: 'commands stopped mid-motion' in cell.servo.output(), 30,
               "the servo's 'commands stopped mid-motion' log line")
    print(f'[two hosts] link down -> compensator ERROR received {err.t - t_down:.3f} s after '
          f'(feedback_timeout {FEEDBACK_TIMEOUT} s): {err.message!r}')
    print(f'[two hosts] link down -> drive ERROR received {stopped.t - t_down:.3f} s after '
          f'(command_timeout {CELL_COMMAND_TIMEOUT} s): {stopped.message!r}')
    print(f"[two hosts] stream stopped from sample {final.values['stop from sample']}: "
          f"{final.values['published']}/{final.values['total']} published, "
          f"{held.values['commands']} received by the drive")
