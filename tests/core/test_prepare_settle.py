"""The end of a stream: prepare()'s settling tail (docs/models.md, "The end of a stream").

F has unit DC gain, but its transient after the last change of r lasts beyond the taught
data: cut off at the N taught samples, the reference scenario's stream (paper mu_m) ended
with a command step of 0.032 rad/s, 5.4e-5 rad short of r_end, and a drive that was still
moving, which servo_sim (REST_VELOCITY 1e-3 rad/s) reports as "commands stopped
mid-motion". prepare() now holds r_end for H more samples, H the fewest after which, in the
nominal model from the start state, |u - r_end| <= 1e-9 rad and |du|/T, |y'|, |w| <= 1e-6
rad/s on every joint from then on. Checked here for every selection on the reference
scenario against independent computations: the tail's bounds, the minimality of H, the
first N commands equal to the old u bit for bit, the exact check over the tail (its peak
unchanged on this scenario, so the recorded reports stay current), and the simulator's own
rest rule on a lockstep drive.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from ff_common.servo_model import simulate
from ff_common.taught import TaughtData
from ff_compensator.compensator import compensate, simulated_peak
from ff_compensator.config import CompensatorConfig, validate
from ff_compensator.prepare import (SETTLE_MAX_TIME, SETTLE_POSITION, SETTLE_VELOCITY,
                                    prepare, summary_rows)
from servo_sim.drive import REST_VELOCITY, Drive, commands_differ

BASE = validate(CompensatorConfig())
T = BASE.period

#: (name, config changes, H measured on the reference scenario (N = 1782, 3 joints)).
CASES = [
    ('paper', {}, 66),
    ('exact', {'selection': 'exact'}, 89),
    ('optimal', {'selection': 'optimal'}, 66),
    ('none', {'selection': 'none'}, 74),
    ('fixed -40', {'pole': -40.0}, 195),
    ('fixed -1500 zoh', {'pole': -1500.0}, 173),
    ('fixed -1500 tustin', {'pole': -1500.0, 'discretization': 'tustin'}, 57),
    ('exact tustin', {'selection': 'exact', 'discretization': 'tustin'}, 57),
    ('fixed -10 (slow)', {'pole': -10.0}, 977),
]


@pytest.fixture(scope='module')
def taught() -> TaughtData:
    from trajectory_planner.planning import plan
    from trajectory_planner.scenario import default_scenario_path, load_scenario

    return plan(load_scenario(default_scenario_path())).taught


def _old_commands(r: np.ndarray, mu: float | None, cfg: CompensatorConfig) -> np.ndarray:
    """u = F r over the taught samples alone (the stream before the tail)."""
    if mu is None:
        return r
    return compensate(r, mu, cfg.kv, cfg.kp, T, discretization=cfg.discretization)


def _rest_ratio(prep, start: np.ndarray) -> np.ndarray:
    """Per stream sample i >= 1: the largest of |u - r_end|, |du|/T, |y'| after the step and
    |w|, each over its bound (<= 1: at rest), from an independent simulation of the stream."""
    u, end = prep.commands, prep.reference[-1]
    w_max = None if prep.within_limit else prep.config.w_max      # a saturating drive
    _, v, w = simulate(np.vstack([u, u[-1:]]), BASE.kp, BASE.kv, T, w_max,
                       initial_position=start)
    ratios = [np.abs(u[1:] - end) / SETTLE_POSITION,
              np.abs(np.diff(u, axis=0)) / T / SETTLE_VELOCITY,
              np.abs(v[2:]) / SETTLE_VELOCITY,
              np.abs(w[1:-1]) / SETTLE_VELOCITY]
    return np.max(np.stack([np.max(x, axis=1) for x in ratios]), axis=0)


@pytest.mark.parametrize(('name', 'changes', 'expected'), CASES, ids=[c[0] for c in CASES])
def test_stream_ends_at_rest_for_every_selection(taught, name, changes, expected):
    cfg = validate(replace(BASE, **changes))
    r, start = taught.positions, taught.positions[0]
    prep = prepare(taught, cfg, start=start)
    n, h = taught.n_samples, prep.settle_samples
    assert h == expected and prep.settled
    assert prep.taught is taught and prep.taught.n_samples == n
    # the tail: r_end held; the commands are F's causal continuation of the old u
    assert prep.reference.shape == prep.commands.shape == (n + h, 3)
    assert np.array_equal(prep.reference[:n], r)
    assert np.array_equal(prep.reference[n:], np.repeat(r[-1:], h, axis=0))
    assert np.array_equal(prep.commands[:n], _old_commands(r, prep.mu, cfg))
    assert np.array_equal(prep.commands, _old_commands(prep.reference, prep.mu, cfg))
    # at rest within the bounds at the last sample and from H on; H is the first such
    ratio = _rest_ratio(prep, start)
    assert np.max(ratio[n - 2 + h:]) <= 1.0            # stream samples n-1+h ... (the last)
    assert ratio[n - 3 + h] > 1.0                      # n-2+h: not yet
    u = prep.commands
    assert np.max(np.abs(u[-1] - r[-1])) <= SETTLE_POSITION
    assert np.max(np.abs(u[-1] - u[-2])) / T <= SETTLE_VELOCITY
    # the exact check covers the tail; on this scenario the tail does not raise the peak
    if prep.mu is not None:
        assert np.array_equal(prep.simulated_peak,
                              simulated_peak(prep.reference, prep.mu, cfg.kv, cfg.kp, T,
                                             discretization=cfg.discretization,
                                             initial_position=start))
        assert np.array_equal(prep.simulated_peak,
                              simulated_peak(r, prep.mu, cfg.kv, cfg.kp, T,
                                             discretization=cfg.discretization))
    else:
        _, _, w = simulate(u, cfg.kp, cfg.kv, T, initial_position=start)
        np.testing.assert_allclose(prep.simulated_peak, np.max(np.abs(w), axis=0),
                                   rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(('name', 'changes', 'expected'), CASES[:6], ids=[c[0] for c in CASES[:6]])
def test_lockstep_drive_ends_at_rest_not_mid_motion(taught, name, changes, expected):
    """servo_sim's end-of-stream rule on a drive stepped through the whole stream: the
    last two commands do not differ and |y'| <= REST_VELOCITY after the last step (before
    the tail: both failed, e.g. paper mu_m 0.032 rad/s command step, |y'| 8.9e-3 rad/s)."""
    cfg = validate(replace(BASE, **changes))
    prep = prepare(taught, cfg, start=taught.positions[0])
    drive = Drive(cfg.kp, cfg.kv, T, cfg.w_max, taught.positions[0])
    for row in prep.commands:
        drive.step(row)
    assert not commands_differ(prep.commands[-2], prep.commands[-1], T)
    assert float(np.max(np.abs(drive.state.velocity))) <= SETTLE_VELOCITY < REST_VELOCITY
    assert drive.at_rest(prep.commands[-1])


def test_without_the_tail_the_reference_stream_ended_mid_motion(taught):
    """The bug, measured (paper mu_m): the first N commands end with a step of 0.032
    rad/s, 5.4e-5 rad short of r_end, with the drive moving at 8.9e-3 rad/s; the tail
    brings them to 1.3e-10 rad/s, 6.9e-13 rad and |y'| 9.6e-7 rad/s."""
    prep = prepare(taught, BASE, start=taught.positions[0])
    n, u, r_end = taught.n_samples, prep.commands, taught.positions[-1]
    assert np.max(np.abs(u[n - 1] - u[n - 2])) / T == pytest.approx(0.0320, abs=1e-4)
    assert np.max(np.abs(u[n - 1] - r_end)) == pytest.approx(5.36e-5, abs=1e-7)
    _, v, _ = simulate(u, BASE.kp, BASE.kv, T)
    assert np.max(np.abs(v[n])) == pytest.approx(8.86e-3, abs=1e-5)
    assert np.max(np.abs(v[n])) > REST_VELOCITY
    assert np.max(np.abs(u[-1] - u[-2])) / T < 2e-10
    assert np.max(np.abs(u[-1] - r_end)) < 1e-12


def test_summary_shows_the_tail(taught):
    prep = prepare(taught, BASE)
    rows = dict(summary_rows(prep))
    assert rows['samples'].startswith('1782 ')       # the taught samples, as before
    assert rows['settling tail'] == (
        "66 samples (132 ms) to |u - r_end| <= 1e-09 rad, |du|/T, |y'|, |w| <= 1e-06 rad/s "
        "(nominal loop)")


def test_a_transient_slower_than_the_limit_is_cut_and_said(taught):
    """mu = -1 1/s decays over tens of seconds: the tail stops at SETTLE_MAX_TIME (10 s)
    and the summary says NOT at rest."""
    prep = prepare(taught, replace(BASE, pole=-1.0))
    limit = round(SETTLE_MAX_TIME / T)
    assert prep.settle_samples == limit and not prep.settled
    assert prep.commands.shape[0] == taught.n_samples + limit
    assert np.max(np.abs(prep.commands[-1] - taught.positions[-1])) > SETTLE_POSITION
    assert 'NOT at rest' in dict(summary_rows(prep))['settling tail']


def test_tail_after_an_approach(taught):
    """Approach, then r, then the tail: the tail holds r_end and ends at rest."""
    cfg = validate(replace(BASE, approach=True))
    start = taught.positions[0] + np.array([0.05, -0.03, 0.02])
    prep = prepare(taught, cfg, start=start)
    m, n, h = prep.approach_samples, taught.n_samples, prep.settle_samples
    assert m > 0 and h > 0 and prep.settled
    assert prep.commands.shape[0] == m + n + h
    assert np.array_equal(prep.reference[m + n:], np.repeat(taught.positions[-1:], h, axis=0))
    assert np.max(_rest_ratio(prep, start)[m + n - 2 + h:]) <= 1.0
