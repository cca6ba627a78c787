"""Time-optimal parameterization of the rounded path and sampling of the taught data.

Method
------
1. The Cartesian path ``p(s)`` (:class:`~trajectory_planner.path.RoundedPath`,
   ``s`` = arc length) is mapped to joint space, ``q(s) = IK(p(s))``, with
   ``q'(s) = J^-1 p'`` and ``q''(s) = J^-1 (p'' - H[q', q'])``
   (:class:`JointSpacePath`).
2. TOPP-RA (Pham and Pham, "A new approach to time-optimal path
   parameterization based on reachability analysis", IEEE Trans. Robotics
   34(3), 2018; the ``toppra`` package) finds the fastest ``sdot(s)`` from rest
   to rest subject to

   * the end-effector speed limit: since ``|p'(s)| = 1``, ``|v| = sdot``, so the
     limit is the bound ``sdot^2 <= v_max^2`` (:class:`PathSpeedConstraint`,
     a state bound in toppra's canonical linear form);
   * joint velocity limits ``|q'_j sdot| <= qdot_max_j``
     (``toppra.constraint.JointVelocityConstraint``);
   * joint acceleration limits ``|q'_j sddot + q''_j sdot^2| <= qddot_max_j``,
     imposed with the *left and right* values of ``q''`` at every grid point
     (:class:`TwoSidedJointAccelerationConstraint`), because the curvature
     jumps at the line/arc joins, which are grid points.

   The grid (:func:`planning_grid`) holds every line/arc breakpoint; each
   piece is split uniformly with a step of at most `grid_step` and into at
   least `min_piece_intervals` intervals (so the short arcs are resolved).
   Constraints use toppra's first-order interpolation discretization.
3. The TOPP-RA solution ``x_i = sdot_i^2`` is piecewise constant acceleration
   ``u_i = (x_{i+1} - x_i) / (2 ds_i)`` in ``s``; the interval durations are
   ``dt_i = 2 ds_i / (sdot_i + sdot_{i+1})`` exactly. ``s(t)`` is integrated in
   closed form per interval and sampled at ``t = nT`` exactly. The taught data is
   the zero-order-hold staircase ``r[n] = q(s(nT))``, ``n = 0 .. N-1``, with
   ``N - 1 = ceil(t_f / T)``, so the last sample is at rest on the end point;
   :func:`plan` returns it as a :class:`~ff_common.taught.TaughtData` inside a
   :class:`PlannedTrajectory`, beside the Cartesian samples.

Between grid points the constraints hold up to the discretization error of
TOPP-RA (first order in the grid step); with the defaults the sampled
trajectory keeps every limit within 0.5 % (checked by the tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, TypedDict, Unpack

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint
from ff_common.taught import TaughtData, max_differential_input
from numpy.typing import ArrayLike, NDArray
from toppra.constraint import DiscretizationType
from toppra.constraint.linear_constraint import LinearConstraint, canlinear_colloc_to_interpolate
from toppra.interpolator import AbstractGeometricPath

from .kinematics import (
    DEFAULT_AXIS_TOLERANCE,
    DEFAULT_ELBOW_TOLERANCE,
    ArmGeometry,
    KinematicsError,
    inverse,
    joint_path_derivatives,
)
from .path import RoundedPath
from .scenario import Scenario

__all__ = [
    'PlanningError',
    'JointSpacePath',
    'PathSpeedConstraint',
    'TwoSidedJointAccelerationConstraint',
    'PlanSummary',
    'PlannedTrajectory',
    'PlanOptions',
    'ConstraintParams',
    'plan',
    'planning_grid',
    'calibrate_max_speed',
    'DEFAULT_GRID_STEP',
    'DEFAULT_MIN_PIECE_INTERVALS',
]

#: Largest TOPP-RA grid step along the path, m.
DEFAULT_GRID_STEP = 5e-4
#: Fewest grid intervals per line or arc.
DEFAULT_MIN_PIECE_INTERVALS = 32


class PlanningError(ValueError):
    """No valid trajectory for the scenario (TOPP-RA failed or bad options)."""


#: Constraint parameters in toppra's canonical linear form
#: ``(a, b, c, F, g, ubound, xbound)``; None for an absent term.
ConstraintParams = tuple[NDArray[np.float64] | None, ...]


# toppra ships no type information: its base classes are Any to mypy.
class JointSpacePath(AbstractGeometricPath):  # type: ignore[misc]
    """The Cartesian path seen in joint space, ``q(s) = IK(p(s))``.

    A toppra geometric path (``path(s, order)``) with one-sided evaluation of
    ``q''`` at the curvature jumps.

    Parameters
    ----------
    path : RoundedPath
        Cartesian path, arc-length parameterized.
    geometry : ArmGeometry
        The arm.
    axis_tolerance, elbow_tolerance : float
        Singularity margins, see :func:`~trajectory_planner.kinematics.inverse`.
    """

    def __init__(
        self,
        path: RoundedPath,
        geometry: ArmGeometry,
        *,
        axis_tolerance: float = DEFAULT_AXIS_TOLERANCE,
        elbow_tolerance: float = DEFAULT_ELBOW_TOLERANCE,
    ) -> None:
        self.cartesian = path
        self.geometry = geometry
        self._tol = {'axis_tolerance': axis_tolerance, 'elbow_tolerance': elbow_tolerance}

    def evaluate(
        self, s: ArrayLike, *, side: Literal['left', 'right'] = 'right'
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``q``, ``q'`` and ``q''`` at arc lengths `s` (each (N, 3)).

        Raises
        ------
        KinematicsError
            A point of the path is unreachable or singular; the message gives
            the point's coordinates and its arc length.
        """
        ss = np.atleast_1d(np.asarray(s, dtype=float))
        p = self.cartesian.evaluate(ss, 0, side=side)
        try:
            q = inverse(p, self.geometry, label='path point', **self._tol)
        except KinematicsError as exc:
            msg = f'{exc} (arc length s = {ss[exc.index]:.6g} m)'
            raise type(exc)(msg, index=exc.index, point=exc.point) from exc
        dq, ddq = joint_path_derivatives(
            q, self.cartesian.evaluate(ss, 1, side=side), self.cartesian.evaluate(ss, 2, side=side),
            self.geometry,
        )
        return q, dq, ddq

    def __call__(self, path_positions: ArrayLike, order: int = 0) -> NDArray[np.float64]:
        """toppra's interface: ``q``, ``q'`` or ``q''`` (`order` 0, 1, 2) at `path_positions`.

        Shape (3,) for a scalar arc length, (N, 3) otherwise.
        """
        scalar = np.ndim(path_positions) == 0
        out = self.evaluate(path_positions)[order]
        if scalar:
            row: NDArray[np.float64] = out[0]
            return row
        return out

    @property
    def dof(self) -> int:
        """Three joints."""
        return 3

    @property
    def path_interval(self) -> NDArray[np.float64]:
        """``[0, length]``, m."""
        return np.array([0.0, self.cartesian.length])


class PathSpeedConstraint(LinearConstraint):  # type: ignore[misc]
    """End-effector speed limit ``sdot <= v_max`` for an arc-length path.

    With ``|p'(s)| = 1`` the Cartesian speed equals ``sdot``, so the limit is
    the state bound ``0 <= x = sdot^2 <= v_max^2`` of toppra's canonical form.

    Parameters
    ----------
    max_speed : float
        Speed limit, m/s.
    """

    def __init__(self, max_speed: float) -> None:
        super().__init__()
        self.max_speed = float(max_speed)
        self._format_string = f'    Path speed limit: {self.max_speed} m/s\n'

    def compute_constraint_params(
        self, path: JointSpacePath, gridpoints: NDArray[np.float64], *args: Any, **kwargs: Any
    ) -> ConstraintParams:
        """State bound ``0 <= x_i <= v_max^2`` at every grid point (toppra interface)."""
        xbound = np.zeros((len(gridpoints), 2))
        xbound[:, 1] = self.max_speed**2
        return None, None, None, None, None, None, xbound


class TwoSidedJointAccelerationConstraint(LinearConstraint):  # type: ignore[misc]
    """Joint acceleration limits with both one-sided values of ``q''``.

    ``|q'_j(s_i) u_i + q''_j(s_i^+-) x_i| <= qddot_max_j`` with ``q''``
    evaluated from the left and from the right at every grid point, so a
    curvature jump at a grid point is honoured on both sides. Otherwise the
    same as ``toppra.constraint.JointAccelerationConstraint`` (interpolation
    discretization).

    Parameters
    ----------
    max_acceleration : array_like, shape (3,)
        Joint acceleration limits, rad/s^2.
    """

    def __init__(self, max_acceleration: ArrayLike) -> None:
        super().__init__()
        self.alim = np.asarray(max_acceleration, dtype=float)
        self.dof = self.alim.shape[0]
        self.identical = True
        self.set_discretization_type(DiscretizationType.Interpolation)
        self._format_string = f'    Two-sided joint acceleration limit: {self.alim} rad/s^2\n'

    def compute_constraint_params(
        self, path: JointSpacePath, gridpoints: NDArray[np.float64], *args: Any, **kwargs: Any
    ) -> ConstraintParams:
        """Both one-sided rows of the limit at every grid point (toppra interface)."""
        _, dq, ddq_left = path.evaluate(gridpoints, side='left')
        _, _, ddq_right = path.evaluate(gridpoints, side='right')
        d = self.dof
        a = np.hstack([dq, dq])
        b = np.hstack([ddq_left, ddq_right])
        c = np.zeros_like(a)
        eye = np.eye(2 * d)
        F = np.vstack([eye, -eye])
        g = np.tile(self.alim, 4)
        params: ConstraintParams = canlinear_colloc_to_interpolate(
            a, b, c, F, g, None, None, gridpoints, identical=True)
        return params


def _frozen(arr: NDArray[np.float64]) -> NDArray[np.float64]:
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class PlanSummary:
    """Key numbers of a planned trajectory.

    Attributes
    ----------
    n_samples : int
        N, number of samples.
    duration : float
        ``(N - 1) T``, s (time of the last sample, at rest on the end point).
    motion_time : float
        Time-optimal motion time ``t_f`` from TOPP-RA, s (<= duration).
    path_length : float
        Arc length of the rounded path, m.
    dr_m : float
        Largest differential input ``max |r[n] - r[n-1]|`` over joints and
        samples, rad (the paper's Delta r_m).
    dr_m_joint : int
        Joint index (0-based) where `dr_m` occurs.
    dr_m_sample : int
        Sample index n where it occurs.
    dr_m_time : float
        ``n T``, s.
    peak_speed : float
        Largest sampled end-effector speed ``|p[n] - p[n-1]| / T``, m/s.
    peak_joint_velocity : tuple of float
        Largest ``|r[n] - r[n-1]| / T`` per joint, rad/s.
    peak_joint_acceleration : tuple of float
        Largest ``|r[n+1] - 2 r[n] + r[n-1]| / T^2`` per joint, rad/s^2.
    """

    n_samples: int
    duration: float
    motion_time: float
    path_length: float
    dr_m: float
    dr_m_joint: int
    dr_m_sample: int
    dr_m_time: float
    peak_speed: float
    peak_joint_velocity: tuple[float, float, float]
    peak_joint_acceleration: tuple[float, float, float]


@dataclass(frozen=True)
class PlannedTrajectory:
    """The planner's result: the taught data r[n] and the Cartesian motion behind it.

    Every array has one row per sample n, due at ``taught.times[n] = n T``
    (``taught.t_start`` is 0), and is read-only.

    Attributes
    ----------
    taught : ff_common.taught.TaughtData
        ``r[n] = q(s(nT))`` in rad (``positions``, shape (N, 3)), held constant
        over ``[nT, (n+1)T)``, with the joint names, the period T in s and the
        due times (``times``, s); never resampled.
    cartesian : ndarray, shape (N, 3)
        ``p[n] = p(s(nT))`` in ``base_link``, m.
    path_position : ndarray, shape (N,)
        ``s(nT)``, m.
    path_speed : ndarray, shape (N,)
        ``sdot(nT)``, the end-effector speed, m/s.
    summary : PlanSummary
        Duration, dr_m and peaks.
    scenario_name : str
        Name of the planned scenario.
    """

    taught: TaughtData
    cartesian: NDArray[np.float64]
    path_position: NDArray[np.float64]
    path_speed: NDArray[np.float64]
    summary: PlanSummary
    scenario_name: str = field(default='')


class PlanOptions(TypedDict, total=False):
    """Keyword options of :func:`plan` (for functions that pass them on)."""

    grid_step: float
    min_piece_intervals: int
    axis_tolerance: float
    elbow_tolerance: float


def _check_grid_options(grid_step: float, min_piece_intervals: int) -> None:
    if not (grid_step > 0.0 and math.isfinite(grid_step)):
        msg = f'grid_step must be > 0 m, got {grid_step!r}'
        raise PlanningError(msg)
    if int(min_piece_intervals) < 1:
        msg = f'min_piece_intervals must be >= 1, got {min_piece_intervals!r}'
        raise PlanningError(msg)


def planning_grid(
    path: RoundedPath,
    *,
    grid_step: float = DEFAULT_GRID_STEP,
    min_piece_intervals: int = DEFAULT_MIN_PIECE_INTERVALS,
) -> NDArray[np.float64]:
    """The TOPP-RA grid of :func:`plan`: arc lengths from 0 to ``path.length``, m.

    Holds every line/arc breakpoint; each piece is split uniformly into
    ``max(min_piece_intervals, ceil(length / grid_step))`` intervals.

    Parameters
    ----------
    path : RoundedPath
        The Cartesian path.
    grid_step : float, optional
        Largest grid step along the path, m (> 0).
    min_piece_intervals : int, optional
        Fewest grid intervals per line or arc (>= 1).

    Returns
    -------
    ndarray, shape (M,)
        Increasing arc lengths, m; ``M - 1`` intervals.

    Raises
    ------
    PlanningError
        A non-positive or non-finite `grid_step`, or `min_piece_intervals` < 1.

    Examples
    --------
    >>> path = RoundedPath([[0, 0, 0], [0.1, 0, 0]], [])
    >>> planning_grid(path, grid_step=0.01, min_piece_intervals=4).shape
    (11,)
    """
    _check_grid_options(grid_step, min_piece_intervals)
    parts = [np.zeros(1)]
    for piece in path.pieces:
        n = max(int(min_piece_intervals), math.ceil(piece.length / grid_step))
        parts.append(np.linspace(piece.s_start, piece.s_end, n + 1)[1:])
    grid = np.concatenate(parts)
    grid[-1] = path.length
    return grid


def _sample(
    grid: NDArray[np.float64], sd: NDArray[np.float64], period: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Sample s(t), sdot(t) at t = nT from a piecewise constant-acceleration profile."""
    ds = np.diff(grid)
    x = sd * sd
    u = (x[1:] - x[:-1]) / (2.0 * ds)
    denom = sd[:-1] + sd[1:]
    if np.any(denom <= 0.0):
        i = int(np.flatnonzero(denom <= 0.0)[0])
        msg = (f'TOPP-RA gives zero path speed on grid interval {i} (s = {grid[i]:.6g} m); '
               'the path cannot be traversed')
        raise PlanningError(msg)
    dt = 2.0 * ds / denom
    t_grid = np.concatenate([[0.0], np.cumsum(dt)])
    t_final = float(t_grid[-1])
    n_last = math.ceil(t_final / period - 1e-9)
    n = np.arange(n_last + 1)
    t = n * period
    k = np.clip(np.searchsorted(t_grid, t, side='right') - 1, 0, len(ds) - 1)
    tau = np.clip(t - t_grid[k], 0.0, dt[k])
    s = grid[k] + sd[k] * tau + 0.5 * u[k] * tau * tau
    sdot = sd[k] + u[k] * tau
    s = np.clip(s, grid[k], grid[k + 1])
    s[-1], sdot[-1] = grid[-1], 0.0
    sdot = np.clip(sdot, 0.0, None)
    return s, sdot, t_final


def _time_optimal_speed(
    jpath: JointSpacePath, grid: NDArray[np.float64], scenario: Scenario
) -> NDArray[np.float64]:
    """TOPP-RA's path speed ``sdot_i`` (m/s) at the grid points, 0 at both ends."""
    limits = scenario.limits
    constraints = [
        PathSpeedConstraint(limits.max_speed),
        toppra.constraint.JointVelocityConstraint(limits.joint_velocity),
        TwoSidedJointAccelerationConstraint(limits.joint_acceleration),
    ]
    algo = toppra.algorithm.TOPPRA(constraints, jpath, gridpoints=grid, solver_wrapper='seidel')
    _, sd, _ = algo.compute_parameterization(0.0, 0.0)
    if sd is None or not np.all(np.isfinite(sd)):
        code = algo.problem_data.return_code
        msg = (f'TOPP-RA found no feasible parameterization for scenario '
               f'{scenario.name!r}: {code}')
        raise PlanningError(msg)
    speed: NDArray[np.float64] = np.clip(np.asarray(sd, dtype=float), 0.0, None)
    speed[0] = speed[-1] = 0.0
    return speed


def _triple(values: NDArray[np.float64]) -> tuple[float, float, float]:
    a, b, c = (float(v) for v in values)
    return a, b, c


def _summarize(
    taught: TaughtData, cartesian: NDArray[np.float64], *, motion_time: float,
    path_length: float,
) -> PlanSummary:
    """Duration, dr_m and the sampled peaks of a planned trajectory."""
    positions, period, n_samples = taught.positions, taught.period, taught.n_samples
    dr = max_differential_input(positions)
    vel = np.abs(np.diff(positions, axis=0)) / period
    acc = (np.abs(np.diff(positions, n=2, axis=0)) / period**2 if n_samples > 2
           else np.zeros((1, 3)))
    speed = np.linalg.norm(np.diff(cartesian, axis=0), axis=1) / period
    return PlanSummary(
        n_samples=n_samples,
        duration=float((n_samples - 1) * period),
        motion_time=motion_time,
        path_length=path_length,
        dr_m=dr.value,
        dr_m_joint=dr.joint,
        dr_m_sample=dr.sample,
        dr_m_time=float(dr.sample * period),
        peak_speed=float(speed.max()),
        peak_joint_velocity=_triple(vel.max(axis=0)),
        peak_joint_acceleration=_triple(acc.max(axis=0)),
    )


def plan(
    scenario: Scenario,
    *,
    grid_step: float = DEFAULT_GRID_STEP,
    min_piece_intervals: int = DEFAULT_MIN_PIECE_INTERVALS,
    axis_tolerance: float = DEFAULT_AXIS_TOLERANCE,
    elbow_tolerance: float = DEFAULT_ELBOW_TOLERANCE,
) -> PlannedTrajectory:
    """Plan the time-optimal taught data of a scenario.

    Parameters
    ----------
    scenario : Scenario
        Arm, waypoints, radii, period T and limits.
    grid_step : float, optional
        Largest TOPP-RA grid step along the path, m.
    min_piece_intervals : int, optional
        Fewest grid intervals per line or arc.
    axis_tolerance, elbow_tolerance : float, optional
        Singularity margins (see :func:`~trajectory_planner.kinematics.inverse`).

    Returns
    -------
    PlannedTrajectory
        ``taught``: r[n] sampled at ``t = nT`` from rest to rest; beside it
        the Cartesian samples and the summary.

    Raises
    ------
    UnreachableError, SingularityError
        A waypoint (named by its index and coordinates) or a path point is
        out of reach or singular.
    PathError
        Duplicate consecutive waypoints, or a radius that does not fit.
    PlanningError
        Bad options, or TOPP-RA found no feasible parameterization.

    Examples
    --------
    >>> from trajectory_planner.scenario import load_scenario, default_scenario_path
    >>> data = plan(load_scenario(default_scenario_path()))
    >>> data.taught.positions.shape[1], data.taught.period
    (3, 0.002)
    """
    _check_grid_options(grid_step, min_piece_intervals)
    tol = {'axis_tolerance': axis_tolerance, 'elbow_tolerance': elbow_tolerance}
    # Waypoints first, so that an error names the waypoint the user wrote.
    inverse(scenario.waypoints, scenario.geometry, label='waypoint', **tol)
    cart = RoundedPath(scenario.waypoints, scenario.radii)
    jpath = JointSpacePath(cart, scenario.geometry, **tol)
    grid = planning_grid(cart, grid_step=grid_step, min_piece_intervals=min_piece_intervals)
    jpath.evaluate(grid)  # reachability and singularity along the whole path

    sd = _time_optimal_speed(jpath, grid, scenario)
    s, sdot, t_final = _sample(grid, sd, scenario.period)
    cartesian = cart.evaluate(s, 0)
    positions = jpath.evaluate(s)[0]
    # IK gives q1 in (-pi, pi]; a path passing behind the base crosses that cut.
    # Samples are dense (|dq1| << pi per period), so unwrapping restores continuity.
    positions[:, 0] = np.unwrap(positions[:, 0])
    taught = TaughtData(joint_names=tuple(scenario.joint_names), period=scenario.period,
                        positions=_frozen(positions))
    return PlannedTrajectory(
        taught=taught,
        cartesian=_frozen(cartesian),
        path_position=_frozen(s),
        path_speed=_frozen(sdot),
        summary=_summarize(taught, cartesian, motion_time=t_final, path_length=cart.length),
        scenario_name=scenario.name,
    )


def calibrate_max_speed(
    scenario: Scenario,
    target_dr: float,
    *,
    rtol: float = 1e-4,
    max_iter: int = 30,
    **plan_options: Unpack[PlanOptions],
) -> float:
    """Speed limit whose planned trajectory has ``dr_m == target_dr``.

    ``dr_m`` grows monotonically with the speed limit while the speed limit is
    the active constraint at the peak; the root is bracketed and found by
    bisection on a log scale (robust where the dependence flattens as other
    limits take over).

    Parameters
    ----------
    scenario : Scenario
        Scenario whose ``limits.max_speed`` is varied.
    target_dr : float
        Wanted largest differential input, rad.
    rtol : float, optional
        Relative tolerance on ``dr_m``.
    max_iter : int, optional
        Iteration limit.
    **plan_options
        Passed to :func:`plan`.

    Returns
    -------
    float
        The speed limit, m/s.

    Raises
    ------
    PlanningError
        `target_dr` cannot be reached by changing the speed limit.
    """
    def dr(v: float) -> float:
        return plan(scenario.replace(max_speed=v), **plan_options).summary.dr_m

    lo, hi = scenario.limits.max_speed, scenario.limits.max_speed
    while dr(lo) > target_dr:
        lo /= 2.0
        if lo < 1e-6:
            msg = f'dr_m stays above {target_dr!r} rad for every speed limit'
            raise PlanningError(msg)
    while dr(hi) < target_dr:
        hi *= 2.0
        if hi > 1e3:
            msg = f'dr_m stays below {target_dr!r} rad for every speed limit (other limits bind)'
            raise PlanningError(msg)
    for _ in range(max_iter):
        mid = math.sqrt(lo * hi)
        val = dr(mid)
        if abs(val - target_dr) <= rtol * target_dr:
            return mid
        if val < target_dr:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)
