"""Time parameterization: limits kept, rest to rest, corners, the reference numbers.

Tolerances: TOPP-RA imposes the constraints at the grid points only; between
them the sampled trajectory may exceed a limit by the discretization error. We
accept 0.5 % on joint velocity and acceleration (finite differences of r[n])
and 0.1 % on the end-effector speed.
"""

import numpy as np
import pytest

from ff_common.taught import max_differential_input
from trajectory_planner.kinematics import SingularityError, UnreachableError, inverse
from trajectory_planner.path import PathError, RoundedPath
from trajectory_planner.planning import (
    PlanningError,
    calibrate_max_speed,
    plan,
    planning_grid,
)
from trajectory_planner.scenario import default_scenario_path, load_scenario

LIMIT_RTOL = 5e-3
SPEED_RTOL = 1e-3

# The numbers docs/planner.md states for the reference scenario.
REF_DR_M = 1.174e-3
REF_DR_M_JOINT = 1
REF_DR_M_TIME = 1.250
REF_DURATION = 3.562
REF_SAMPLES = 1782


@pytest.fixture(scope='module')
def scenario():
    return load_scenario(default_scenario_path())


@pytest.fixture(scope='module')
def planned(scenario):
    return plan(scenario)


def check_limits(scenario, data):
    T = data.taught.period
    lim = scenario.limits
    speed = np.linalg.norm(np.diff(data.cartesian, axis=0), axis=1) / T
    assert speed.max() <= lim.max_speed * (1 + SPEED_RTOL)
    assert data.path_speed.max() <= lim.max_speed * (1 + SPEED_RTOL)
    vel = np.abs(np.diff(data.taught.positions, axis=0)) / T
    assert np.all(vel.max(axis=0) <= lim.joint_velocity * (1 + LIMIT_RTOL))
    acc = np.abs(np.diff(data.taught.positions, n=2, axis=0)) / T**2
    assert np.all(acc.max(axis=0) <= lim.joint_acceleration * (1 + LIMIT_RTOL))


def test_sampling_grid_and_shapes(scenario, planned):
    taught = planned.taught
    n = taught.n_samples
    assert taught.period == scenario.period == 0.002
    assert taught.joint_names == ('joint1', 'joint2', 'joint3')
    assert taught.t_start == 0.0 and not taught.resampled
    assert taught.positions.shape == (n, 3) and planned.cartesian.shape == (n, 3)
    assert planned.path_position.shape == planned.path_speed.shape == (n,)
    assert planned.summary.n_samples == n and planned.summary.duration == taught.duration
    assert planned.scenario_name == scenario.name
    np.testing.assert_array_equal(taught.times, np.arange(n) * taught.period)
    motion_time = planned.summary.motion_time
    assert motion_time <= taught.duration < motion_time + taught.period
    assert not taught.positions.flags.writeable
    for arr in (planned.cartesian, planned.path_position, planned.path_speed):
        assert not arr.flags.writeable
    # The staircase is q(s(nT)) on the path: FK of r[n] is p[n].
    np.testing.assert_allclose(inverse(planned.cartesian, scenario.geometry), taught.positions,
                               atol=1e-12)
    assert np.all(np.diff(planned.path_position) >= 0)


def test_keeps_every_limit(scenario, planned):
    check_limits(scenario, planned)


def test_is_time_optimal_against_the_active_limits(scenario, planned):
    # Speed limit reached on the long segment; joint 2 accelerates at its limit.
    assert planned.summary.peak_speed == pytest.approx(scenario.limits.max_speed, rel=SPEED_RTOL)
    assert planned.summary.peak_joint_acceleration[1] == pytest.approx(1.5, rel=LIMIT_RTOL)


def test_starts_and_ends_at_rest(scenario, planned):
    wp = scenario.waypoints
    np.testing.assert_allclose(planned.cartesian[0], wp[0], atol=1e-15)
    np.testing.assert_allclose(planned.cartesian[-1], wp[-1], atol=1e-15)
    assert planned.path_speed[0] == 0.0 and planned.path_speed[-1] == 0.0
    # From rest with |qdd| <= a: |r[1] - r[0]| <= a T^2 / 2 (and likewise at the end,
    # where the last step may cover up to one period of deceleration).
    a, T = scenario.limits.joint_acceleration, planned.taught.period
    r = planned.taught.positions
    assert np.all(np.abs(r[1] - r[0]) <= 0.5 * a * T**2 * (1 + LIMIT_RTOL))
    assert np.all(np.abs(r[-1] - r[-2]) <= a * T**2 * (1 + LIMIT_RTOL))


@pytest.mark.parametrize('corner', [1, 2])
def test_passes_each_rounded_corner_on_its_arc(scenario, planned, corner):
    path = RoundedPath(scenario.waypoints, scenario.radii)
    arc = next(p for p in path.pieces if p.corner == corner)
    radius = scenario.radii[corner - 1]
    on_arc = (planned.path_position > arc.s_start) & (planned.path_position < arc.s_end)
    pts = planned.cartesian[on_arc]
    assert len(pts) > 50
    # Samples on the circle of the corner's radius ...
    np.testing.assert_allclose(np.linalg.norm(pts - arc.center, axis=1), radius, rtol=1e-12)
    # ... the circumradius of consecutive sample triples measures the same radius ...
    a, b, c = pts[:-2], pts[1:-1], pts[2:]
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (b - c, a - c, a - b))
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    np.testing.assert_allclose(la * lb * lc / (2 * area2), radius, rtol=1e-6)
    # ... and the closest approach to the sharp corner is the rounding's own,
    # R (1 / sin(alpha / 2) - 1) for the interior angle alpha.
    wp = scenario.waypoints
    u_in = (wp[corner] - wp[corner - 1]) / np.linalg.norm(wp[corner] - wp[corner - 1])
    u_out = (wp[corner + 1] - wp[corner]) / np.linalg.norm(wp[corner + 1] - wp[corner])
    alpha = np.pi - np.arccos(u_in @ u_out)
    gap = radius * (1 / np.sin(alpha / 2) - 1)
    closest = np.linalg.norm(planned.cartesian - wp[corner], axis=1).min()
    assert gap <= closest <= gap + scenario.limits.max_speed * planned.taught.period


def test_reference_scenario_numbers(planned):
    s = planned.summary
    assert s.dr_m_joint == REF_DR_M_JOINT
    assert s.dr_m == pytest.approx(REF_DR_M, rel=2e-3)
    assert s.dr_m_time == pytest.approx(REF_DR_M_TIME, abs=2 * planned.taught.period)
    assert s.duration == pytest.approx(REF_DURATION, abs=2 * planned.taught.period)
    assert abs(s.n_samples - REF_SAMPLES) <= 2
    di = max_differential_input(planned.taught.positions)
    assert (s.dr_m, s.dr_m_joint, s.dr_m_sample) == (di.value, di.joint, di.sample)
    # Joint 2 leads the others clearly, so the result is not a near tie.
    dr = np.abs(np.diff(planned.taught.positions, axis=0)).max(axis=0)
    assert dr[1] > 1.1 * max(dr[0], dr[2])


def test_joint_velocity_limit_binds(scenario):
    limits = scenario.limits
    tight = scenario.replace(limits=type(limits)(
        max_speed=0.5, joint_velocity=[0.3, 0.3, 0.3],
        joint_acceleration=limits.joint_acceleration))
    data = plan(tight)
    check_limits(tight, data)
    assert max(data.summary.peak_joint_velocity) == pytest.approx(0.3, rel=LIMIT_RTOL)


def test_other_period_and_collinear_waypoint(scenario):
    wp = scenario.waypoints
    mid = 0.5 * (wp[0] + wp[1])
    sc = scenario.replace(period=0.001, waypoints=np.vstack([wp[0], mid, wp[1:]]),
                          radii=np.concatenate([[0.01], scenario.radii]))
    data = plan(sc)
    check_limits(sc, data)
    np.testing.assert_array_equal(data.taught.times, np.arange(data.taught.n_samples) * 0.001)


def test_calibration_recovers_the_shipped_speed(scenario):
    v = calibrate_max_speed(scenario.replace(max_speed=0.15), REF_DR_M, rtol=1e-3)
    assert v == pytest.approx(scenario.limits.max_speed, rel=2e-3)


def test_unreachable_waypoint_is_named(scenario):
    wp = scenario.waypoints.copy()
    wp[1] = [0.9, 0.1, 0.15]
    match = r'waypoint 1 at \(0\.9, 0\.1, 0\.15\) m is unreachable'
    with pytest.raises(UnreachableError, match=match):
        plan(scenario.replace(waypoints=wp))


def test_path_through_the_base_axis_is_singular(scenario):
    sc = scenario.replace(waypoints=[[0.2, 0.0, 0.3], [-0.2, 0.0, 0.3]], radii=[])
    match = r'path point \d+ at .* from the base axis .*\(arc length s = 0\.19\d* m\)'
    with pytest.raises(SingularityError, match=match):
        plan(sc)


def test_radius_that_does_not_fit(scenario):
    with pytest.raises(PathError, match=r'corner 1 \(radius 0\.2 m\) does not fit segment'):
        plan(scenario.replace(radii=[0.2, 0.0074]))


def test_bad_options(scenario):
    with pytest.raises(PlanningError, match='grid_step must be > 0 m, got 0.0'):
        plan(scenario, grid_step=0.0)
    with pytest.raises(PlanningError, match='min_piece_intervals must be >= 1, got 0'):
        plan(scenario, min_piece_intervals=0)


def test_planning_grid_holds_every_breakpoint(scenario):
    path = RoundedPath(scenario.waypoints, scenario.radii)
    grid = planning_grid(path, grid_step=1e-3, min_piece_intervals=4)
    assert grid[0] == 0.0 and grid[-1] == path.length
    assert np.all(np.diff(grid) > 0)
    assert np.isin(path.breakpoints, grid).all()
    for piece in path.pieces:
        inside = grid[(grid > piece.s_start) & (grid <= piece.s_end)]
        assert len(inside) == max(4, int(np.ceil(piece.length / 1e-3)))
        assert np.diff(inside).max() <= 1e-3 * (1 + 1e-12)
    with pytest.raises(PlanningError, match=r'grid_step must be > 0 m, got nan'):
        planning_grid(path, grid_step=float('nan'))


def test_base_yaw_is_continuous_behind_the_base(scenario):
    # From (-0.3, 0.1) to (-0.3, -0.1): q1 passes +-pi, where atan2 jumps.
    sc = scenario.replace(waypoints=[[-0.3, 0.1, 0.2], [-0.3, -0.1, 0.2]], radii=[])
    data = plan(sc)
    check_limits(sc, data)
    assert data.taught.positions[0, 0] == pytest.approx(np.arctan2(0.1, -0.3))
    assert data.taught.positions[-1, 0] == pytest.approx(np.arctan2(-0.1, -0.3) + 2 * np.pi)
