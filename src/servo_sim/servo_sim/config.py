"""Configuration of the servo simulator node: one frozen dataclass, one validator."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from numbers import Real
from typing import Literal, get_args

from ff_common.validation import check_positive

__all__ = ['Mode', 'MODEL_FIELDS', 'ServoConfig', 'ServoConfigError', 'validate']

Mode = Literal['lockstep', 'wall_clock']

#: Fields that change the drive's loop model: changed only while the drive is at rest.
MODEL_FIELDS = ('kp', 'kv', 'w_max', 'period')


class ServoConfigError(ValueError):
    """A servo parameter has an invalid value; the message names both."""


@dataclass(frozen=True)
class ServoConfig:
    """Servo simulator settings (DESIGN.md 2 defaults).

    Attributes
    ----------
    kp, kv : float
        Position and velocity gains in 1/s.
    w_max : float
        Control-input saturation in rad/s (> 0; the drive always saturates).
    period : float
        Drive period T in s; also the period of the ``joint_states`` broadcast.
    mode : {'lockstep', 'wall_clock'}
        'lockstep': one model step per received command (deterministic).
        'wall_clock': the drive's own T clock; a missing command holds the
        last one, and the hold is counted.
    qos_depth : int
        History depth of the command subscription and the outputs.
    joint_names : tuple of str
        The drive's joints, in the order of its outputs; commands are matched
        by name (default: the reference arm's three joints).
    initial_positions : tuple of float
        Where the drive is at rest at start-up and after ``~/reset``, in rad,
        one per joint name.
    command_timeout : float
        Seconds without a command after which the command stream counts as
        ended (an ERROR if the drive was moving); from then on the drive
        steps on its own clock, holding the last command.
    idle_timeout : float
        Seconds without a command (at least ``command_timeout``) after which
        a drive at rest parks: it stops stepping (the step count freezes)
        while ``joint_states`` keeps being broadcast every T. A drive still
        settling keeps stepping, holding the last command, until it is at rest.
    """

    kp: float = 37.5
    kv: float = 150.0
    w_max: float = 0.7
    period: float = 0.002
    mode: Mode = 'lockstep'
    qos_depth: int = 1000
    joint_names: tuple[str, ...] = ('joint1', 'joint2', 'joint3')
    initial_positions: tuple[float, ...] = (0.0, 0.0, 0.0)
    command_timeout: float = 0.1
    idle_timeout: float = 0.5


def _joint_problems(cfg: ServoConfig) -> list[str]:
    problems = []
    names = cfg.joint_names
    if (not isinstance(names, tuple) or not names
            or not all(isinstance(n, str) and n for n in names)):
        problems.append(f'joint_names must be a non-empty list of non-empty strings, '
                        f'got {names!r}')
    elif len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        problems.append(f'joint_names must be unique, got {list(names)!r} ({dup} repeated)')
    positions = cfg.initial_positions
    if not isinstance(positions, tuple) or not all(
            isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(v)
            for v in positions):
        problems.append(f'initial_positions must be a list of finite numbers [rad], '
                        f'got {positions!r}')
    elif isinstance(names, tuple) and len(positions) != len(names):
        problems.append(f'initial_positions must have one value per joint name '
                        f'({len(names)}: {list(names)!r}), got {len(positions)}: '
                        f'{list(positions)!r}')
    return problems


def validate(cfg: ServoConfig) -> ServoConfig:
    """Return ``cfg`` (``initial_positions`` as floats), or raise :class:`ServoConfigError`
    naming each bad field and value.

    Examples
    --------
    >>> validate(ServoConfig(initial_positions=(0, 1, 2))).initial_positions
    (0.0, 1.0, 2.0)
    >>> try:
    ...     validate(ServoConfig(initial_positions=(0.0,)))
    ... except ServoConfigError as exc:
    ...     print(exc)  # doctest: +NORMALIZE_WHITESPACE
    initial_positions must have one value per joint name
    (3: ['joint1', 'joint2', 'joint3']), got 1: [0.0]
    """
    problems = []
    for name in ('kp', 'kv', 'w_max', 'period', 'command_timeout', 'idle_timeout'):
        try:
            check_positive(name, getattr(cfg, name))
        except ValueError as exc:
            problems.append(str(exc))
    if cfg.mode not in get_args(Mode):
        problems.append(f"mode must be 'lockstep' or 'wall_clock', got {cfg.mode!r}")
    if isinstance(cfg.qos_depth, bool) or not isinstance(cfg.qos_depth, int) or cfg.qos_depth < 1:
        problems.append(f'qos_depth must be an integer >= 1, got {cfg.qos_depth!r}')
    problems += _joint_problems(cfg)
    if problems:
        raise ServoConfigError('; '.join(problems))
    return replace(cfg, initial_positions=tuple(float(v) for v in cfg.initial_positions))
