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
        rad = np.asarray(radii, dtype=float).reshape(-1)
        if rad.shape[0] != k - 2:
            msg = f'need {k - 2} corner radii for {k} waypoints, got {rad.shape[0]}'
            raise PathError(msg)
        if not np.all(np.isfinite(rad)):
            i = int(np.flatnonzero(~np.isfinite(rad))[0])
            msg = f'radius of corner {i + 1} is not finite: {rad[i]!r}'
            raise PathError(msg)
        seg = np.diff(pts, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        dup = seg_len < DUPLICATE_TOLERANCE
        if dup.any():
            i = int(np.flatnonzero(dup)[0])
            msg = f'waypoints {i} and {i + 1} coincide at {_fmt(pts[i])} m'
            raise PathError(msg)
        unit = seg / seg_len[:, None]

        # Corner geometry: turning angle and tangent length per interior waypoint.
        tangent_len = np.zeros(k)  # claimed on both adjacent segments
        arcs: dict[int, tuple[float, float, NDArray[np.float64], NDArray[np.float64]]] = {}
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
            arcs[c] = (radius, theta, u_in, normal)
        for j in range(k - 1):
            claimed = tangent_len[j] + tangent_len[j + 1]
            if claimed > seg_len[j] * (1.0 + 1e-12):
                culprits = [c for c in (j, j + 1) if c in arcs]
                which = ', '.join(f'corner {c} (radius {arcs[c][0]:.6g} m)' for c in culprits)
                msg = (
                    f'{which} does not fit segment {j}-{j + 1}: its arcs need '
                    f'{claimed:.6g} m of the segment\'s {seg_len[j]:.6g} m'
                )
                raise PathError(msg)

        # Pieces in order: line, (arc, line)*.
        kinds: list[str] = []
        starts, units, centers, e1s, e2s, radii_p, s0s, lens = [], [], [], [], [], [], [], []
        pieces: list[Piece] = []
        s = 0.0

        def add(kind: str, start, u, center, e1, e2, radius, length, corner, end) -> None:
            nonlocal s
            if length <= 1e-12:
                return
            kinds.append(kind)
            starts.append(start)
            units.append(u)
            centers.append(center)
            e1s.append(e1)
            e2s.append(e2)
            radii_p.append(radius)
            s0s.append(s)
            lens.append(length)
            pieces.append(
                Piece(
                    kind=kind,  # type: ignore[arg-type]
                    s_start=s,
                    s_end=s + length,
                    start=_vec(start),
                    end=_vec(end),
                    radius=radius,
                    center=None if kind == 'line' else _vec(center),
                    corner=corner,
                )
            )
            s += length

        zero = np.zeros(3)
        for j in range(k - 1):
            a = pts[j] + tangent_len[j] * unit[j]
            b = pts[j + 1] - tangent_len[j + 1] * unit[j]
            add('line', a, unit[j], zero, zero, zero, np.inf, float(np.linalg.norm(b - a)), None, b)
            c = j + 1
            if c in arcs:
                radius, theta, u_in, normal = arcs[c]
                center = b + radius * normal
                end = pts[c] + tangent_len[c] * unit[c]
                add('arc', b, u_in, center, -normal, u_in, radius, radius * theta, c, end)

        self._waypoints = pts.copy()
        self._radii = rad.copy()
        self._is_arc = np.array([kd == 'arc' for kd in kinds])
        self._start = np.array(starts)
        self._unit = np.array(units)
        self._center = np.array(centers)
        self._e1 = np.array(e1s)
        self._e2 = np.array(e2s)
        self._radius = np.array(radii_p)
        self._s0 = np.array(s0s)
        self._len = np.array(lens)
        self._pieces = tuple(pieces)
        self._length = s
        self._breakpoints = np.append(self._s0, s)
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
        out = np.where(arc, circ, line)
        return out[0] if scalar else out
