"""Configuration of the servo simulator node: one frozen dataclass, one validator."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

from ff_common.validation import check_positive

__all__ = ['Mode', 'ServoConfig', 'ServoConfigError', 'validate']

Mode = Literal['lockstep', 'wall_clock']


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
        Drive period T in s.
    mode : {'lockstep', 'wall_clock'}
        'lockstep': one model step per received command (deterministic).
        'wall_clock': the drive's own T clock; a missing command holds the
        last one, and the hold is counted.
    qos_depth : int
        History depth of the command subscription and the outputs.
    idle_timeout : float
        Wall-clock mode: seconds without a command after which the drive
        stops stepping (and publishing) until the next command.
    """

    kp: float = 37.5
    kv: float = 150.0
    w_max: float = 0.7
    period: float = 0.002
    mode: Mode = 'lockstep'
    qos_depth: int = 1000
    idle_timeout: float = 0.5


def validate(cfg: ServoConfig) -> ServoConfig:
    """Return ``cfg``, or raise :class:`ServoConfigError` naming each bad field and value."""
    problems = []
    for name in ('kp', 'kv', 'w_max', 'period', 'idle_timeout'):
        try:
            check_positive(name, getattr(cfg, name))
        except ValueError as exc:
            problems.append(str(exc))
    if cfg.mode not in get_args(Mode):
        problems.append(f"mode must be 'lockstep' or 'wall_clock', got {cfg.mode!r}")
    if isinstance(cfg.qos_depth, bool) or not isinstance(cfg.qos_depth, int) or cfg.qos_depth < 1:
        problems.append(f'qos_depth must be an integer >= 1, got {cfg.qos_depth!r}')
    if problems:
        raise ServoConfigError('; '.join(problems))
    return cfg
