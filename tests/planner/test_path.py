"""Rounded path: arc radii, tangency and C1 joins measured on samples; errors."""

import numpy as np
import pytest

from trajectory_planner.path import PathError, RoundedPath

PAPER_WAYPOINTS = [[0.35, 0.00, 0.10], [0.41, 0.10, 0.15], [0.28, -0.10, 0.30], [0.35, 0.00, 0.35]]
PAPER_RADII = [0.0075, 0.0074]


@pytest.fixture(scope='module')
def path():
    return RoundedPath(PAPER_WAYPOINTS, PAPER_RADII)


def circle_fit(points):
    """Radius of the circle through 3D points: plane fit, then algebraic (Kasa) fit."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c)
    uv = (points - c) @ vt[:2].T
    a = np.column_stack([2 * uv, np.ones(len(uv))])
    sol = np.linalg.lstsq(a, (uv**2).sum(axis=1), rcond=None)[0]
    radius = float(np.sqrt(sol[2] + sol[0] ** 2 + sol[1] ** 2))
    return radius, float(np.abs((points - c) @ vt[2]).max())


def test_structure_and_length(path):
    kinds = [p.kind for p in path.pieces]
    assert kinds == ['line', 'arc', 'line', 'arc', 'line']
    assert [p.corner for p in path.pieces if p.kind == 'arc'] == [1, 2]
    assert path.length == pytest.approx(sum(p.length for p in path.pieces), rel=1e-15)
    np.testing.assert_allclose(path.evaluate(0.0), PAPER_WAYPOINTS[0], atol=1e-15)
    np.testing.assert_allclose(path.evaluate(path.length), PAPER_WAYPOINTS[-1], atol=1e-15)


def test_closed_form_right_angle():
    # Square corner with R = 0.1: length 2 - 2R + R pi / 2, arc centre (0.9, 0.1, 0).
    p = RoundedPath([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [0.1])
    assert p.length == pytest.approx(2 - 0.2 + 0.05 * np.pi, rel=1e-14)
    np.testing.assert_allclose(p.pieces[1].center, [0.9, 0.1, 0.0], atol=1e-15)
    mid = p.pieces[1].s_start + 0.5 * p.pieces[1].length
    expected = [0.9 + 0.1 / np.sqrt(2), 0.1 - 0.1 / np.sqrt(2), 0]
    np.testing.assert_allclose(p.evaluate(mid), expected, atol=1e-15)


@pytest.mark.parametrize('arc_index', [0, 1])
def test_arc_radius_and_plane_measured_on_samples(path, arc_index):
    arc = [p for p in path.pieces if p.kind == 'arc'][arc_index]
    pts = path.evaluate(np.linspace(arc.s_start, arc.s_end, 101))
    radius, off_plane = circle_fit(pts)
    assert radius == pytest.approx(PAPER_RADII[arc_index], rel=1e-9)
    assert off_plane < 1e-12
    # Every sample at the radius from the stated centre.
    np.testing.assert_allclose(np.linalg.norm(pts - arc.center, axis=1), PAPER_RADII[arc_index],
                               rtol=1e-12)


def test_unit_speed_and_curvature(path):
    s = np.linspace(0, path.length, 5001)
    np.testing.assert_allclose(np.linalg.norm(path.evaluate(s, 1), axis=1), 1.0, atol=1e-12)
    curv = np.linalg.norm(path.evaluate(s, 2), axis=1)
    for piece in path.pieces:
        inside = (s > piece.s_start + 1e-9) & (s < piece.s_end - 1e-9)
        expected = 0.0 if piece.kind == 'line' else 1.0 / piece.radius
        np.testing.assert_allclose(curv[inside], expected, atol=1e-9)
    # p' is the derivative of p and p'' that of p' (central differences).
    h = 1e-6
    s_in = s[(s > h) & (s < path.length - h)]
    s_in = s_in[np.min(np.abs(s_in[:, None] - path.breakpoints[None, :]), axis=1) > 2 * h]
    fd1 = (path.evaluate(s_in + h) - path.evaluate(s_in - h)) / (2 * h)
    np.testing.assert_allclose(fd1, path.evaluate(s_in, 1), atol=1e-8)
    fd2 = (path.evaluate(s_in + h, 1) - path.evaluate(s_in - h, 1)) / (2 * h)
    np.testing.assert_allclose(fd2, path.evaluate(s_in, 2), atol=1e-5)


def test_c1_at_joins_and_tangency(path):
    wp = np.asarray(PAPER_WAYPOINTS)
    seg_dirs = np.diff(wp, axis=0)
    seg_dirs /= np.linalg.norm(seg_dirs, axis=1)[:, None]
    for b in path.breakpoints[1:-1]:
        # Position and tangent agree from both sides (C1) ...
        np.testing.assert_allclose(path.evaluate(b, 0, side='left'),
                                   path.evaluate(b, 0, side='right'), atol=1e-15)
        np.testing.assert_allclose(path.evaluate(b, 1, side='left'),
                                   path.evaluate(b, 1, side='right'), atol=1e-12)
        # ... measured on samples a hair either side too.
        eps = 1e-7
        left = (path.evaluate(b) - path.evaluate(b - eps)) / eps
        right = (path.evaluate(b + eps) - path.evaluate(b)) / eps
        # O(eps kappa); a kink would be O(1).
        np.testing.assert_allclose(left, right, atol=2 * eps / min(PAPER_RADII))
    for arc in (p for p in path.pieces if p.kind == 'arc'):
        c = arc.corner
        # Arc tangent to the incoming segment at its start and to the outgoing one at its end.
        np.testing.assert_allclose(path.evaluate(arc.s_start, 1), seg_dirs[c - 1], atol=1e-12)
        np.testing.assert_allclose(path.evaluate(arc.s_end, 1), seg_dirs[c], atol=1e-12)
        # Tangent points lie on the segments; radius vector perpendicular to them.
        ends = ((arc.start, seg_dirs[c - 1], wp[c]), (arc.end, seg_dirs[c], wp[c]))
        for point, d, vertex in ends:
            off = np.asarray(point) - vertex
            assert np.linalg.norm(np.cross(off, d)) < 1e-14
            assert abs(np.dot(np.asarray(point) - arc.center, d)) < 1e-14


def test_collinear_corner_needs_no_arc():
    p = RoundedPath([[0, 0, 0], [0.1, 0, 0], [0.3, 0, 0]], [0.05])
    assert [q.kind for q in p.pieces] == ['line', 'line']
    assert p.length == pytest.approx(0.3)


@pytest.mark.parametrize(
    ('waypoints', 'radii', 'match'),
    [
        ([[0, 0, 0]], [], 'at least 2 waypoints, got 1'),
        ([[0, 0, 0], [0, 0, 0], [1, 0, 0]], [0.1], r'waypoints 0 and 1 coincide at \(0, 0, 0\)'),
        ([[0, 0, 0], [1, 0, 0], [1, 0.1, 0]], [0.2],
         r'corner 1 \(radius 0.2 m\) does not fit segment 1-2'),
        ([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [0.0], 'radius of corner 1 .* must be > 0'),
        ([[0, 0, 0], [1, 0, 0], [0, 0, 0]], [0.1], 'reverses the direction'),
        ([[0, 0, 0], [np.nan, 0, 0]], [], r'waypoint 1 \(nan, 0, 0\) is not finite'),
        ([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [np.nan], 'radius of corner 1 is not finite'),
        ([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [], 'need 1 corner radii for 3 waypoints, got 0'),
    ],
)
def test_path_errors(waypoints, radii, match):
    with pytest.raises(PathError, match=match):
        RoundedPath(waypoints, radii)


def test_two_arcs_competing_for_one_segment():
    # Each arc alone fits the short middle segment, together they do not.
    wp = [[0, 0, 0], [1, 0, 0], [1, 0.1, 0], [2, 0.1, 0]]
    RoundedPath(wp, [0.05, 0.05])
    with pytest.raises(PathError, match=r'corner 1 .*, corner 2 .* does not fit segment 1-2'):
        RoundedPath(wp, [0.06, 0.06])
