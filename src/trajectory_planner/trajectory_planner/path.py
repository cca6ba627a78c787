"""Geometric path: straight segments between waypoints, corners rounded by arcs.

Each interior corner ``P_i`` with turning angle ``theta_i`` (between the
incoming and outgoing directions) is replaced by the circular arc of radius
``R_i`` tangent to both segments. Its tangent points lie at the distance
``t_i = R_i tan(theta_i / 2)`` from the corner along either segment, so the
arcs fit when, on every segment, the tangent lengths claimed at its two ends do
not exceed the segment's length. A straight-through (collinear) corner needs no
arc; its radius is ignored. The result is C1 (continuous tangent); the
curvature jumps from 0 to ``1/R_i`` at the line/arc joins.

The path is parameterized by arc length ``s`` in m, so ``|p'(s)| = 1`` and
``|p''(s)|`` is the curvature (0 on lines, ``1/R`` on arcs). This is the
"objective trajectory with rounded corners" of the paper's section IV-A
(Munasinghe et al., IEEE/ASME Trans. Mechatronics, 2005; the paper uses radii of
7.5 mm and 7.4 mm).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['PathError', 'Piece', 'RoundedPath', 'COLLINEAR_TOLERANCE', 'DUPLICATE_TOLERANCE']

#: Turning angles below this (rad) count as a straight-through corner.
COLLINEAR_TOLERANCE = 1e-9
#: Consecutive waypoints nearer than this (m) are duplicates.
DUPLICATE_TOLERANCE = 1e-9


class PathError(ValueError):
    """The waypoints and radii do not define a valid rounded path."""


@dataclass(frozen=True)
class Piece:
    """One line or arc of the path.

    Attributes
    ----------
    kind : {'line', 'arc'}
        Piece type.
    s_start, s_end : float
        Arc-length interval of the piece, m.
    start, end : tuple of float
        End points, m.
    radius : float
        Arc radius, m (``inf`` for a line).
    center : tuple of float or None
        Arc centre, m (None for a line).
    corner : int or None
        Index of the waypoint an arc rounds (None for a line).
    """

    kind: Literal['line', 'arc']
    s_start: float
    s_end: float
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius: float
    center: tuple[float, float, float] | None
    corner: int | None

    @property
    def length(self) -> float:
        """Arc length of the piece, m."""
        return self.s_end - self.s_start


def _vec(v: NDArray[np.float64]) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _fmt(v: NDArray[np.float64]) -> str:
    return '(' + ', '.join(f'{x:.6g}' for x in v) + ')'


def _check_waypoints(waypoints: ArrayLike) -> NDArray[np.float64]:
    """Waypoints as a finite (K, 3) float array, K >= 2, or raise :class:`PathError`."""
    pts = np.asarray(waypoints, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        msg = f'waypoints must have shape (K, 3), got {pts.shape}'
        raise PathError(msg)
    k = pts.shape[0]
    if k < 2:
        msg = f'a path needs at least 2 waypoints, got {k}'
        raise PathError(msg)
    bad = ~np.all(np.isfinite(pts), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        msg = f'waypoint {i} {_fmt(pts[i])} is not finite'
        raise PathError(msg)
    return pts


def _check_radii(radii: ArrayLike, k: int) -> NDArray[np.float64]:
    """Corner radii as a finite (K - 2,) float array, or raise :class:`PathError`."""
    rad = np.asarray(radii, dtype=float).reshape(-1)
    if rad.shape[0] != k - 2:
        msg = f'need {k - 2} corner radii for {k} waypoints, got {rad.shape[0]}'
        raise PathError(msg)
    if not np.all(np.isfinite(rad)):
        i = int(np.flatnonzero(~np.isfinite(rad))[0])
        msg = f'radius of corner {i + 1} is not finite: {rad[i]!r}'
        raise PathError(msg)
    return rad


def _segments(pts: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Length (K - 1,) in m and unit direction (K - 1, 3) of each segment.

    Raises :class:`PathError` for coinciding consecutive waypoints.
    """
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    dup = seg_len < DUPLICATE_TOLERANCE
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        msg = f'waypoints {i} and {i + 1} coincide at {_fmt(pts[i])} m'
        raise PathError(msg)
    return seg_len, seg / seg_len[:, None]


@dataclass(frozen=True)
class _Arc:
    """The rounding of one corner: radius (m), turning angle theta (rad), the
    incoming unit direction and the unit normal towards the arc centre."""

    radius: float
    theta: float
    u_in: NDArray[np.float64]
    normal: NDArray[np.float64]


def _corner_arcs(
    pts: NDArray[np.float64], rad: NDArray[np.float64], unit: NDArray[np.float64]
) -> tuple[NDArray[np.float64], dict[int, _Arc]]:
    """Tangent length ``R tan(theta / 2)`` per waypoint (0 at the ends and at
    straight-through corners, m) and the arc of every real corner, by waypoint index.

    Raises :class:`PathError` for a non-positive radius at a real corner or a
    corner that reverses the direction.
    """
    k = pts.shape[0]
    tangent_len = np.zeros(k)  # claimed on both adjacent segments
    arcs: dict[int, _Arc] = {}
    for c in range(1, k - 1):
        u_in, u_out = unit[c - 1], unit[c]
        cos_t = float(np.clip(u_in @ u_out, -1.0, 1.0))
        theta = float(np.arccos(cos_t))
        if theta < COLLINEAR_TOLERANCE:
            continue  # straight through: no arc
        radius = float(rad[c - 1])
        if radius <= 0.0:
            msg = f'radius of corner {c} at {_fmt(pts[c])} m must be > 0, got {radius!r} m'
            raise PathError(msg)
        if np.pi - theta < COLLINEAR_TOLERANCE:
            msg = f'corner {c} at {_fmt(pts[c])} m reverses the direction; no arc fits'
            raise PathError(msg)
        perp = u_out - cos_t * u_in
        normal = perp / np.linalg.norm(perp)
        tangent_len[c] = radius * np.tan(0.5 * theta)
        arcs[c] = _Arc(radius, theta, u_in, normal)
    return tangent_len, arcs


def _check_fit(
    seg_len: NDArray[np.float64], tangent_len: NDArray[np.float64], arcs: dict[int, _Arc]
) -> None:
    """Raise :class:`PathError` naming the corners whose arcs overrun a segment."""
    for j in range(seg_len.shape[0]):
        claimed = tangent_len[j] + tangent_len[j + 1]
        if claimed > seg_len[j] * (1.0 + 1e-12):
            culprits = [c for c in (j, j + 1) if c in arcs]
            which = ', '.join(f'corner {c} (radius {arcs[c].radius:.6g} m)' for c in culprits)
            msg = (
                f'{which} does not fit segment {j}-{j + 1}: its arcs need '
                f'{claimed:.6g} m of the segment\'s {seg_len[j]:.6g} m'
            )
            raise PathError(msg)


class _PieceTable:
    """The pieces in path order, and the per-piece columns that
    :meth:`RoundedPath.evaluate` indexes (a line uses ``start`` and ``unit``;
    an arc ``p = center + radius (e1 cos phi + e2 sin phi)``, phi = ds / radius)."""

    def __init__(self) -> None:
        self.pieces: list[Piece] = []
        self.is_arc: list[bool] = []
        self.start: list[NDArray[np.float64]] = []
        self.unit: list[NDArray[np.float64]] = []
        self.center: list[NDArray[np.float64]] = []
        self.e1: list[NDArray[np.float64]] = []
        self.e2: list[NDArray[np.float64]] = []
        self.radius: list[float] = []
        self.s0: list[float] = []
        self.lengths: list[float] = []
        self.length = 0.0

    def add_line(self, start: NDArray[np.float64], end: NDArray[np.float64],
                 unit: NDArray[np.float64]) -> None:
        """Append the line from `start` to `end` (m) along `unit`."""
        zero = np.zeros(3)
        length = float(np.linalg.norm(end - start))
        self._add('line', start, end, unit, zero, zero, zero, np.inf, length, None)

    def add_arc(self, start: NDArray[np.float64], end: NDArray[np.float64],
                arc: _Arc, corner: int) -> None:
        """Append the arc rounding waypoint `corner`, from `start` to `end` (m)."""
        center = start + arc.radius * arc.normal
        self._add('arc', start, end, arc.u_in, center, -arc.normal, arc.u_in, arc.radius,
                  arc.radius * arc.theta, corner)

    def _add(self, kind: Literal['line', 'arc'], start: NDArray[np.float64],
             end: NDArray[np.float64], unit: NDArray[np.float64], center: NDArray[np.float64],
             e1: NDArray[np.float64], e2: NDArray[np.float64], radius: float, length: float,
             corner: int | None) -> None:
        if length <= 1e-12:
            return  # a corner's tangent points meet: no line between the arcs
        s = self.length
        self.is_arc.append(kind == 'arc')
        self.start.append(start)
        self.unit.append(unit)
        self.center.append(center)
        self.e1.append(e1)
        self.e2.append(e2)
        self.radius.append(radius)
        self.s0.append(s)
        self.lengths.append(length)
        self.pieces.append(Piece(kind=kind, s_start=s, s_end=s + length, start=_vec(start),
                                 end=_vec(end), radius=radius,
                                 center=None if kind == 'line' else _vec(center),
                                 corner=corner))
        self.length = s + length


def _build_pieces(
    pts: NDArray[np.float64], unit: NDArray[np.float64], tangent_len: NDArray[np.float64],
    arcs: dict[int, _Arc],
) -> _PieceTable:
    """Line, (arc, line)*: each segment shortened by its corners' tangent lengths."""
    table = _PieceTable()
    for j in range(pts.shape[0] - 1):
        a = pts[j] + tangent_len[j] * unit[j]
        b = pts[j + 1] - tangent_len[j + 1] * unit[j]
        table.add_line(a, b, unit[j])
        c = j + 1
        if c in arcs:
            table.add_arc(b, pts[c] + tangent_len[c] * unit[c], arcs[c], c)
    return table


class RoundedPath:
    """Arc-length parameterized path through waypoints with rounded corners.

    Parameters
    ----------
    waypoints : array_like, shape (K, 3)
        Cartesian waypoints, m; K >= 2.
    radii : array_like, shape (K - 2,)
        Corner radius for each interior waypoint, m (> 0; ignored for a
        straight-through corner).

    Raises
    ------
    PathError
        Fewer than 2 waypoints, wrong shapes, non-finite values, duplicate
        consecutive waypoints, a non-positive radius at a real corner, a corner
        that reverses direction, or a radius whose arc does not fit its two
        segments.

    Examples
    --------
    >>> path = RoundedPath([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [0.1])
    >>> [p.kind for p in path.pieces]
    ['line', 'arc', 'line']
    >>> round(path.length, 6)  # 2 - 2 * 0.1 + 0.1 * pi / 2
    1.95708
    """

    def __init__(self, waypoints: ArrayLike, radii: ArrayLike) -> None:
        pts = _check_waypoints(waypoints)
        rad = _check_radii(radii, pts.shape[0])
        seg_len, unit = _segments(pts)
        tangent_len, arcs = _corner_arcs(pts, rad, unit)
        _check_fit(seg_len, tangent_len, arcs)
        table = _build_pieces(pts, unit, tangent_len, arcs)

        self._waypoints = pts.copy()
        self._radii = rad.copy()
        self._is_arc = np.array(table.is_arc)
        self._start = np.array(table.start)
        self._unit = np.array(table.unit)
        self._center = np.array(table.center)
        self._e1 = np.array(table.e1)
        self._e2 = np.array(table.e2)
        self._radius = np.array(table.radius)
        self._s0 = np.array(table.s0)
        self._len = np.array(table.lengths)
        self._pieces = tuple(table.pieces)
        self._length = table.length
        self._breakpoints = np.append(self._s0, table.length)
        for arr in (self._waypoints, self._radii, self._breakpoints):
            arr.setflags(write=False)

    @property
    def length(self) -> float:
        """Total arc length, m."""
        return self._length

    @property
    def pieces(self) -> tuple[Piece, ...]:
        """Lines and arcs in path order."""
        return self._pieces

    @property
    def breakpoints(self) -> NDArray[np.float64]:
        """Arc lengths of the piece boundaries, from 0 to :attr:`length`, m."""
        return self._breakpoints

    @property
    def waypoints(self) -> NDArray[np.float64]:
        """The waypoints, shape (K, 3), m."""
        return self._waypoints

    def evaluate(
        self, s: ArrayLike, order: Literal[0, 1, 2] = 0, *, side: Literal['left', 'right'] = 'right'
    ) -> NDArray[np.float64]:
        """Position or derivative at arc lengths `s`.

        Parameters
        ----------
        s : array_like, shape (N,) or scalar
            Arc lengths, m; clipped to ``[0, length]``.
        order : {0, 1, 2}
            0: ``p(s)`` in m; 1: unit tangent ``p'(s)``; 2: ``p''(s)`` in 1/m
            (curvature vector, pointing to the arc centre).
        side : {'left', 'right'}
            Which piece a breakpoint belongs to. ``p''`` jumps at line/arc
            joins; ``p`` and ``p'`` do not.

        Returns
        -------
        ndarray, shape (N, 3) or (3,)
        """
        ss = np.asarray(s, dtype=float)
        scalar = ss.ndim == 0
        ss = np.clip(np.atleast_1d(ss), 0.0, self._length)
        idx = np.searchsorted(self._s0, ss, side=side) - 1
        idx = np.clip(idx, 0, len(self._s0) - 1)
        ds = (ss - self._s0[idx])[:, None]
        arc = self._is_arc[idx][:, None]
        radius = np.where(arc[:, 0], self._radius[idx], 1.0)[:, None]
        phi = ds / radius
        cos, sin = np.cos(phi), np.sin(phi)
        e1, e2 = self._e1[idx], self._e2[idx]
        if order == 0:
            line = self._start[idx] + self._unit[idx] * ds
            circ = self._center[idx] + radius * (e1 * cos + e2 * sin)
        elif order == 1:
            line = self._unit[idx]
            circ = -e1 * sin + e2 * cos
        elif order == 2:
            line = np.zeros_like(e1)
            circ = -(e1 * cos + e2 * sin) / radius
        else:
            msg = f'order must be 0, 1 or 2, got {order!r}'
            raise ValueError(msg)
        out: NDArray[np.float64] = np.where(arc, circ, line)
        if scalar:
            point: NDArray[np.float64] = out[0]
            return point
        return out
