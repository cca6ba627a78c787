"""Kinematics of a 3-joint articulated arm (base yaw, shoulder pitch, elbow pitch).

The arm is the position part of an articulated industrial manipulator such as
the Performer MK3s of the paper: joint 1 turns the whole arm about the vertical
base axis, joints 2 and 3 are parallel pitch joints. The end-effector point
``p = (x, y, z)`` is the wrist centre, expressed in ``base_link`` (REP 103: x
forward, z up, metres, radians).

Angle conventions
-----------------
* ``q1``: base yaw, ``atan2(y, x)``; zero points the arm along +x.
* ``q2``: shoulder pitch, elevation of the upper arm above the horizontal plane
  through the shoulder.
* ``q3``: elbow pitch, angle of the forearm relative to the upper arm; ``q3 = 0``
  is the stretched arm. ``elbow='up'`` is the branch with ``q3 < 0`` (elbow
  above the shoulder-wrist line), ``elbow='down'`` the branch with ``q3 > 0``.

Forward kinematics::

    rho = a2 cos(q2) + a3 cos(q2 + q3)        (distance from the base axis)
    x = rho cos(q1),  y = rho sin(q1),  z = d1 + a2 sin(q2) + a3 sin(q2 + q3)

The Jacobian determinant is ``det J = -a2 a3 sin(q3) rho``: the arm is singular
with the wrist on the base axis (``rho = 0``) and with the elbow stretched or
folded (``sin q3 = 0``). The inverse kinematics is the classic closed form of
the planar two-link arm (law of cosines) after removing the base yaw, e.g.
Spong, Hutchinson and Vidyasagar, *Robot Modeling and Control*, 2006, sec. 3.3.

All functions are vectorized over rows: ``(N, 3)`` in, ``(N, 3)`` out (a single
``(3,)`` row is accepted and returned as ``(3,)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    'ArmGeometry',
    'KinematicsError',
    'UnreachableError',
    'SingularityError',
    'forward',
    'inverse',
    'jacobian',
    'joint_path_derivatives',
    'DEFAULT_AXIS_TOLERANCE',
    'DEFAULT_ELBOW_TOLERANCE',
]

#: Smallest allowed distance of the wrist from the base axis, m.
DEFAULT_AXIS_TOLERANCE = 1e-3
#: Smallest allowed ``|sin(q3)|`` (elbow neither stretched nor folded).
DEFAULT_ELBOW_TOLERANCE = 1e-3

ElbowBranch = Literal['up', 'down']


@dataclass(frozen=True)
class ArmGeometry:
    """Link lengths and elbow branch of the 3-joint arm.

    Parameters
    ----------
    shoulder_height : float
        ``d1``, height of the shoulder axis above the ``base_link`` origin, m.
    upper_arm : float
        ``a2``, shoulder axis to elbow axis, m (> 0).
    forearm : float
        ``a3``, elbow axis to the end-effector point, m (> 0).
    elbow : {'up', 'down'}
        Branch of the inverse kinematics (see the module docstring).
    """

    shoulder_height: float
    upper_arm: float
    forearm: float
    elbow: ElbowBranch = 'up'

    def __post_init__(self) -> None:
        for name in ('shoulder_height', 'upper_arm', 'forearm'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                msg = f'geometry.{name} must be a number in m, got {value!r}'
                raise ValueError(msg)
            if not np.isfinite(value):
                msg = f'geometry.{name} must be finite, got {value!r}'
                raise ValueError(msg)
            object.__setattr__(self, name, float(value))
        for name in ('upper_arm', 'forearm'):
            value = getattr(self, name)
            if value <= 0.0:
                msg = f'geometry.{name} must be > 0 m, got {value!r}'
                raise ValueError(msg)
        if self.elbow not in ('up', 'down'):
            msg = f"geometry.elbow must be 'up' or 'down', got {self.elbow!r}"
            raise ValueError(msg)

    @property
    def reach(self) -> float:
        """Largest shoulder-to-wrist distance ``a2 + a3``, m."""
        return self.upper_arm + self.forearm


class KinematicsError(ValueError):
    """A point the arm cannot serve.

    Attributes
    ----------
    index : int
        Row of the offending point in the input.
    point : tuple of float
        Its coordinates, m (or the joint angles, rad, for joint-space input).
    """

    def __init__(self, message: str, *, index: int, point: tuple[float, ...]) -> None:
        super().__init__(message)
        self.index = int(index)
        self.point = tuple(float(v) for v in point)


class UnreachableError(KinematicsError):
    """The point is outside the arm's workspace."""


class SingularityError(KinematicsError):
    """The point is at (or too near) a singular configuration."""


def _rows(values: ArrayLike, what: str) -> tuple[NDArray[np.float64], bool]:
    arr = np.asarray(values, dtype=float)
    single = arr.ndim == 1
    arr2 = np.atleast_2d(arr)
    if arr2.ndim != 2 or arr2.shape[1] != 3:
        msg = f'{what} must have shape (3,) or (N, 3), got {arr.shape}'
        raise ValueError(msg)
    return arr2, single


def _fmt(point: NDArray[np.float64]) -> str:
    return '(' + ', '.join(f'{v:.6g}' for v in point) + ')'


def forward(q: ArrayLike, geometry: ArmGeometry) -> NDArray[np.float64]:
    """Forward kinematics: joint angles to end-effector position.

    Parameters
    ----------
    q : array_like, shape (3,) or (N, 3)
        Joint angles ``(q1, q2, q3)``, rad.
    geometry : ArmGeometry
        Link lengths.

    Returns
    -------
    ndarray, shape like `q`
        End-effector points ``(x, y, z)`` in ``base_link``, m.

    Examples
    --------
    >>> g = ArmGeometry(shoulder_height=0.2, upper_arm=0.25, forearm=0.25)
    >>> forward([0.0, 0.0, 0.0], g)
    array([0.5, 0. , 0.2])
    """
    qq, single = _rows(q, 'q')
    q1, q2, q23 = qq[:, 0], qq[:, 1], qq[:, 1] + qq[:, 2]
    a2, a3 = geometry.upper_arm, geometry.forearm
    rho = a2 * np.cos(q2) + a3 * np.cos(q23)
    out = np.empty_like(qq)
    out[:, 0] = rho * np.cos(q1)
    out[:, 1] = rho * np.sin(q1)
    out[:, 2] = geometry.shoulder_height + a2 * np.sin(q2) + a3 * np.sin(q23)
    return out[0] if single else out


def inverse(
    p: ArrayLike,
    geometry: ArmGeometry,
    *,
    label: str = 'point',
    axis_tolerance: float = DEFAULT_AXIS_TOLERANCE,
    elbow_tolerance: float = DEFAULT_ELBOW_TOLERANCE,
) -> NDArray[np.float64]:
    """Closed-form inverse kinematics on the branch ``geometry.elbow``.

    Parameters
    ----------
    p : array_like, shape (3,) or (N, 3)
        End-effector points ``(x, y, z)`` in ``base_link``, m.
    geometry : ArmGeometry
        Link lengths and elbow branch.
    label : str, optional
        What the rows are, used in error messages (e.g. ``'waypoint'``).
    axis_tolerance : float, optional
        Smallest allowed distance of a point from the base axis, m.
    elbow_tolerance : float, optional
        Smallest allowed ``|sin(q3)|``.

    Returns
    -------
    ndarray, shape like `p`
        Joint angles ``(q1, q2, q3)``, rad; ``q1`` in (-pi, pi].

    Raises
    ------
    UnreachableError
        A point farther from the shoulder than ``a2 + a3`` or nearer than
        ``|a2 - a3|``, or a non-finite point. The first such row is named.
    SingularityError
        A point within `axis_tolerance` of the base axis, or where the elbow is
        within `elbow_tolerance` of stretched or folded.
    """
    pp, single = _rows(p, 'p')
    a2, a3 = geometry.upper_arm, geometry.forearm
    bad = ~np.all(np.isfinite(pp), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        msg = f'{label} {i} at {_fmt(pp[i])} m is not finite'
        raise UnreachableError(msg, index=i, point=pp[i])
    x, y = pp[:, 0], pp[:, 1]
    rz = pp[:, 2] - geometry.shoulder_height
    rho = np.hypot(x, y)
    dist2 = rho * rho + rz * rz
    c3 = (dist2 - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
    out_of_reach = np.abs(c3) > 1.0
    if out_of_reach.any():
        i = int(np.flatnonzero(out_of_reach)[0])
        d = float(np.sqrt(dist2[i]))
        msg = (
            f'{label} {i} at {_fmt(pp[i])} m is unreachable: shoulder-to-point distance '
            f'{d:.6g} m is outside [{abs(a2 - a3):.6g}, {a2 + a3:.6g}] m'
        )
        raise UnreachableError(msg, index=i, point=pp[i])
    on_axis = rho < axis_tolerance
    if on_axis.any():
        i = int(np.flatnonzero(on_axis)[0])
        msg = (
            f'{label} {i} at {_fmt(pp[i])} m is singular: {rho[i]:.3g} m from the base axis '
            f'(< {axis_tolerance:.3g} m), base yaw undefined'
        )
        raise SingularityError(msg, index=i, point=pp[i])
    s3_abs = np.sqrt(np.clip(1.0 - c3 * c3, 0.0, None))
    elbow_singular = s3_abs < elbow_tolerance
    if elbow_singular.any():
        i = int(np.flatnonzero(elbow_singular)[0])
        state = 'stretched' if c3[i] > 0 else 'folded'
        msg = (
            f'{label} {i} at {_fmt(pp[i])} m is singular: elbow {state} '
            f'(|sin q3| = {s3_abs[i]:.3g} < {elbow_tolerance:.3g})'
        )
        raise SingularityError(msg, index=i, point=pp[i])
    s3 = -s3_abs if geometry.elbow == 'up' else s3_abs
    out = np.empty_like(pp)
    out[:, 0] = np.arctan2(y, x)
    out[:, 2] = np.arctan2(s3, c3)
    out[:, 1] = np.arctan2(rz, rho) - np.arctan2(a3 * s3, a2 + a3 * c3)
    return out[0] if single else out


def jacobian(q: ArrayLike, geometry: ArmGeometry) -> NDArray[np.float64]:
    """Jacobian ``dp/dq`` of the end-effector position.

    Parameters
    ----------
    q : array_like, shape (3,) or (N, 3)
        Joint angles, rad.
    geometry : ArmGeometry
        Link lengths.

    Returns
    -------
    ndarray, shape (3, 3) or (N, 3, 3)
        ``J[..., i, j] = d p_i / d q_j``, m/rad. ``det J = -a2 a3 sin(q3) rho``.
    """
    qq, single = _rows(q, 'q')
    q1, q2, q23 = qq[:, 0], qq[:, 1], qq[:, 1] + qq[:, 2]
    a2, a3 = geometry.upper_arm, geometry.forearm
    c1, s1 = np.cos(q1), np.sin(q1)
    rho = a2 * np.cos(q2) + a3 * np.cos(q23)
    h = a2 * np.sin(q2) + a3 * np.sin(q23)  # z - d1
    drho2, drho3 = -h, -a3 * np.sin(q23)
    dz3 = a3 * np.cos(q23)
    jac = np.zeros((qq.shape[0], 3, 3))
    jac[:, 0, 0] = -rho * s1
    jac[:, 0, 1] = c1 * drho2
    jac[:, 0, 2] = c1 * drho3
    jac[:, 1, 0] = rho * c1
    jac[:, 1, 1] = s1 * drho2
    jac[:, 1, 2] = s1 * drho3
    jac[:, 2, 1] = rho
    jac[:, 2, 2] = dz3
    return jac[0] if single else jac


def _velocity_product(
    q: NDArray[np.float64], dq: NDArray[np.float64], geometry: ArmGeometry
) -> NDArray[np.float64]:
    """Second-order term ``sum_jk d2p/(dq_j dq_k) dq_j dq_k`` (rows)."""
    q1, q2, q23 = q[:, 0], q[:, 1], q[:, 1] + q[:, 2]
    w1, w2, w23 = dq[:, 0], dq[:, 1], dq[:, 1] + dq[:, 2]
    a2, a3 = geometry.upper_arm, geometry.forearm
    c1, s1 = np.cos(q1), np.sin(q1)
    rho = a2 * np.cos(q2) + a3 * np.cos(q23)
    drho = -(a2 * np.sin(q2) * w2 + a3 * np.sin(q23) * w23)
    ddrho = -(a2 * np.cos(q2) * w2 * w2 + a3 * np.cos(q23) * w23 * w23)
    ddz = -(a2 * np.sin(q2) * w2 * w2 + a3 * np.sin(q23) * w23 * w23)
    out = np.empty_like(q)
    out[:, 0] = ddrho * c1 - 2.0 * drho * s1 * w1 - rho * c1 * w1 * w1
    out[:, 1] = ddrho * s1 + 2.0 * drho * c1 * w1 - rho * s1 * w1 * w1
    out[:, 2] = ddz
    return out


def joint_path_derivatives(
    q: ArrayLike,
    dp: ArrayLike,
    ddp: ArrayLike,
    geometry: ArmGeometry,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Joint-space derivatives along a Cartesian path.

    For ``q(s) = IK(p(s))``: ``q' = J^-1 p'`` and
    ``q'' = J^-1 (p'' - H(q)[q', q'])``, where ``H[q', q']`` is the second-order
    (velocity product) term of the forward kinematics.

    Parameters
    ----------
    q : array_like, shape (N, 3)
        Joint angles on the path, rad (from :func:`inverse`).
    dp, ddp : array_like, shape (N, 3)
        ``dp/ds`` (dimensionless when s is arc length) and ``d2p/ds2`` (1/m).
    geometry : ArmGeometry
        Link lengths.

    Returns
    -------
    dq : ndarray, shape (N, 3)
        ``dq/ds``, rad per unit of s.
    ddq : ndarray, shape (N, 3)
        ``d2q/ds2``, rad per unit of s squared.
    """
    qq = np.atleast_2d(np.asarray(q, dtype=float))
    dpp = np.atleast_2d(np.asarray(dp, dtype=float))
    ddpp = np.atleast_2d(np.asarray(ddp, dtype=float))
    jac = jacobian(qq, geometry).reshape(-1, 3, 3)
    # numpy's stubs type solve() of float64 input as floating[Any].
    dq = cast(NDArray[np.float64], np.linalg.solve(jac, dpp[..., None])[..., 0])
    rhs = ddpp - _velocity_product(qq, dq, geometry)
    ddq = cast(NDArray[np.float64], np.linalg.solve(jac, rhs[..., None])[..., 0])
    return dq, ddq
