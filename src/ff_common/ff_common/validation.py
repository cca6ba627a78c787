"""Argument and array validation shared by the numerical cores.

One copy of the checks used by every core of the pipeline (the servo model,
the compensator, the simulator's drive, the taught data).  Every check raises
:class:`ValueError` with a message that names the argument and repeats the
offending value, e.g. ``"kv must be a finite number > 0, got -1.0"``.  The
message is always built first and then raised.

Trajectories are float arrays of shape ``(N, J)``: N samples (rows) at a
fixed period, J joints (columns).  A 1-D array is *rejected* (it is ambiguous
whether it is N samples of one joint or one sample of N joints); reshape it
with ``r.reshape(-1, 1)`` for a single joint.

Validate once at the boundary: a function that has checked a trajectory
passes it on with ``check_finite=False`` (the convention of
``scipy.linalg``), which skips the O(N J) finiteness scan and keeps the
O(1) shape checks.
"""

from __future__ import annotations

import math
from numbers import Real
from typing import Any

import numpy as np
import numpy.typing as npt
from numpy.typing import NDArray

__all__ = [
    'check_positive',
    'check_negative',
    'check_nonnegative',
    'check_open_unit_interval',
    'check_optional_positive',
    'check_mu_range',
    'check_trajectory',
    'check_vector',
]


def _as_real(name: str, value: Any, requirement: str) -> float:
    """Return ``value`` as a finite float or raise naming ``requirement``."""
    ok = isinstance(value, (Real, np.integer, np.floating)) and not isinstance(value, bool)
    if ok:
        out = float(value)
        if math.isfinite(out):
            return out
    message = f'{name} must be a finite number {requirement}, got {value!r}'
    raise ValueError(message)


def check_positive(name: str, value: Any) -> float:
    """Return ``value`` as float if it is finite and > 0.

    Examples
    --------
    >>> check_positive('kv', 150)
    150.0
    """
    out = _as_real(name, value, '> 0')
    if out <= 0.0:
        message = f'{name} must be a finite number > 0, got {value!r}'
        raise ValueError(message)
    return out


def check_optional_positive(name: str, value: Any) -> float | None:
    """Like :func:`check_positive` but lets ``None`` through (no limit)."""
    if value is None:
        return None
    out = _as_real(name, value, '> 0 (or None)')
    if out <= 0.0:
        message = f'{name} must be a finite number > 0 (or None), got {value!r}'
        raise ValueError(message)
    return out


def check_nonnegative(name: str, value: Any) -> float:
    """Return ``value`` as float if it is finite and >= 0."""
    out = _as_real(name, value, '>= 0')
    if out < 0.0:
        message = f'{name} must be a finite number >= 0, got {value!r}'
        raise ValueError(message)
    return out


def check_negative(name: str, value: Any) -> float:
    """Return ``value`` as float if it is finite and < 0 (a stable real pole)."""
    out = _as_real(name, value, '< 0')
    if out >= 0.0:
        message = f'{name} must be a finite number < 0, got {value!r}'
        raise ValueError(message)
    return out


def check_open_unit_interval(name: str, value: Any) -> float:
    """Return ``value`` as float if it lies in the open interval (0, 1)."""
    out = _as_real(name, value, 'in (0, 1)')
    if not 0.0 < out < 1.0:
        message = f'{name} must be a finite number in (0, 1), got {value!r}'
        raise ValueError(message)
    return out


def check_mu_range(name: str, value: Any) -> tuple[float, float]:
    """Return ``(fastest, slowest)`` with ``fastest < slowest < 0``."""
    try:
        fastest, slowest = value
    except (TypeError, ValueError):
        message = f'{name} must be a pair (fastest, slowest) of poles < 0, got {value!r}'
        raise ValueError(message) from None
    fastest = check_negative(f'{name}[0]', fastest)
    slowest = check_negative(f'{name}[1]', slowest)
    if not fastest < slowest:
        message = (f'{name} must be (fastest, slowest) with fastest < slowest < 0, '
                   f'got {value!r}')
        raise ValueError(message)
    return fastest, slowest


def _as_float_array(name: str, value: Any) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        message = (f'{name} must be a rectangular array of real numbers '
                   f'(ragged or non-numeric input?), got {_short(value)}: {exc}')
        raise ValueError(message) from None
    return arr


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def _check_finite(name: str, arr: NDArray[np.float64]) -> None:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        index = tuple(int(i) for i in bad)
        message = (f'{name} must contain only finite numbers, got {float(arr[index])!r} '
                   f'at index {index}')
        raise ValueError(message)


def check_trajectory(name: str, value: npt.ArrayLike, *, min_samples: int = 2,
                     check_finite: bool = True) -> NDArray[np.float64]:
    """Return ``value`` as a finite float array of shape (N, J), N >= min_samples.

    Parameters
    ----------
    name : str
        Argument name used in the error message.
    value : array_like, shape (N, J)
        Samples in rows, joints in columns.  1-D input is rejected.
    min_samples : int, optional
        Smallest accepted N (default 2: a differential input needs two samples).
    check_finite : bool, optional
        Scan for NaN/inf (default True). Pass False only for an array that a
        caller has already checked (see the module docstring).

    Returns
    -------
    ndarray, shape (N, J), float64
        A (possibly shared) float view of the input; callers must not write to it.

    Raises
    ------
    ValueError
        Ragged or non-numeric input, wrong number of dimensions, no joints,
        fewer than ``min_samples`` samples, or a NaN/inf entry.
    """
    arr = _as_float_array(name, value)
    if arr.ndim != 2:
        hint = ' (for one joint use r.reshape(-1, 1))' if arr.ndim == 1 else ''
        message = (f'{name} must be a 2-D array of shape (N samples, J joints){hint}, '
                   f'got shape {arr.shape}')
        raise ValueError(message)
    if arr.shape[1] < 1:
        message = f'{name} must have at least one joint (column), got shape {arr.shape}'
        raise ValueError(message)
    if arr.shape[0] < min_samples:
        message = (f'{name} must have at least {min_samples} samples (rows), '
                   f'got shape {arr.shape}')
        raise ValueError(message)
    if check_finite:
        _check_finite(name, arr)
    return arr


def check_vector(name: str, value: npt.ArrayLike, size: int | None = None) -> NDArray[np.float64]:
    """Return ``value`` as a finite 1-D float array (of length ``size`` if given)."""
    arr = _as_float_array(name, value)
    if arr.ndim != 1 or arr.size < 1 or (size is not None and arr.size != size):
        want = f'({size},)' if size is not None else '(J,) with J >= 1'
        message = f'{name} must be a 1-D array of shape {want}, got shape {arr.shape}'
        raise ValueError(message)
    _check_finite(name, arr)
    return arr
