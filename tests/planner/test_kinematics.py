"""Arm kinematics: FK/IK round trip, Jacobian, path derivatives, singularities."""

import numpy as np
import pytest

from trajectory_planner.kinematics import (
    ArmGeometry,
    SingularityError,
    UnreachableError,
    forward,
    inverse,
    jacobian,
    joint_path_derivatives,
)

GEOMETRY = ArmGeometry(shoulder_height=0.20, upper_arm=0.25, forearm=0.35, elbow='up')


def workspace_points(geometry, n=4000, seed=1):
    """Random points of the workspace, kept away from the singular set."""
    rng = np.random.default_rng(seed)
    q = np.column_stack([
        rng.uniform(-np.pi, np.pi, n),
        rng.uniform(-1.4, 1.4, n),
        rng.uniform(0.05, np.pi - 0.05, n) * (-1 if geometry.elbow == 'up' else 1),
    ])
    p = forward(q, geometry)
    return p[np.hypot(p[:, 0], p[:, 1]) > 0.01]


@pytest.mark.parametrize('elbow', ['up', 'down'])
def test_fk_ik_round_trip_over_workspace(elbow):
    g = ArmGeometry(shoulder_height=0.20, upper_arm=0.25, forearm=0.35, elbow=elbow)
    p = workspace_points(g)
    q = inverse(p, g)
    np.testing.assert_allclose(forward(q, g), p, rtol=0, atol=1e-9)
    assert np.all(np.sign(q[:, 2]) == (-1 if elbow == 'up' else 1))


def test_closed_forms():
    # Stretched horizontal arm along +x; upper arm vertical, forearm horizontal.
    g = ArmGeometry(shoulder_height=0.2, upper_arm=0.25, forearm=0.35)
    np.testing.assert_allclose(forward([0.0, 0.0, 0.0], g), [0.6, 0.0, 0.2], atol=1e-15)
    q = [np.pi / 2, np.pi / 2, -np.pi / 2]
    np.testing.assert_allclose(forward(q, g), [0.0, 0.35, 0.45], atol=1e-15)
    np.testing.assert_allclose(inverse([0.0, 0.35, 0.45], g), q, atol=1e-12)
    # det J = -a2 a3 sin(q3) rho
    q = np.array([0.3, 0.7, -1.1])
    rho = 0.25 * np.cos(0.7) + 0.35 * np.cos(0.7 - 1.1)
    expected = -0.25 * 0.35 * np.sin(-1.1) * rho
    assert np.linalg.det(jacobian(q, g)) == pytest.approx(expected, rel=1e-12)


def test_jacobian_matches_finite_differences():
    q = inverse(workspace_points(GEOMETRY, n=50), GEOMETRY)
    h = 1e-6
    jac = jacobian(q, GEOMETRY)
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = h
        fd = (forward(q + dq, GEOMETRY) - forward(q - dq, GEOMETRY)) / (2 * h)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-9)


def test_path_derivatives_match_finite_differences_of_ik():
    # A helix-like curve p(s); q(s) = IK(p(s)); compare q', q'' with central differences.
    def p_of(s):
        return np.column_stack([0.35 + 0.05 * np.cos(3 * s), 0.1 * np.sin(2 * s), 0.2 + 0.1 * s])

    def dp_of(s):
        return np.column_stack([-0.15 * np.sin(3 * s), 0.2 * np.cos(2 * s), 0.1 + 0 * s])

    def ddp_of(s):
        return np.column_stack([-0.45 * np.cos(3 * s), -0.4 * np.sin(2 * s), 0 * s])

    s = np.linspace(0.0, 1.0, 41)
    h = 1e-4
    q = inverse(p_of(s), GEOMETRY)
    dq, ddq = joint_path_derivatives(q, dp_of(s), ddp_of(s), GEOMETRY)
    qp, qm = inverse(p_of(s + h), GEOMETRY), inverse(p_of(s - h), GEOMETRY)
    np.testing.assert_allclose(dq, (qp - qm) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(ddq, (qp - 2 * q + qm) / h**2, atol=1e-5)


def test_single_row_shapes():
    q = inverse([0.35, 0.0, 0.1], GEOMETRY)
    assert q.shape == (3,)
    assert forward(q, GEOMETRY).shape == (3,)
    assert jacobian(q, GEOMETRY).shape == (3, 3)


def test_unreachable_point_is_named_by_index_and_coordinates():
    pts = np.array([[0.35, 0.0, 0.1], [0.9, 0.0, 0.2]])
    match = r'point 1 at \(0\.9, 0, 0\.2\) m is unreachable'
    with pytest.raises(UnreachableError, match=match) as info:
        inverse(pts, GEOMETRY)
    assert info.value.index == 1
    assert info.value.point == (0.9, 0.0, 0.2)
    with pytest.raises(UnreachableError, match='waypoint 0 .* is unreachable'):
        inverse([0.0, 0.05, 0.2], GEOMETRY, label='waypoint')  # nearer than |a2 - a3|
    with pytest.raises(UnreachableError, match='point 0 .* is not finite'):
        inverse([np.nan, 0.0, 0.2], GEOMETRY)


def test_singular_configurations():
    with pytest.raises(SingularityError, match='from the base axis'):
        inverse([0.0, 0.0, 0.6], GEOMETRY)  # wrist above the base axis
    with pytest.raises(SingularityError, match='elbow stretched'):
        inverse(forward([0.0, 0.2, 1e-5], GEOMETRY), GEOMETRY)
    g = ArmGeometry(shoulder_height=0.2, upper_arm=0.30, forearm=0.25)
    with pytest.raises(SingularityError, match='elbow folded'):
        inverse(forward([0.0, 0.2, np.pi - 1e-4], g), g)


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        ({'upper_arm': 0.0}, r'geometry.upper_arm must be > 0 m, got 0.0'),
        ({'forearm': -0.1}, r'geometry.forearm must be > 0 m'),
        ({'shoulder_height': float('nan')}, r'geometry.shoulder_height must be finite'),
        ({'elbow': 'sideways'}, r"geometry.elbow must be 'up' or 'down', got 'sideways'"),
    ],
)
def test_geometry_validation(kwargs, match):
    args = {'shoulder_height': 0.2, 'upper_arm': 0.25, 'forearm': 0.35, **kwargs}
    with pytest.raises(ValueError, match=match):
        ArmGeometry(**args)
