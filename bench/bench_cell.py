"""Cell paths (issue 10, "Measure"): goal -> first command; loss at a keep-latest controller.

What is measured
----------------
**1. Goal received -> first command** (no added load). The compensator runs as a
real process (``ff_compensator node``) with
``command_topic:=/forward_position_controller/commands``, ``command_joints`` = the
trajectory's joints, ``start_delay:=0.0`` and ``wait_for_subscribers:=0``
(``joint_names`` unset); one process for the 3-joint scenarios (a, c), a fresh one
for the 6-joint scenario (b). This process holds one rclpy node (its executor on a
thread of its own) that plays:

* MoveIt: an rclpy ActionClient of control_msgs/action/FollowJointTrajectory on
  /ff_compensator/follow_joint_trajectory;
* the robot: sensor_msgs/JointState on ``joint_states`` every 10 ms at r[0] for
  every joint (the compensator refuses to start without fresh feedback);
* the forward controller: a subscriber of std_msgs/Float64MultiArray on
  /forward_position_controller/commands; the time is taken in the callback of
  the first message;
* the planner (the baseline): the CDR bytes of the same dense trajectory
  (``taught_data_bytes``, header.stamp 0 as the goal's) published on
  ``taught_data`` with the latched ``TAUGHT_QOS``.

Scenarios: (a) the reference scenario's taught data (the planner's default
config, 3 joints, 1782 samples at T = 2 ms) as a goal of one point per sample
(on the grid, positions only); (b) a 6-joint 60 s trajectory (30 000 samples;
slow raised cosines ``c + a (1 - cos 2 pi f t)`` from rest, as in
bench_startup.py) as such a goal; (c) the reference scenario thinned to 20
uneven points with velocities and accelerations (central differences of the
dense data: ``ff_bringup.goal_points.sparse_goal``; the compensator resamples it,
quintic). The baseline of (a) and (c) is the dense reference on the topic, that
of (b) the dense 6-joint trajectory.

Per run, on the monotonic clock of this process:

* goal, "build": the FollowJointTrajectory.Goal with one JointTrajectoryPoint
  per point (the client's Python objects); "send call": ``send_goal_async()``
  itself (rclpy serializes the goal and hands it to DDS); "send -> accepted":
  to the done callback of the goal-response future here; "send -> first
  command": from the ``send_goal_async`` call to the first command received
  (the headline); "build + send -> first": the client's whole cost included.
* topic, "encode": ``taught_data_bytes``; "publish -> first command": from the
  publish call to the first command received.
* the split of the rest, from the compensator's own log lines (rcutils wall-clock
  time stamps, against this process's ``time.time_ns()`` at the send/publish
  call and in the first command's callback; the same system clock):
  "-> received" ends at its ``<source> received (...): preparing`` line (goal:
  transport of the goal request, rclpy's deserialization into Python objects,
  the accept handshake and the execute callback; topic: transport and the raw
  callback); "received -> first command" is the rest: its worker (decoding or
  ``from_joint_trajectory``'s loop over the points and, for (c), the quintic
  resampling; ``prepare()``: the selection and the exact check; the summary
  log; the stream thread's start) and sample 0 through DDS to here. (Its
  ``streaming ...`` line is logged after sample 0 is already out, so it cannot
  split this further.)

After the first command the goal is canceled (a controlled stop) and its
result awaited (CANCELED expected), or, for the topic, ``~/stop`` is called;
then the bench waits until no command came for 0.3 s, so the next trajectory
finds the node idle. One warm-up run of each goal and of the topic per
compensator process is not counted. Runs alternate: the order is goal(a), topic, goal(c)
in even repeats and goal(c), topic, goal(a) in odd ones (b: goal, topic, then
topic, goal). Ratios are goal / topic of the medians, with the min-max of the
ratios of the runs of the same repeat.

**2. Loss of samples at a keep-latest controller, machine loaded.** Per run,
fresh processes: ``servo_sim node`` (``joint_names`` and ``initial_positions`` =
the reference scenario's joints and r[0]) and ``ff_compensator node``, in one of
two configurations:

* ``stream``: servo_sim ``command_source:=forward`` (a forward_position_controller:
  Float64MultiArray, depth 1, the newest command per 2 ms drive tick), the
  compensator ``command_topic:=/forward_position_controller/commands
  command_joints:=[...]`` (``output: stream``: it streams u every T);
* ``trajectory``: servo_sim ``command_source:=trajectory`` (a
  joint_trajectory_controller stand-in), the compensator ``output:=trajectory
  controller_action:=/joint_trajectory_controller/follow_joint_trajectory``: it
  sends the whole of u as one goal, the servo executes it from its own buffer,
  one sample per drive tick.

Other parameters are the defaults (``start_delay`` 0.2 s, ``feedback_timeout``
0.1 s). Once both are up (graph matched, then 1 s), a CPU load of 2 busy
processes (``python -c 'while True: pass'``) starts; 0.5 s later the reference
trajectory (the dense goal of (a)) is sent to the compensator's action and its
result awaited; then the bench waits for the servo's /diagnostics 'drive' status
to say ``at rest`` (parked: its counters are final) and the compensator's
'stream' status to say ``complete`` or ``stopped``; then the load is killed and
both processes are stopped (SIGTERM, then SIGKILL after 10 s). The two
configurations alternate, ``--repeat`` runs each.

Read from the servo's 'drive' status (``servo_sim.node._diagnostics``):
``skipped commands`` (commands that reached its callback and were overwritten by
a newer one before a tick: the loss the issue names), ``held (late) ticks``
(ticks with no new command mid-stream: the last one held), ``commands``
(received by its callback), ``rejected commands`` and ``steps`` (every model step:
the trajectory's ticks plus the settling ticks until it parks, about
``idle_timeout`` / T = 250 after the last command or sample). From the
compensator's 'stream' status: ``published``, ``late`` (samples more than T/2
late) and ``stalls`` (lateness beyond ``stall_budget``, 20 ms; the rest of the
stream is re-timed, ``on_stall: shift``), and for ``trajectory`` the
controller's last reported sample (``controller progress``; N - 1 = all).
"lost before the callback" = published - received: commands the depth-1
subscription overwrote inside DDS before the servo's executor took them (not
counted by the servo); "applied" = received - skipped - rejected; "lost in all"
= published - applied. Also shown: the servo's ``mid-motion command timeouts``
(its ERROR that commands stopped while the drive moved) and its saturated
joint-samples.
servo_sim reports held ticks and skipped commands only for a command stream; for
``command_source: trajectory`` its status has neither (n/a in the table): each
tick takes the next buffered sample, and its clock catches up after a late tick
with a burst, so no sample is skipped by construction.

This is a small 2-core VM and part 2 loads it on purpose: compare the ratios and
counts measured in the same run; absolute times are context. Every process gets
ROS_DOMAIN_ID = a random free domain in 150-200 (checked with
``ff_bringup.pipeline.foreign_pipeline``) and ROS_AUTOMATIC_DISCOVERY_RANGE =
LOCALHOST. Prints a table and one JSON line::

    tools/with_env python bench/bench_cell.py [--repeat 3] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for _pkg in ('ff_common', 'ff_compensator', 'trajectory_planner', 'ff_bringup'):
    sys.path.insert(0, str(ROOT / 'src' / _pkg))

from probe import ProbeNode
from ff_bringup.pipeline import executable, foreign_pipeline, ros_args
from ff_common.taught import TaughtData

PERIOD = 0.002
FORWARD = '/forward_position_controller/commands'
ACTION = '/ff_compensator/follow_joint_trajectory'
CONTROLLER_ACTION = '/joint_trajectory_controller/follow_joint_trajectory'
LOAD_PROCESSES = 2
SPARSE_POINTS = 20
BIG_SAMPLES = 30_000
LOG_FORMAT = '[{severity}] [{time}] [{name}]: {message}'
LOG_LINE = re.compile(r'^\[(\w+)\] \[(\d+)\.(\d+)\] \[([^\]]+)\]: (.*)$')
_NS = 1_000_000_000


# -- trajectories and goals -----------------------------------------------------------

def big_trajectory(n: int = BIG_SAMPLES, joints: int = 6) -> TaughtData:
    """Smooth raised cosines from rest (bench_startup.py's): a_k (1 - cos 2 pi f_k t) about c_k."""
    t = PERIOD * np.arange(n)
    amplitude = 0.2 + 0.05 * np.arange(joints)
    freq = 0.05 + 0.01 * np.arange(joints)
    centre = -0.3 + 0.1 * np.arange(joints)
    r = centre + amplitude * (1.0 - np.cos(2 * np.pi * freq * t[:, None]))
    return TaughtData(tuple(f'joint_{k + 1}' for k in range(joints)), PERIOD, r)


def _duration(ns: int) -> Any:
    from builtin_interfaces.msg import Duration

    return Duration(sec=ns // _NS, nanosec=ns % _NS)


def dense_goal(taught: TaughtData) -> Any:
    """A FollowJointTrajectory goal of one point per sample (on the grid, positions only)."""
    from control_msgs.action import FollowJointTrajectory
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    start, step = round(taught.t_start * _NS), round(taught.period * _NS)
    msg = JointTrajectory(joint_names=list(taught.joint_names))
    msg.points = [JointTrajectoryPoint(positions=row, time_from_start=_duration(start + k * step))
                  for k, row in enumerate(taught.positions.tolist())]
    return FollowJointTrajectory.Goal(trajectory=msg)


def sparse_goal(taught: TaughtData) -> Any:
    """The MoveIt-like goal: SPARSE_POINTS uneven points with velocities, accelerations."""
    from control_msgs.action import FollowJointTrajectory
    from ff_bringup.goal_client_node import trajectory_message
    from ff_bringup.goal_points import sparse_goal as thin

    return FollowJointTrajectory.Goal(trajectory=trajectory_message(thin(taught, SPARSE_POINTS)))


# -- processes --------------------------------------------------------------------------

def pick_domain(tries: int = 5) -> dict[str, str]:
    """The environment of every process: a random free ROS_DOMAIN_ID in 150-200."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    rng = random.SystemRandom()
    for _ in range(tries):
        domain = rng.randint(150, 200)
        found = foreign_pipeline(domain)
        if not found:
            os.environ['ROS_DOMAIN_ID'] = str(domain)
            env = dict(os.environ)
            env.update({'PYTHONUNBUFFERED': '1', 'RCUTILS_CONSOLE_OUTPUT_FORMAT': LOG_FORMAT})
            return env
        print(f'domain {domain} is in use ({", ".join(found)}); trying another',
              file=sys.stderr)
    raise RuntimeError(f'no free ROS domain in 150-200 after {tries} tries')


def start_node(package: str, params: dict[str, Any], env: dict[str, str],
               log: Path) -> subprocess.Popen[bytes]:
    with log.open('wb') as out:
        return subprocess.Popen([executable(package, 'node'), *ros_args(params)], env=env,
                                stdout=out, stderr=subprocess.STDOUT)


def stop_process(proc: subprocess.Popen[bytes], timeout: float = 10.0) -> None:
    """SIGTERM, then SIGKILL after ``timeout``."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


def start_load(n: int = LOAD_PROCESSES) -> list[subprocess.Popen[bytes]]:
    return [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(n)]


def stop_load(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in procs:
        stop_process(proc, timeout=2.0)


def log_events(path: Path) -> list[tuple[int, str]]:
    """(wall-clock ns, message) of each line of a node's log."""
    events = []
    for line in path.read_text(encoding='utf-8', errors='replace').splitlines():
        m = LOG_LINE.match(line)
        if m:
            events.append((int(m.group(2)) * _NS + int(m.group(3).ljust(9, '0')[:9]),
                           m.group(5)))
    return events


def log_split(events: list[tuple[int, str]], source: str, sent_ns: int,
              first_ns: int) -> dict[str, float]:
    """send -> the '<source> received' log line, and that line -> first command [s]."""
    received = next((t for t, m in events if t >= sent_ns
                     and m.startswith(f'{source} received')), None)
    if received is None or received > first_ns:
        return {}
    return {'to_received_s': (received - sent_ns) / 1e9,
            'received_to_first_s': (first_ns - received) / 1e9}


# -- this process's node ----------------------------------------------------------------

class Bench(ProbeNode):
    """MoveIt (action client), the robot (joint_states), the forward controller
    (command subscriber), the planner (taught_data) and a /diagnostics reader."""

    def __init__(self) -> None:
        from control_msgs.action import FollowJointTrajectory
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.action import ActionClient
        from std_srvs.srv import Trigger

        self.Trigger = Trigger
        super().__init__('bench_cell')
        self.client = ActionClient(self.node, FollowJointTrajectory, ACTION)
        self.stop_client = self.node.create_client(Trigger, '/ff_compensator/stop')
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.node.create_timer(0.01, self._tick)
        self._lock = threading.Lock()
        self.state_pub: Any = None
        self.command_sub: Any = None
        self.taught_pub: Any = None
        self.names: list[str] = []
        self.positions: list[float] = []
        self.first = threading.Event()
        self.first_ns = self.first_wall_ns = 0
        self.last_command = 0.0
        self.diag: dict[str, tuple[float, dict[str, str]]] = {}
        self.start_spinning()

    # the robot, the forward controller and the planner of part 1
    def robot_at(self, taught: TaughtData) -> None:
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from trajectory_msgs.msg import JointTrajectory

        from ff_compensator.node import TAUGHT_QOS

        self.JointState = JointState
        with self._lock:
            self.state_pub = self.node.create_publisher(JointState, 'joint_states', 10)
            self.names = list(taught.joint_names)
            self.positions = [float(v) for v in taught.positions[0]]
        self.command_sub = self.node.create_subscription(Float64MultiArray, FORWARD,
                                                         self._on_command, 10)
        # A publisher per compensator process: a latched trajectory of the last one
        # must not reach the next.
        self.taught_pub = self.node.create_publisher(JointTrajectory, 'taught_data', TAUGHT_QOS)

    def robot_off(self) -> None:
        with self._lock:
            pub, self.state_pub, self.names = self.state_pub, None, []
        for entity, destroy in ((pub, self.node.destroy_publisher),
                                (self.command_sub, self.node.destroy_subscription),
                                (self.taught_pub, self.node.destroy_publisher)):
            if entity is not None:
                destroy(entity)
        self.command_sub = self.taught_pub = None

    def _tick(self) -> None:
        with self._lock:
            if self.state_pub is None or not self.names:
                return
            msg = self.JointState(name=self.names, position=self.positions)
            msg.header.stamp = self.node.get_clock().now().to_msg()
            self.state_pub.publish(msg)

    def _on_command(self, msg: Any) -> None:
        now, wall = time.monotonic_ns(), time.time_ns()
        self.last_command = time.monotonic()
        if not self.first.is_set():
            self.first_ns, self.first_wall_ns = now, wall
            self.first.set()

    def _on_diag(self, msg: Any) -> None:
        now = time.monotonic()
        for status in msg.status:
            self.diag[status.name.rsplit('/', 1)[-1]] = (
                now, {kv.key: kv.value for kv in status.values})

    # waiting
    def wait_until(self, ready: Callable[[], bool], what: str, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while not ready():
            if time.monotonic() > end:
                raise RuntimeError(f'timed out after {timeout:g} s waiting for {what}')
            time.sleep(0.05)

    def wait_future(self, future: Any, what: str, timeout: float) -> Any:
        self.wait_until(future.done, what, timeout)
        return future.result()

    def wait_compensator(self) -> None:
        n = self.node
        self.wait_until(lambda: (self.client.server_is_ready()
                                 and self.stop_client.service_is_ready()
                                 and self.taught_pub.get_subscription_count() >= 1
                                 and self.command_sub.get_publisher_count() >= 1
                                 and n.count_subscribers('/joint_states') >= 1),
                        'the compensator (see its log)')
        time.sleep(0.5)                 # let the reliable handshakes settle

    def wait_cell(self, source: str) -> None:
        n = self.node
        feedback = f'{CONTROLLER_ACTION}/_action/feedback'
        self.wait_until(lambda: (self.client.server_is_ready()
                                 and n.count_publishers('/joint_states') >= 1
                                 and n.count_subscribers('/joint_states') >= 1
                                 and 'servo_sim: drive' in self.diag
                                 and (n.count_subscribers(FORWARD) >= 1 if source == 'forward'
                                      else n.count_publishers(feedback) >= 1)),
                        f'servo_sim ({source}) and the compensator (see their logs)')
        time.sleep(1.0)                 # the compensator's own discovery of the servo

    def wait_quiet(self, quiet: float = 0.3, timeout: float = 30.0) -> None:
        """Until no command came for ``quiet`` s: the stream (and its stop) has ended."""
        end = time.monotonic() + timeout
        while time.monotonic() - self.last_command < quiet and time.monotonic() < end:
            time.sleep(0.02)
        time.sleep(0.2)

    def wait_diag(self, key: str, after: float, done: Callable[[dict[str, str]], bool],
                  timeout: float = 15.0) -> dict[str, str]:
        """The first ``key`` status received after ``after`` (monotonic) for which ``done``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            got = self.diag.get(key)
            if got is not None and got[0] > after and done(got[1]):
                return got[1]
            time.sleep(0.05)
        got = self.diag.get(key)
        raise RuntimeError(f'no final {key!r} status within {timeout:g} s (last: '
                           f'{got[1] if got else None})')

    # part 1 runs
    def goal_run(self, build: Callable[[], Any], timeout: float = 60.0) -> dict[str, Any]:
        """Build and send a goal; times up to the first command; then cancel and wait."""
        from ff_bringup.goal_points import GOAL_STATUS

        self.first.clear()
        accepted = [0]
        t0 = time.monotonic_ns()
        goal = build()
        t1, wall1 = time.monotonic_ns(), time.time_ns()
        future = self.client.send_goal_async(goal)
        t2 = time.monotonic_ns()
        future.add_done_callback(lambda _f: accepted.__setitem__(0, time.monotonic_ns()))
        if not self.first.wait(timeout):
            raise RuntimeError(f'no command within {timeout:g} s of the goal')
        handle = self.wait_future(future, 'the goal response', 10.0)
        if not handle.accepted:
            raise RuntimeError('the goal was rejected')
        result = handle.get_result_async()
        self.wait_future(handle.cancel_goal_async(), 'the cancel response', 10.0)
        answer = self.wait_future(result, 'the canceled goal result', 30.0)
        self.wait_quiet()
        return {'build_s': (t1 - t0) / 1e9, 'send_call_s': (t2 - t1) / 1e9,
                'send_to_accepted_s': (accepted[0] - t1) / 1e9,
                'send_to_first_s': (self.first_ns - t1) / 1e9,
                'build_to_first_s': (self.first_ns - t0) / 1e9,
                'result': GOAL_STATUS.get(int(answer.status), str(answer.status)),
                'sent_wall_ns': wall1, 'first_wall_ns': self.first_wall_ns}

    def topic_run(self, taught: TaughtData, timeout: float = 60.0) -> dict[str, Any]:
        """Encode and publish taught_data; times up to the first command; then ~/stop."""
        from trajectory_planner.node import taught_data_bytes

        self.first.clear()
        t0 = time.monotonic_ns()
        data = taught_data_bytes(taught, 0)
        t1, wall1 = time.monotonic_ns(), time.time_ns()
        self.taught_pub.publish(data)
        t2 = time.monotonic_ns()
        if not self.first.wait(timeout):
            raise RuntimeError(f'no command within {timeout:g} s of taught_data')
        stop = self.wait_future(self.stop_client.call_async(self.Trigger.Request()),
                                '~/stop', 10.0)
        self.wait_quiet()
        return {'encode_s': (t1 - t0) / 1e9, 'publish_call_s': (t2 - t1) / 1e9,
                'publish_to_first_s': (self.first_ns - t1) / 1e9,
                'encode_to_first_s': (self.first_ns - t0) / 1e9,
                'stopped': bool(stop.success), 'bytes': len(data),
                'sent_wall_ns': wall1, 'first_wall_ns': self.first_wall_ns}

    # part 2
    def goal_to_result(self, goal: Any, timeout: float = 60.0) -> dict[str, Any]:
        from ff_bringup.goal_points import GOAL_STATUS, error_code_name

        t0 = time.monotonic()
        handle = self.wait_future(self.client.send_goal_async(goal), 'the goal response', 20.0)
        if not handle.accepted:
            return {'result': 'REJECTED', 'error_code': None, 'error_string': '',
                    'goal_s': time.monotonic() - t0}
        answer = self.wait_future(handle.get_result_async(), 'the goal result', timeout)
        code = int(answer.result.error_code)
        return {'result': GOAL_STATUS.get(int(answer.status), str(answer.status)),
                'error_code': error_code_name(code), 'error_string': answer.result.error_string,
                'goal_s': time.monotonic() - t0}


# -- part 1 -----------------------------------------------------------------------------

def _goal_order(names: list[str], i: int) -> list[str]:
    """Alternate: the listed order in even repeats, reversed in odd ones."""
    return names if i % 2 == 0 else names[::-1]


def measure_first_command(bench: Bench, env: dict[str, str], logs: Path, repeat: int,
                          quick: bool) -> dict[str, Any]:
    """Part 1: per compensator process, goal runs and topic runs, alternating."""
    reference = _reference()
    groups = [('3 joints', reference, {'a': lambda: dense_goal(reference),
                                       'c': lambda: sparse_goal(reference)})]
    if not quick:
        big = big_trajectory()
        groups.append(('6 joints', big, {'b': lambda: dense_goal(big)}))
    out: dict[str, Any] = {}
    for label, taught, goals in groups:
        log = logs / f'ff_compensator_{len(taught.joint_names)}joints.log'
        runs = _first_command_runs(bench, env, log, taught, goals, repeat)
        events = log_events(log)
        for name, items in runs.items():
            source = 'taught_data' if name == 'topic' else 'follow_joint_trajectory'
            for r in items:
                r.update(log_split(events, source, r['sent_wall_ns'], r['first_wall_ns']))
        out[label] = {'points': taught.n_samples, 'joints': len(taught.joint_names),
                      'log': str(log), 'runs': runs}
    return out


def _first_command_runs(bench: Bench, env: dict[str, str], log: Path, taught: TaughtData,
                        goals: dict[str, Callable[[], Any]],
                        repeat: int) -> dict[str, list[dict[str, Any]]]:
    params = {'command_topic': FORWARD, 'command_joints': list(taught.joint_names),
              'start_delay': 0.0, 'wait_for_subscribers': 0}
    proc = start_node('ff_compensator', params, env, log)
    bench.robot_at(taught)
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in [*goals, 'topic']}
    try:
        bench.wait_compensator()
        for build in goals.values():                        # warm-up, not counted
            bench.goal_run(build)
        bench.topic_run(taught)
        order = list(goals)
        order.insert(1, 'topic')                             # a, topic, c / b, topic
        for i in range(repeat):
            for name in _goal_order(order, i):
                runs[name].append(bench.topic_run(taught) if name == 'topic'
                                  else bench.goal_run(goals[name]))
    except Exception:
        print(f'failed; compensator log {log}:\n' + log.read_text()[-4000:], file=sys.stderr)
        raise
    finally:
        bench.robot_off()
        stop_process(proc)
    return runs


def _reference() -> TaughtData:
    from ff_bringup.goal_points import reference_taught

    return reference_taught()


# -- part 2 -----------------------------------------------------------------------------

def loss_run(bench: Bench, env: dict[str, str], logs: Path, taught: TaughtData, config: str,
             index: int) -> dict[str, Any]:
    """One loaded run of ``config`` ('stream' or 'trajectory') in fresh processes."""
    joints = list(taught.joint_names)
    source = 'forward' if config == 'stream' else 'trajectory'
    servo = {'command_source': source, 'joint_names': joints,
             'initial_positions': [float(v) for v in taught.positions[0]]}
    comp = ({'command_topic': FORWARD, 'command_joints': joints} if config == 'stream'
            else {'output': 'trajectory', 'controller_action': CONTROLLER_ACTION})
    logs_of = {name: logs / f'{config}_{index}_{name}.log' for name in ('servo_sim', 'comp')}
    procs: list[subprocess.Popen[bytes]] = []
    load: list[subprocess.Popen[bytes]] = []
    goal = dense_goal(taught)
    try:
        procs.append(start_node('servo_sim', servo, env, logs_of['servo_sim']))
        procs.append(start_node('ff_compensator', comp, env, logs_of['comp']))
        bench.wait_cell(source)
        load = start_load()
        time.sleep(0.5)
        sent = time.monotonic()
        result = bench.goal_to_result(goal)
        drive = bench.wait_diag('servo_sim: drive', time.monotonic(),
                                lambda v: v.get('state') == 'at rest')
        stream = bench.wait_diag('ff_compensator: stream', sent,
                                 lambda v: v.get('state') in ('complete', 'stopped'))
    except Exception:
        for path in logs_of.values():
            print(f'failed; log {path}:\n' + path.read_text()[-3000:], file=sys.stderr)
        raise
    finally:
        stop_load(load)
        for proc in reversed(procs):
            stop_process(proc)
    return {**result, 'samples': taught.n_samples, 'logs': {k: str(v) for k, v in logs_of.items()},
            'drive': drive, 'stream': stream, **_counts(drive, stream, config)}


def _int(values: dict[str, str], key: str) -> int | None:
    try:
        return int(values[key])
    except (KeyError, ValueError):
        return None


def _counts(drive: dict[str, str], stream: dict[str, str], config: str) -> dict[str, Any]:
    out: dict[str, Any] = {
        'skipped': _int(drive, 'skipped commands'), 'held': _int(drive, 'held (late) ticks'),
        'rejected': _int(drive, 'rejected commands'), 'steps': _int(drive, 'steps'),
        'timeouts': _int(drive, 'mid-motion command timeouts'),
        'late': _int(stream, 'late'), 'stalls': _int(stream, 'stalls'),
        'progress': _int(stream, 'controller progress'),
        'saturated': sum(int(v) for k, v in drive.items() if k.startswith('saturated samples ')),
        'published': None, 'received': None, 'lost_before_callback': None, 'applied': None,
        'lost': None}
    published, received = _int(stream, 'published'), _int(drive, 'commands')
    skipped, rejected = out['skipped'], out['rejected']
    if (config == 'stream' and published is not None and received is not None
            and skipped is not None and rejected is not None):
        applied = received - skipped - rejected
        out.update(published=published, received=received, applied=applied,
                   lost_before_callback=published - received, lost=published - applied)
    return out


def measure_loss(bench: Bench, env: dict[str, str], logs: Path,
                 repeat: int) -> dict[str, list[dict[str, Any]]]:
    taught = _reference()
    out: dict[str, list[dict[str, Any]]] = {'stream': [], 'trajectory': []}
    for i in range(repeat):
        for config in _goal_order(['stream', 'trajectory'], i):
            out[config].append(loss_run(bench, env, logs, taught, config, i))
    return out


# -- the table --------------------------------------------------------------------------

def summary(values: list[float]) -> dict[str, Any]:
    if not values:
        return {}
    return {'median': statistics.median(values), 'min': min(values), 'max': max(values),
            'runs': values}


def _ms(values: list[float]) -> str:
    s = summary(values)
    if not s:
        return f'{"n/a":>9}'
    return f"{s['median'] * 1e3:9.1f} [{s['min'] * 1e3:.1f}-{s['max'] * 1e3:.1f}]"


def _count(values: list[Any]) -> str:
    got = [v for v in values if v is not None]
    if not got:
        return f'{"n/a":>9}'
    return f'{statistics.median(got):9g} [{min(got):g}-{max(got):g}]'


def _ratio(goal: list[float], topic: list[float]) -> str:
    per_run = [g / t for g, t in zip(goal, topic, strict=False)]
    mid = statistics.median(goal) / statistics.median(topic)
    return f'{mid:9.2f} [{min(per_run):.2f}-{max(per_run):.2f}]'


def _key(runs: list[dict[str, Any]], key: str) -> list[float]:
    return [r[key] for r in runs if key in r]


GOAL_LABELS = {'a': '(a) reference, dense goal', 'b': '(b) 6x30000, dense goal',
               'c': f'(c) reference, {SPARSE_POINTS}-point goal'}


def first_command_rows(results: dict[str, Any]) -> list[tuple[str, str]]:
    rows: list[tuple[str, str]] = []
    for label, group in results.items():
        runs = group['runs']
        topic = runs['topic']
        title = (f'-- {label} x {group["points"]} samples (topic: '
                 f'{topic[0]["bytes"] / 1e6:.2f} MB CDR)')
        rows.append((title, ''))
        for name, goal_runs in runs.items():
            if name == 'topic':
                continue
            g = GOAL_LABELS[name]
            rows += [(f'{g}: build goal message', _ms(_key(goal_runs, 'build_s'))),
                     (f'{g}: send_goal_async call', _ms(_key(goal_runs, 'send_call_s'))),
                     (f'{g}: send -> accepted', _ms(_key(goal_runs, 'send_to_accepted_s'))),
                     (f'{g}: send -> received (its log)', _ms(_key(goal_runs, 'to_received_s'))),
                     (f'{g}: received -> first command',
                      _ms(_key(goal_runs, 'received_to_first_s'))),
                     (f'{g}: send -> first command', _ms(_key(goal_runs, 'send_to_first_s'))),
                     (f'{g}: build + send -> first command',
                      _ms(_key(goal_runs, 'build_to_first_s')))]
        rows += [('topic (dense, CDR): encode', _ms(_key(topic, 'encode_s'))),
                 ('topic: publish call', _ms(_key(topic, 'publish_call_s'))),
                 ('topic: publish -> received (its log)', _ms(_key(topic, 'to_received_s'))),
                 ('topic: received -> first command', _ms(_key(topic, 'received_to_first_s'))),
                 ('topic: publish -> first command', _ms(_key(topic, 'publish_to_first_s'))),
                 ('topic: encode + publish -> first command',
                  _ms(_key(topic, 'encode_to_first_s')))]
        for name, goal_runs in runs.items():
            if name == 'topic':
                continue
            rows += [(f'ratio {name}: goal send->first / topic publish->first',
                      _ratio(_key(goal_runs, 'send_to_first_s'),
                             _key(topic, 'publish_to_first_s'))),
                     (f'ratio {name}: goal build+send->first / topic encode+publish->first',
                      _ratio(_key(goal_runs, 'build_to_first_s'),
                             _key(topic, 'encode_to_first_s')))]
    return rows


def loss_rows(results: dict[str, list[dict[str, Any]]]) -> list[tuple[str, str]]:
    rows: list[tuple[str, str]] = []
    for config, runs in results.items():
        n = runs[0]['samples'] if runs else 0
        def col(key: str, runs: list[dict[str, Any]] = runs) -> str:
            return _count([r[key] for r in runs])

        rows += [(f'-- {config} (loaded), {n} samples', ''),
                 (f'{config}: goal results', ' '.join(r['result'] for r in runs)),
                 (f'{config}: skipped commands (overwritten)', col('skipped')),
                 (f'{config}: held (late) ticks', col('held')),
                 (f'{config}: commands published', col('published')),
                 (f'{config}: commands received by the servo', col('received')),
                 (f'{config}: lost before the callback (pub - recv)', col('lost_before_callback')),
                 (f'{config}: applied (recv - skipped - rejected)', col('applied')),
                 (f'{config}: lost in all (pub - applied)', col('lost')),
                 (f"{config}: controller's last reported sample", col('progress')),
                 (f'{config}: servo steps (N + settling ~250)', col('steps')),
                 (f'{config}: servo mid-motion command timeouts', col('timeouts')),
                 (f'{config}: compensator late samples (> T/2)', col('late')),
                 (f'{config}: compensator stalls (> 20 ms)', col('stalls')),
                 (f'{config}: saturated joint-samples', col('saturated'))]
        failed = [f"{r['result']} {r['error_code']}: {r['error_string']}" for r in runs
                  if r['result'] != 'SUCCEEDED']
        rows += [(f'{config}: not succeeded', text) for text in failed]
    return rows


def print_table(first: dict[str, Any], loss: dict[str, Any], repeat: int,
                load_before: float) -> None:
    print(f'bench_cell: median [min-max] of {repeat} run(s); times in ms; python '
          f'{platform.python_version()}, {os.cpu_count()} CPUs, load {load_before:.2f} '
          f'at the start')
    rows = first_command_rows(first) + loss_rows(loss)
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f'  {k:<{width}} {v}' if v else f'{k}')


def _strip(first: dict[str, Any]) -> dict[str, Any]:
    """The JSON of part 1: summaries per key, the runs kept."""
    out: dict[str, Any] = {}
    for label, group in first.items():
        entry: dict[str, Any] = {k: v for k, v in group.items() if k != 'runs'}
        for name, runs in group['runs'].items():
            keys = [k for k in runs[0] if k.endswith('_s')]
            entry[name] = {k: summary(_key(runs, k)) for k in keys}
            entry[name]['results'] = [r.get('result', r.get('stopped')) for r in runs]
        out[label] = entry
    return out


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split('\n\n')[0],
        epilog='Part 1: goal -> first command of a FollowJointTrajectory goal against the '
               'same trajectory on taught_data (no added load); part 2: skipped commands and '
               'held ticks at servo_sim as a forward controller (stream) and as a trajectory '
               'controller (trajectory), with 2 busy processes beside. See the docstring.')
    parser.add_argument('--repeat', type=int, default=3,
                        help='runs per measurement (and per loss configuration), default 3')
    parser.add_argument('--quick', action='store_true',
                        help='1 run each (overrides --repeat), and without scenario (b), the '
                             '6-joint 30 000-sample goal')
    args = parser.parse_args()
    repeat = 1 if args.quick else args.repeat
    if repeat < 1:
        parser.error('--repeat must be >= 1')
    load_before = os.getloadavg()[0]
    env = pick_domain()
    logs = Path(tempfile.mkdtemp(prefix='bench_cell_'))
    bench = Bench()
    t0 = time.monotonic()
    try:
        first = measure_first_command(bench, env, logs, repeat, args.quick)
        loss = measure_loss(bench, env, logs, repeat)
    finally:
        bench.close()
    print_table(first, loss, repeat, load_before)
    print(json.dumps({'bench': 'cell', 'repeat': repeat, 'quick': args.quick,
                      'domain': env['ROS_DOMAIN_ID'], 'logs': str(logs),
                      'seconds': round(time.monotonic() - t0, 1),
                      'first_command': _strip(first), 'loss': loss}))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
