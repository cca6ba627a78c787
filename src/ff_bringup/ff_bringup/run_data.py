"""Turn a pipeline bag into arrays and the numbers users compare runs by.

:func:`load_run` reads a bag (ours, a replay's, or one recorded with Jazzy's
own rosbag2 in a real cell) into a :class:`RunData`; :func:`evaluate`
computes the tracking and Cartesian errors, peak |w| and saturated samples
with the core's evaluation helpers. No rclpy: works without a ROS graph.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from rosbags.rosbag2 import Reader

from ff_compensator.evaluation import cartesian_error, saturated_samples, tracking_error
from ff_common.taught import TrajectoryError, from_joint_trajectory

from .bag import ACCEPTED_TOPIC, CUSTOM_KEYS, TYPESTORE, BagError

__all__ = ['RunData', 'RunMetrics', 'load_run', 'evaluate', 'on_grid', 'forward_kinematics',
           'deceleration_window', 'answers', 'stream_status', 'DIAGNOSTICS_TOPIC']

DIAGNOSTICS_TOPIC = '/diagnostics'

_JOINT_STATE = 'sensor_msgs/msg/JointState'


@dataclass(frozen=True)
class Stream:
    """One JointState topic: stamps (ns), positions and velocities, columns in joint order."""

    stamps: NDArray[np.int64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]

    @property
    def count(self) -> int:
        """Number of messages."""
        return int(self.stamps.size)


@dataclass(frozen=True)
class RunData:
    """Everything a pipeline bag holds, as arrays.

    Attributes
    ----------
    path : Path
    joint_names : tuple of str
    period : float
        T in s (from taught_data).
    taught : ndarray (N, J)
        r[n] in rad.
    commands, states, inputs : Stream
        modified_taught_data (u), joint_states (y, y'), control_input (w in velocity).
    counts : dict
        Messages per topic.
    parameters, selection : dict
        From custom_data (empty if the recorder did not store them).
    scenario_text : str or None
        The planner's scenario file.
    stream : dict
        The compensator's last ``stream`` status on /diagnostics (state,
        counts, stalls, stop reason...); empty if none was recorded.
    taught_source : str
        The topic r came from: the taught data, or (a cell run, no planner)
        the compensator's accepted trajectory.
    """

    path: Path
    joint_names: tuple[str, ...]
    period: float
    taught: NDArray[np.float64]
    commands: Stream
    states: Stream
    inputs: Stream
    counts: dict[str, int]
    parameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    selection: dict[str, str] = field(default_factory=dict)
    scenario_text: str | None = None
    stream: dict[str, str] = field(default_factory=dict)
    taught_source: str = '/taught_data'

    @property
    def approach_samples(self) -> int:
        """Commands streamed before r[0]: the approach prepended from the robot's start."""
        return int(self.stream.get('approach samples', 0) or 0)

    @property
    def stop_from(self) -> int | None:
        """Index of the first command of a controlled stop, or None if the run was not stopped."""
        value = self.stream.get('stop from sample')
        return int(value) if value else None

    def parameter(self, node: str, name: str, default: Any = None) -> Any:
        """A recorded node parameter, or ``default``."""
        return self.parameters.get(node, {}).get(name, default)


def _stream(messages: list[Any], names: tuple[str, ...], topic: str) -> Stream:
    n, j = len(messages), len(names)
    stamps = np.empty(n, dtype=np.int64)
    pos = np.full((n, j), np.nan)
    vel = np.full((n, j), np.nan)
    for i, msg in enumerate(messages):
        stamps[i] = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        order = [list(msg.name).index(name) if name in msg.name else -1 for name in names]
        if -1 in order:
            raise BagError(f'{topic}: message {i} names {list(msg.name)}, expected {list(names)}')
        if len(msg.position):
            pos[i] = np.asarray(msg.position)[order]
        if len(msg.velocity):
            vel[i] = np.asarray(msg.velocity)[order]
    idx = np.argsort(stamps, kind='stable')
    return Stream(stamps[idx], pos[idx], vel[idx])


def answers(stream: Stream, commands: Stream, period: float) -> Stream:
    """The messages of a servo output ``stream`` that answer the command stream.

    A drive also publishes its state before the first command and after the
    last one (it broadcasts ``joint_states`` every T, as a
    joint_state_broadcaster does). In lockstep the answers carry their
    command's stamp, so the answers are exactly those; otherwise (a drive on
    its own clock) they are the messages of its ticks from the first command's
    stamp to one period after the last one's (the tick that first steps with it).
    """
    if stream.count == 0 or commands.count == 0:
        return stream
    exact = np.isin(stream.stamps, commands.stamps)
    if not exact.any():
        exact = ((stream.stamps >= commands.stamps[0])
                 & (stream.stamps < commands.stamps[-1] + round(period * 1e9)))
    return Stream(stream.stamps[exact], stream.position[exact], stream.velocity[exact])


def load_run(path: str | Path, *, taught_topic: str = '/taught_data',
             command_topic: str = '/modified_taught_data', state_topic: str = '/joint_states',
             input_topic: str = '/control_input') -> RunData:
    """Read a pipeline bag.

    r comes from ``taught_topic``; a bag without it (a cell run: a goal sent to the
    compensator, no planner) gives r from the compensator's accepted trajectory,
    :data:`~ff_bringup.bag.ACCEPTED_TOPIC`, the r[n] it compensated.

    Raises
    ------
    BagError
        The bag is missing, truncated or corrupt, or lacks taught data.
    """
    path = Path(path)
    wanted: dict[str, list[Any]] = {taught_topic: [], command_topic: [], state_topic: [],
                                    input_topic: [], DIAGNOSTICS_TOPIC: [], ACCEPTED_TOPIC: []}
    try:
        with Reader(path) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
            custom = _custom_data(path)
            conns = [c for c in reader.connections if c.topic in wanted]
            for conn, _, raw in reader.messages(connections=conns):
                wanted[conn.topic].append(TYPESTORE.deserialize_cdr(raw, conn.msgtype))
    except BagError:
        raise
    except Exception as exc:  # rosbags raises several types for truncated/corrupt files
        raise BagError(f'cannot read bag {path}: {type(exc).__name__}: {exc}') from exc
    source = taught_topic if wanted[taught_topic] else ACCEPTED_TOPIC
    if not wanted[source]:
        raise BagError(f'bag {path} has no {taught_topic} message (nor {ACCEPTED_TOPIC})')
    traj = wanted[source][-1]
    params = json.loads(custom.get(CUSTOM_KEYS['parameters'], '{}') or '{}')
    period = float(params.get('ff_compensator', {}).get('period', 0.0)) or _grid_period(traj)
    try:
        taught = from_joint_trajectory(traj, period)
    except TrajectoryError as exc:
        raise BagError(f'bag {path}: {source} is invalid: {exc}') from exc
    names = taught.joint_names
    commands = _stream(wanted[command_topic], names, command_topic)
    return RunData(
        path=path, joint_names=names, period=period, taught=taught.positions,
        commands=commands,
        states=answers(_stream(wanted[state_topic], names, state_topic), commands, period),
        inputs=answers(_stream(wanted[input_topic], names, input_topic), commands, period),
        counts=counts, parameters=params,
        selection=json.loads(custom.get(CUSTOM_KEYS['selection'], '{}') or '{}'),
        scenario_text=custom.get(CUSTOM_KEYS['scenario']),
        stream=stream_status(wanted[DIAGNOSTICS_TOPIC]), taught_source=source)


def stream_status(diagnostics: list[Any], node: str = 'ff_compensator') -> dict[str, str]:
    """The values of the last ``'<node>: stream'`` status in a list of DiagnosticArrays."""
    name = f'{node}: stream'
    last: dict[str, str] = {}
    for arr in diagnostics:
        for status in arr.status:   # '/ns/node: stream' (or 'node: stream' in older bags)
            if status.name.rsplit('/', 1)[-1] == name:
                last = {kv.key: kv.value for kv in status.values}
    return last


def _custom_data(path: Path) -> dict[str, str]:
    """custom_data of a bag directory's metadata.yaml ({} if it has none)."""
    meta = path / 'metadata.yaml' if path.is_dir() else path.with_name('metadata.yaml')
    if not meta.is_file():
        return {}
    info = (yaml.safe_load(meta.read_text(encoding='utf-8')) or {}).get(
        'rosbag2_bagfile_information', {})
    return dict(info.get('custom_data') or {})


def _grid_period(traj: Any) -> float:
    t = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in traj.points[:2]]
    return round(t[1] - t[0], 9) if len(t) == 2 else 0.002


def forward_kinematics(run: RunData) -> Callable[[np.ndarray], np.ndarray] | None:
    """FK of the arm in the run's scenario, or None when the bag has no scenario."""
    if not run.scenario_text:
        return None
    from trajectory_planner.kinematics import forward
    from trajectory_planner.scenario import scenario_from_dict

    scenario = scenario_from_dict(yaml.safe_load(run.scenario_text))
    return lambda q: forward(q, scenario.geometry)


def deceleration_window(taught: NDArray[np.float64], period: float, *,
                        fraction: float = 0.9) -> tuple[float, float]:
    """Our counterpart of the paper's "interval of maximum deceleration" (Table I).

    The paper evaluates the RMS contouring error over [1.576 s, 1.976 s]: the
    interval in which the joint with the largest differential input runs at
    its acceleration limit until dr_m is reached (section IV-A, Fig. 7). Our
    trajectory differs, so the interval is found the same way on ours: the
    contiguous run of samples ending at the dr_m sample in which that joint's
    |acceleration| (second difference / T^2) is at least ``fraction`` of its
    largest value over the run.

    Parameters
    ----------
    taught : ndarray, shape (N, J)
        r[n] in rad.
    period : float
        T in s.
    fraction : float
        Share of the peak acceleration that counts as "at the limit".

    Returns
    -------
    (start, stop) : tuple of float
        Times in s from the first sample, stop = the dr_m sample's time.
    """
    from ff_common.taught import max_differential_input

    dr = max_differential_input(taught)
    acc = np.abs(np.diff(taught[:, dr.joint], 2)) / period**2   # acc[k] at sample k + 1
    threshold = fraction * float(np.max(acc))
    stop = dr.sample
    k = min(stop - 1, acc.size - 1)
    # Walk back over samples whose acceleration is below the threshold (dr_m is
    # reached as the joint stops accelerating), then over the run at the limit.
    while k > 0 and acc[k] < threshold:
        k -= 1
    while k > 0 and acc[k - 1] >= threshold:
        k -= 1
    return (k + 1) * period, stop * period


@dataclass(frozen=True)
class RunMetrics:
    """The numbers of one run (SI units: rad, rad/s, m)."""

    n_taught: int
    n_commands: int
    n_states: int
    complete: bool
    rms_error: NDArray[np.float64]
    max_error: NDArray[np.float64]
    peak_w: NDArray[np.float64]
    saturated: NDArray[np.int64]
    w_max: float
    cartesian_rms: float | None
    cartesian_max: float | None
    contour_rms: float | None
    contour_max: float | None
    window_contour_rms: float | None
    y: NDArray[np.float64]
    w: NDArray[np.float64]
    cartesian_error: NDArray[np.float64] | None


def _command_index(run: RunData, stamps: NDArray[np.int64]) -> NDArray[np.int64]:
    """Index of the command each stamp answers (-1 where none).

    Answers stamped exactly like a command (lockstep) map to that command, so a
    stream re-timed after a stall (its stamps moved) still maps sample by sample.
    Otherwise (a drive on its own clock, stamped with its ticks) each command maps
    to the first tick at or after its stamp: the drive takes the newest command at
    each tick, so that answer is the first to have stepped with it, and the later
    ticks before the next command are holds (a stall of the stream). Re-timed
    streams map sample by sample this way too.
    """
    cmd = run.commands.stamps
    k = np.clip(np.searchsorted(cmd, stamps), 0, cmd.size - 1)
    exact = cmd[k] == stamps
    if exact.any():
        index: NDArray[np.int64] = np.where(exact, k, -1)
        return index
    newest = np.searchsorted(cmd, stamps, side='right') - 1     # due at or before the tick
    first = np.ones(newest.size, dtype=bool)
    first[1:] = newest[1:] != newest[:-1]                        # stamps are sorted
    index = np.where(first & (newest >= 0), newest, -1).astype(np.int64)
    return index


def on_grid(run: RunData, stream: Stream, column: str) -> NDArray[np.float64]:
    """Stream values on the taught grid (taught sample n: command M + n; NaN where missing).

    M is the approach streamed before r[0]; commands of a controlled stop (from
    ``run.stop_from`` on) answer no taught sample.

    Parameters
    ----------
    run : RunData
        The run whose taught grid (N samples, period T in s) the values go on.
    stream : Stream
        One of ``run.commands``, ``run.states`` or ``run.inputs``.
    column : {'position', 'velocity'}
        The stream's column: positions in rad, velocities in rad/s.

    Returns
    -------
    ndarray (N, J)
        The column's values in rad or rad/s, row n for taught sample n; NaN
        where no message answers that sample.
    """
    n = run.taught.shape[0]
    out = np.full((n, len(run.joint_names)), np.nan)
    if stream.count == 0 or run.commands.count == 0:
        return out
    k = _command_index(run, stream.stamps)
    end = run.stop_from if run.stop_from is not None else np.iinfo(np.int64).max
    idx = k - run.approach_samples
    ok = (k >= 0) & (k < end) & (idx >= 0) & (idx < n)
    out[idx[ok]] = getattr(stream, column)[ok]
    return out


def evaluate(run: RunData, *, window: tuple[float, float] | None = None) -> RunMetrics:
    """Errors, peak |w| and saturation of a run.

    Parameters
    ----------
    run : RunData
    window : (float, float), optional
        Interval [start, stop] in s (from the first sample) for the windowed
        contouring RMS (the paper's Table I uses its interval of maximum
        deceleration).
    """
    n = run.taught.shape[0]
    y = on_grid(run, run.states, 'position')
    w = on_grid(run, run.inputs, 'velocity')
    complete = (run.commands.count >= n + run.approach_samples and run.stop_from is None
                and not np.isnan(y).any() and not np.isnan(w).any())
    w_max = float(run.parameter('servo_sim', 'w_max',
                                run.parameter('ff_compensator', 'w_max', 0.7)))
    valid = ~np.isnan(y).any(axis=1)
    r_v, y_v = run.taught[valid], y[valid]
    if r_v.shape[0] >= 2:
        te = tracking_error(r_v, y_v)
        rms, mx = te.rms, te.max
    else:
        rms = mx = np.full(len(run.joint_names), np.nan)
    w_v = w[~np.isnan(w).any(axis=1)]
    peak = np.max(np.abs(w_v), axis=0) if w_v.size else np.full(len(run.joint_names), np.nan)
    sat = (saturated_samples(w_v, w_max) if w_v.shape[0] >= 2
           else np.zeros(len(run.joint_names), dtype=np.int64))
    fk = forward_kinematics(run)
    cart: list[float | None] = [None] * 5
    cerr = None
    if fk is not None and r_v.shape[0] >= 2:
        ce = cartesian_error(r_v, y_v, fk)
        cerr = ce.sync
        win = None
        if window is not None:
            first = int(np.ceil(window[0] / run.period - 1e-9))
            last = min(int(np.floor(window[1] / run.period + 1e-9)) + 1, r_v.shape[0])
            # A run stopped before the window (or answered too little) has none of it.
            if first < last:
                win = cartesian_error(r_v, y_v, fk, window=(first, last)).contour_rms
        cart = [ce.sync_rms, ce.sync_max, ce.contour_rms, ce.contour_max, win]
    return RunMetrics(n_taught=n, n_commands=run.commands.count, n_states=run.states.count,
                      complete=bool(complete), rms_error=rms, max_error=mx, peak_w=peak,
                      saturated=np.asarray(sat), w_max=w_max, cartesian_rms=cart[0],
                      cartesian_max=cart[1], contour_rms=cart[2], contour_max=cart[3],
                      window_contour_rms=cart[4], y=y, w=w, cartesian_error=cerr)
