"""Per-joint gains (issue 11, item 3): Kv and Kp one value or one per joint, one common mu.

Equal gains given per joint reproduce the single-gain numbers bit for bit; with one
slow joint that joint's mu_m (eq. 22 on its own dr_m and Kv) sets the common pole;
every per-joint computation equals the single-gain one on each column with its gains.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from ff_common.servo_model import gain_groups, simulate
from ff_common.taught import TaughtData
from ff_compensator.compensator import compensate, simulated_peak
from ff_compensator.config import CompensatorConfig, ConfigError, validate
from ff_compensator.optimal import plants, select_pole_optimal
from ff_compensator.pole_selection import (decay_horizon, default_mu_range, select_pole,
                                           select_pole_exact, select_pole_for_trajectory)
from ff_compensator.prepare import prepare, summary_rows
from ff_compensator.stopping import plan_stop
from ff_compensator.synthetic import triangular_profile

KV, KP, T, W_M = 150.0, 37.5, 0.002, 0.7
NAMES = ('joint1', 'joint2', 'joint3')
#: joint3 moves 95 % of joint2's dr_m but its drive is slower (Kv = 100, Kp = Kv/4).
SCALES = (0.6, 1.0, -0.95)
SLOW_KV = (150.0, 150.0, 100.0)
SLOW_KP = (37.5, 37.5, 25.0)


def _taught(r: np.ndarray) -> TaughtData:
    return TaughtData(NAMES, T, r)


@pytest.fixture(scope='module')
def profile() -> np.ndarray:
    return triangular_profile()


@pytest.fixture(scope='module')
def slow_profile() -> np.ndarray:
    return triangular_profile(scales=SCALES)


# -- equal gains: bit for bit --------------------------------------------------------

@pytest.mark.parametrize('disc', ['zoh', 'tustin'])
def test_equal_gains_tuple_is_bit_identical_to_scalar(profile: np.ndarray, disc: str) -> None:
    kv3, kp3 = (KV,) * 3, (KP,) * 3
    for mu in (-165.0, -1500.0):
        assert np.array_equal(compensate(profile, mu, kv3, kp3, T, discretization=disc),
                              compensate(profile, mu, KV, KP, T, discretization=disc))
        assert np.array_equal(simulated_peak(profile, mu, kv3, kp3, T, discretization=disc),
                              simulated_peak(profile, mu, KV, KP, T, discretization=disc))
    u = compensate(profile, -1500.0, KV, KP, T, discretization=disc)
    for w_max in (None, W_M):
        for a, b in zip(simulate(u, kp3, kv3, T, w_max), simulate(u, KP, KV, T, w_max),
                        strict=True):
            assert np.array_equal(a, b)
    a, b = (select_pole_exact(profile, W_M, kv, kp, T, discretization=disc)
            for kv, kp in ((kv3, kp3), (KV, KP)))
    assert a.mu == b.mu and a.evaluations == b.evaluations
    assert np.array_equal(a.simulated_peak, b.simulated_peak)
    assert (a.eta, a.predicted_peak, a.dr_joint) == (b.eta, b.predicted_peak, b.dr_joint)


def test_equal_gains_paper_and_optimal_selections_bit_identical(profile: np.ndarray) -> None:
    a = select_pole_for_trajectory(profile, W_M, (KV,) * 3, T)
    b = select_pole_for_trajectory(profile, W_M, KV, T)
    assert (a.mu, a.eta, a.predicted_peak, a.dr_joint, a.evaluations, a.note) == \
        (b.mu, b.eta, b.predicted_peak, b.dr_joint, b.evaluations, b.note)
    o1 = select_pole_optimal(profile, W_M, (KV,) * 3, (KP,) * 3, T, gain_uncertainty=0.1)
    o2 = select_pole_optimal(profile, W_M, KV, KP, T, gain_uncertainty=0.1)
    assert o1.mu == o2.mu and o1.error == o2.error and o1.evaluations == o2.evaluations
    assert np.array_equal(o1.peak, o2.peak)


@pytest.mark.parametrize('selection', ['paper', 'exact', 'optimal', 'none'])
def test_equal_gains_prepare_bit_identical(profile: np.ndarray, selection: str) -> None:
    scalar = CompensatorConfig(selection=selection)
    tup = replace(scalar, kv=(KV,) * 3, kp=(KP,) * 3)
    a, b = prepare(_taught(profile), validate(tup)), prepare(_taught(profile), scalar)
    assert a.mu == b.mu and np.array_equal(a.commands, b.commands)
    assert np.array_equal(a.simulated_peak, b.simulated_peak)
    assert (a.eta, a.dr_max, a.dr_joint, a.predicted_peak) == \
        (b.eta, b.dr_max, b.dr_joint, b.predicted_peak)
    strip = {'compute time [ms]'}
    assert [r for r in summary_rows(a) if r[0] not in strip] == \
        [r for r in summary_rows(b) if r[0] not in strip]


# -- one slow joint -----------------------------------------------------------------

def test_slow_joint_sets_mu(slow_profile: np.ndarray) -> None:
    """joint3 carries 95 % of joint2's dr_m, but Kv = 100: its mu_m is the slowest."""
    r = slow_profile
    dr = np.max(np.abs(np.diff(r, axis=0)), axis=0)
    assert int(np.argmax(dr)) == 1                  # dr_m is on joint2 ...
    sel = select_pole_for_trajectory(r, W_M, SLOW_KV, T)
    rng = default_mu_range(SLOW_KV)
    assert rng == (-1500.0, -50.0)
    alone = select_pole(float(dr[2]), W_M, 100.0, T, mu_range=rng)
    assert sel.mu == alone.mu                       # ... but joint3 sets mu
    assert sel.dr_joint == 2 and sel.dr_max == dr[2]
    assert sel.eta == decay_horizon(100.0, T, 1e-4) == 93
    assert sel.predicted_peak == alone.predicted_peak <= W_M
    # the joint's own default range gives the same pole to the solver tolerance
    assert sel.mu == pytest.approx(select_pole(float(dr[2]), W_M, 100.0, T).mu, abs=1e-8)
    joint2 = select_pole(float(dr[1]), W_M, KV, T, mu_range=rng)
    assert sel.mu > joint2.mu                       # slower than joint2's mu_m (-165)
    assert sel.mu == pytest.approx(-154.46, abs=0.01)
    assert joint2.mu == pytest.approx(-165.01, abs=0.01)
    assert 'joint 2 is the most restrictive' in sel.note


def test_slow_joint_prepare_and_summary(slow_profile: np.ndarray) -> None:
    cfg = validate(CompensatorConfig(kv=SLOW_KV, kp=SLOW_KP))
    assert cfg.per_joint_gains and cfg.mu_range is None
    prep = prepare(_taught(slow_profile), cfg)
    sel = select_pole_for_trajectory(slow_profile, W_M, SLOW_KV, T)
    assert prep.mu == sel.mu and prep.dr_joint == 2 and prep.eta == 93
    assert prep.predicted_peak == sel.predicted_peak
    rows = dict(summary_rows(prep))
    assert rows['mu set by'].startswith('joint3 (the most restrictive joint')
    assert rows['gains Kv/Kp [1/s]'] == 'joint1 150/37.5, joint2 150/37.5, joint3 100/25'
    assert rows['dr_m [rad]'].split(' on ')[1].startswith('joint3')
    # exact check per joint, and the commands, per column with its own gains: over the
    # stream with its settling tail (r_end held), whose first N rows are u = F r itself
    n, h = slow_profile.shape[0], prep.settle_samples
    assert h > 0 and prep.commands.shape[0] == n + h
    for j in range(3):
        col = slow_profile[:, j:j + 1]
        held = np.vstack([col, np.repeat(col[-1:], h, axis=0)])
        assert prep.simulated_peak[j] == simulated_peak(held, prep.mu, SLOW_KV[j], SLOW_KP[j],
                                                        T)[0]
        assert np.array_equal(prep.commands[:, j:j + 1],
                              compensate(held, prep.mu, SLOW_KV[j], SLOW_KP[j], T))
        assert np.array_equal(prep.commands[:n, j:j + 1],
                              compensate(col, prep.mu, SLOW_KV[j], SLOW_KP[j], T))
    assert prep.within_limit
    exact = prepare(_taught(slow_profile), replace(cfg, selection='exact'))
    assert np.max(exact.simulated_peak) <= W_M
    assert dict(summary_rows(exact))['mu set by'].endswith('at the bound)')


def test_mu_range_defaults_per_joint() -> None:
    cfg = CompensatorConfig(kv=(150.0, 100.0, 200.0), mu_slowest=-60.0)
    assert cfg.mu_range == (-2000.0, -60.0)
    assert CompensatorConfig(kv=(150.0, 100.0), mu_fastest=-900.0).mu_range == (-900.0, -50.0)


# -- per joint equals per column ------------------------------------------------------

@pytest.mark.parametrize('disc', ['zoh', 'tustin'])
def test_compensate_and_exact_check_per_column(slow_profile: np.ndarray, disc: str) -> None:
    start = slow_profile[0] + np.array([1e-3, -2e-3, 5e-4])
    for mu in (-100.0, -400.0):
        u = compensate(slow_profile, mu, SLOW_KV, SLOW_KP, T, discretization=disc)
        peak = simulated_peak(slow_profile, mu, SLOW_KV, SLOW_KP, T, discretization=disc,
                              initial_position=start)
        for j in range(3):
            col = slow_profile[:, j:j + 1]
            assert np.array_equal(u[:, j:j + 1], compensate(col, mu, SLOW_KV[j], SLOW_KP[j], T,
                                                            discretization=disc))
            assert peak[j] == simulated_peak(col, mu, SLOW_KV[j], SLOW_KP[j], T,
                                             discretization=disc,
                                             initial_position=start[j:j + 1])[0]


@pytest.mark.parametrize('w_max', [None, W_M])
def test_simulate_per_column(slow_profile: np.ndarray, w_max: float | None) -> None:
    u = compensate(slow_profile, -1500.0, SLOW_KV, SLOW_KP, T)   # saturates at w_m
    start = u[0] + 0.01
    out = simulate(u, SLOW_KP, SLOW_KV, T, w_max, initial_position=start)
    if w_max is not None:
        assert np.max(np.abs(out[2])) == w_max
    for j in range(3):
        col = simulate(u[:, j:j + 1], SLOW_KP[j], SLOW_KV[j], T, w_max,
                       initial_position=start[j:j + 1])
        for a, b in zip(out, col, strict=True):
            assert np.array_equal(a[:, j:j + 1], b)


def test_exact_and_optimal_selection_per_joint(slow_profile: np.ndarray) -> None:
    ex = select_pole_exact(slow_profile, W_M, SLOW_KV, SLOW_KP, T)
    assert ex.mu_range == (-1500.0, -50.0)
    assert np.max(ex.simulated_peak) <= W_M
    for j in range(3):
        assert ex.simulated_peak[j] == simulated_peak(slow_profile[:, j:j + 1], ex.mu,
                                                      SLOW_KV[j], SLOW_KP[j], T)[0]
    opt = select_pole_optimal(slow_profile, W_M, SLOW_KV, SLOW_KP, T)
    u = compensate(slow_profile, opt.mu, SLOW_KV, SLOW_KP, T)
    _, _, w = simulate(u, SLOW_KP, SLOW_KV, T)
    assert np.allclose(np.max(np.abs(w), axis=0), opt.peak, rtol=1e-12, atol=0.0)
    assert np.max(opt.peak) <= W_M
    corners = plants(SLOW_KV, SLOW_KP, 0.2)
    assert corners[1].kv == (120.0, 120.0, 80.0) and corners[1].kp == (30.0, 30.0, 20.0)


def test_gain_groups_and_stop() -> None:
    groups = gain_groups(SLOW_KP, SLOW_KV, 3)
    assert [(kp, kv, c.tolist()) for kp, kv, c in groups] == [(37.5, 150.0, [0, 1]),
                                                              (25.0, 100.0, [2])]
    assert gain_groups(KP, (KV,) * 3, 3)[0][2] is None
    sent = np.outer(0.3 * np.arange(300) * T, [1.0, -0.5, 0.8])
    plan = plan_stop(sent, T, 1.5, kp=SLOW_KP, kv=SLOW_KV, w_max=W_M)
    full = np.vstack([sent, plan.positions])
    for j in range(3):
        _, _, w = simulate(full[:, j:j + 1], SLOW_KP[j], SLOW_KV[j], T)
        assert plan.peak_w[j] == np.max(np.abs(w[sent.shape[0]:, 0]))


# -- counts and validation -------------------------------------------------------------

def test_wrong_gain_count_names_parameter(profile: np.ndarray) -> None:
    cfg = validate(CompensatorConfig(kv=(150.0, 120.0)))
    with pytest.raises(ConfigError, match=r'kv has 2 values but the trajectory has 3 joints'):
        prepare(_taught(profile), cfg)
    cfg = validate(CompensatorConfig(kp=(37.5,) * 4))
    with pytest.raises(ConfigError, match=r'kp has 4 values but the trajectory has 3 joints'):
        prepare(_taught(profile), cfg)
    with pytest.raises(ValueError, match=r'kv has 2 values but the trajectory has 3 joints'):
        compensate(profile, -165.0, (150.0, 120.0), KP, T)
    with pytest.raises(ValueError, match=r'kv has 2 values'):
        select_pole_for_trajectory(profile, W_M, (150.0, 150.0), T)
    one = prepare(_taught(profile), validate(CompensatorConfig(kv=(150.0,))))
    assert one.mu == prepare(_taught(profile), CompensatorConfig()).mu


@pytest.mark.parametrize('value', [(), (150.0, 0.0), (150.0, float('nan')), ('a',),
                                   (150.0, True), -1.0])
def test_invalid_gains_rejected(value: object) -> None:
    with pytest.raises(ConfigError, match=r'kv must be a finite number > 0'):
        validate(CompensatorConfig(kv=value))  # type: ignore[arg-type]


def test_list_is_a_tuple() -> None:
    cfg = validate(CompensatorConfig(kv=[150.0, 100.0, 150.0]))  # type: ignore[arg-type]
    assert cfg.kv == (150.0, 100.0, 150.0)


def test_ros_coerce_per_joint_list() -> None:
    pytest.importorskip('rclpy')
    from ff_common.ros import _coerce

    assert _coerce(150.0, [150, 120, 150.0]) == (150.0, 120.0, 150.0)
    assert all(isinstance(v, float) for v in _coerce(150.0, [150, 120]))
    assert _coerce(150.0, 150) == 150.0 and isinstance(_coerce(150.0, 150), float)
    assert _coerce(150.0, (1.5,)) == (1.5,)
