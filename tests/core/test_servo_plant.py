"""The simulator's plant where it differs from the model (servo_sim.drive.Plant, issue 11).

Defaults are the ideal model, bit for bit; wrong plant gains equal simulate()
with those gains; viscous friction is the exact ZOH step of a linear system
(scipy.signal.cont2discrete); Coulomb friction is checked against
scipy.integrate.solve_ivp with the velocity's zero crossings as events;
quantized feedback closes the loop with multiples of the resolution.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, signal

from ff_common.servo_model import simulate
from ff_compensator.compensator import compensate
from ff_compensator.synthetic import triangular_profile
from servo_sim.config import ServoConfig, ServoConfigError, plant, validate
from ff_common.servo_model import quantize
from servo_sim.drive import REST_VELOCITY, Drive, Plant

KV, KP, T, W_M = 150.0, 37.5, 0.002, 0.7
RES17 = 2.0 * math.pi / 2**17


def commands(n: int = 800, j: int = 3, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0.0, 2e-3, size=(n, j)), axis=0) + rng.normal(size=j)


def run(drive: Drive, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = [drive.step(cmd) for cmd in u]
    return (np.array([r.position for r in rows]), np.array([r.velocity for r in rows]),
            np.array([r.control_input for r in rows]))


def assert_rows_equal(a, b):
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


# -- the ideal model and wrong gains -----------------------------------------------------

@pytest.mark.parametrize('plant_options', [
    None, Plant(), Plant(kp=KP, kv=KV), Plant(kp=[KP] * 3, kv=[KV] * 3, coulomb_friction=[0.0],
                                             viscous_friction=0.0, feedback_resolution=0.0)])
def test_default_plant_is_the_model_bit_for_bit(plant_options):
    u = compensate(triangular_profile(), -1500.0, KV, KP, T)          # saturates hard
    drive = Drive(KP, KV, T, W_M, u[0], plant=plant_options)
    assert_rows_equal(run(drive, u), simulate(u, KP, KV, T, W_M))
    assert drive.saturated_counts.sum() > 0


def test_wrong_plant_gains_equal_simulate_with_the_plant_gains():
    """Nominal kp/kv stay 37.5/150; the plant really has Kp', Kv' (one for all, per joint)."""
    u = compensate(triangular_profile(), -1500.0, KV, KP, T)
    drive = Drive(KP, KV, T, W_M, u[0], plant=Plant(kp=45.0, kv=120.0))
    assert_rows_equal(run(drive, u), simulate(u, 45.0, 120.0, T, W_M))
    assert (drive.kp, drive.kv) == (KP, KV)
    u = commands()
    kps, kvs = [30.0, KP, 50.0], [200.0, 120.0, KV]
    drive = Drive(KP, KV, T, W_M, u[0], plant=Plant(kp=kps, kv=kvs))
    got = run(drive, u)
    for j in range(3):
        ref = simulate(u[:, j:j + 1], kps[j], kvs[j], T, W_M)
        for x, y in zip(got, ref, strict=True):
            np.testing.assert_array_equal(x[:, j], y[:, 0])
    np.testing.assert_array_equal(drive.plant_gains[0], kps)


def test_unsaturated_drive_with_plant_gains_equals_the_filter_path():
    u = commands()
    drive = Drive(KP, KV, T, None, u[0], plant=Plant(kv=100.0))
    for x, y in zip(run(drive, u), simulate(u, KP, 100.0, T), strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)


# -- viscous friction: linear, exact ------------------------------------------------------

def viscous_reference(u, kp, kv, b, period, w_max):
    """y'' = Kv (w - y') - b y' under held w, by scipy.signal.cont2discrete ('zoh')."""
    a = np.array([[0.0, 1.0], [0.0, -(kv + b)]])
    ad, bd, *_ = signal.cont2discrete((a, np.array([[0.0], [kv]]), np.eye(2),
                                       np.zeros((2, 1))), period, method='zoh')
    y, v, w = np.empty_like(u), np.empty_like(u), np.empty_like(u)
    for j in range(u.shape[1]):
        x = np.array([u[0, j], 0.0])
        for n in range(u.shape[0]):
            y[n, j], v[n, j] = x
            w[n, j] = np.clip(kp * (u[n, j] - x[0]), -w_max, w_max)
            x = ad @ x + bd[:, 0] * w[n, j]
    return y, v, w


@pytest.mark.parametrize('b', [5.0, 60.0])
def test_viscous_friction_is_the_exact_step_of_the_linear_system(b):
    u = compensate(triangular_profile(), -165.0, KV, KP, T)
    drive = Drive(KP, KV, T, W_M, u[0], plant=Plant(viscous_friction=b))
    got = run(drive, u)
    ref = viscous_reference(u, KP, KV, b, T, W_M)
    for x, y in zip(got, ref, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    # It matters: the steady velocity under w is Kv w / (Kv + b), so the joints lag more.
    ideal = simulate(u, KP, KV, T, W_M)
    assert np.max(np.abs(got[0] - ideal[0])) > 1e-6


# -- Coulomb friction ---------------------------------------------------------------------

def coulomb_reference(u, kp, kv, fc, b, period, w_max):
    """One joint, sample by sample: w held, y'' = Kv (w - y') - Fc sign(y') - b y' by
    solve_ivp; at y' = 0 (an event) the joint sticks while Kv |w| <= Fc."""
    y, v = u[0], 0.0
    ys, vs, ws = [], [], []
    for cmd in u:
        ys.append(y)
        vs.append(v)
        w = float(np.clip(kp * (cmd - y), -w_max, w_max))
        ws.append(w)
        t = 0.0
        while t < period:
            if v == 0.0 and kv * abs(w) <= fc:
                break                                          # sticks for the rest
            s = math.copysign(1.0, v if v != 0.0 else w)

            def rhs(_t, x, s=s, w=w):
                return [x[1], kv * (w - x[1]) - fc * s - b * x[1]]

            def stop(_t, x):
                return x[1]
            stop.terminal, stop.direction = True, -s
            sol = integrate.solve_ivp(rhs, (t, period), [y, v], method='DOP853', events=stop,
                                      rtol=1e-12, atol=1e-15)
            if sol.status == 1:
                t, y, v = float(sol.t_events[0][0]), float(sol.y_events[0][0][0]), 0.0
            else:
                t, y, v = period, float(sol.y[0, -1]), float(sol.y[1, -1])
    return np.array(ys), np.array(vs), np.array(ws)


@pytest.mark.parametrize(('fc', 'b'), [(20.0, 0.0), (60.0, 10.0)])
def test_coulomb_friction_equals_the_integrated_discontinuous_equation(fc, b):
    """Moves, stops (zero crossings inside periods), sticks, breaks away, reverses."""
    n = 600
    u = np.zeros((n, 1))
    u[20:200, 0] = 0.02                    # a step: saturates, overshoots, settles
    u[200:, 0] = 0.02 - np.linspace(0.0, 0.03, n - 200)   # a ramp back past the start
    drive = Drive(KP, KV, T, W_M, u[0], plant=Plant(coulomb_friction=fc, viscous_friction=b))
    got = run(drive, u)
    ref = coulomb_reference(u[:, 0], KP, KV, fc, b, T, W_M)
    np.testing.assert_allclose(got[0][:, 0], ref[0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(got[1][:, 0], ref[1], rtol=0, atol=1e-8)
    np.testing.assert_allclose(got[2][:, 0], ref[2], rtol=0, atol=1e-8)
    v = got[1][:, 0]
    assert np.sum(v == 0.0) > 5 and np.any(v > 0.0) and np.any(v < 0.0)   # sticks and moves


def test_a_command_below_the_friction_leaves_the_joint_at_rest():
    """Kv' |w| <= Fc at rest: stiction, the joint does not move at all (nor backwards)."""
    fc = 6.0                                   # Kv Kp 1e-3 = 5.625 < 6 < Kv Kp 2e-3
    drive = Drive(KP, KV, T, W_M, [0.0, 0.0, 0.0], plant=Plant(coulomb_friction=fc))
    for _ in range(200):
        out = drive.step([1e-3, -1e-3, 2e-3])
    state = drive.state
    np.testing.assert_array_equal(state.position[:2], 0.0)
    np.testing.assert_array_equal(state.velocity[:2], 0.0)
    np.testing.assert_array_equal(out.control_input[:2], [KP * 1e-3, -KP * 1e-3])
    assert state.position[2] > 0.0             # above the friction: it moves
    # Held by friction it ends at rest with an error up to Fc / (Kv Kp), |w| > REST_VELOCITY.
    for _ in range(2000):
        drive.step([1e-3, -1e-3, 2e-3])
    error = 2e-3 - drive.state.position[2]
    assert 0.0 < error <= fc / (KV * KP) and drive.state.velocity[2] == 0.0
    assert abs(KP * error) > REST_VELOCITY and drive.at_rest([1e-3, -1e-3, 2e-3])
    assert not drive.at_rest([1e-3, -1e-3, 3e-3])   # a command the friction cannot hold


def test_friction_opposes_the_motion_and_is_odd():
    """y'' gets -Fc sign(y') - b y': slower than the ideal joint either way, mirror-symmetric."""
    u = np.zeros((300, 2))
    u[1:, 0], u[1:, 1] = 0.01, -0.01
    friction = Plant(coulomb_friction=30.0, viscous_friction=20.0)
    y, v, _ = run(Drive(KP, KV, T, W_M, u[0], plant=friction), u)
    y0, v0, _ = simulate(u, KP, KV, T, W_M)
    np.testing.assert_array_equal(y[:, 0], -y[:, 1])
    np.testing.assert_array_equal(v[:, 0], -v[:, 1])
    assert y[1, 0] == y0[1, 0] == 0.0                     # u[0] = 0: at rest
    assert np.all(y[2:60, 0] < y0[2:60, 0]) and np.all(v[2:8, 0] < v0[2:8, 0])
    assert np.all(v[2:60, 0] > 0.0)


def test_a_joint_stopped_by_friction_does_not_move_backwards():
    """Saturated towards a far target, then commanded to stay where it is: friction
    decelerates it to rest, the velocity never changes sign."""
    drive = Drive(KP, KV, T, W_M, [0.0], plant=Plant(coulomb_friction=80.0))
    for _ in range(20):
        drive.step([1.0])
    speeds = []
    for _ in range(100):
        here = drive.state.position.copy()
        speeds.append(float(drive.step(here).velocity[0]))   # w = 0: only friction acts
    # Saturated: Kv w_m - Fc = 25 rad/s^2 drive it at (Kv w_m - Fc) / Kv = 0.167 rad/s.
    assert speeds[0] == pytest.approx((KV * W_M - 80.0) / KV, rel=3e-3)
    assert min(speeds) == 0.0 and all(s >= 0.0 for s in speeds)
    assert drive.state.velocity[0] == 0.0


# -- quantized feedback -------------------------------------------------------------------

@pytest.mark.parametrize('resolution', [RES17, 1e-3])
def test_quantized_feedback_closes_the_loop_with_multiples_of_the_resolution(resolution):
    u = commands(n=600)
    drive = Drive(KP, KV, T, W_M, u[0], plant=Plant(feedback_resolution=resolution))
    truth = []
    rows = []
    for cmd in u:
        truth.append(drive.state.position)
        rows.append(drive.step(cmd))
    y = np.array([r.position for r in rows])
    w = np.array([r.control_input for r in rows])
    counts = np.rint(y / resolution)
    np.testing.assert_array_equal(y, resolution * counts)             # multiples of r
    np.testing.assert_array_equal(w, np.clip(KP * (u - y), -W_M, W_M))  # w = Kp (u - q(y))
    truth = np.array(truth)
    assert np.max(np.abs(truth - y)) <= resolution / 2 * (1 + 1e-9)
    assert np.any(truth != y)                                            # true state kept
    np.testing.assert_array_equal(drive.measured_position, quantize(drive.state.position,
                                                                    resolution))


def test_quantize_rounds_to_the_nearest_count():
    np.testing.assert_array_equal(quantize(np.array([0.24, 0.26, -0.26, 1.0]), 0.5),
                                  [0.0, 0.5, -0.5, 1.0])
    x = np.array([0.1, -0.3])
    assert quantize(x, 0.0) is x


# -- options per joint, reconfigure, bad values -------------------------------------------

def test_one_value_equals_the_same_value_per_joint_and_joints_are_independent():
    u = commands()
    one = run(Drive(KP, KV, T, W_M, u[0], plant=Plant(coulomb_friction=3.0,
                                                      viscous_friction=7.0, kv=140.0)), u)
    each = run(Drive(KP, KV, T, W_M, u[0], plant=Plant(coulomb_friction=[3.0] * 3,
                                                       viscous_friction=[7.0] * 3,
                                                       kv=[140.0] * 3)), u)
    assert_rows_equal(one, each)
    mixed = run(Drive(KP, KV, T, W_M, u[0], plant=Plant(coulomb_friction=[0.0, 3.0, 0.0])), u)
    ideal = simulate(u, KP, KV, T, W_M)
    for x, y in zip(mixed, ideal, strict=True):
        np.testing.assert_array_equal(x[:, [0, 2]], y[:, [0, 2]])   # frictionless: exact
        assert np.any(x[:, 1] != y[:, 1])


def test_reconfigure_changes_the_plant_and_keeps_the_state():
    drive = Drive(KP, KV, T, W_M, [0.0, 0.0])
    for _ in range(50):
        drive.step([0.01, -0.01])
    before = drive.state
    drive.reconfigure(KP, KV, T, W_M, Plant(coulomb_friction=5.0, feedback_resolution=1e-4))
    np.testing.assert_array_equal(drive.state.position, before.position)
    assert drive.plant.feedback_resolution == 1e-4
    with pytest.raises(ValueError, match=r'viscous_friction must be a finite number >= 0'):
        drive.reconfigure(50.0, KV, T, W_M, Plant(viscous_friction=-1.0))
    assert drive.kp == KP and drive.plant.feedback_resolution == 1e-4     # unchanged
    drive.reconfigure(KP, KV, T, W_M)                                       # back to ideal
    assert drive.plant.coulomb_friction == 0.0


@pytest.mark.parametrize(('options', 'match'), [
    (dict(coulomb_friction=-1.0), r'coulomb_friction must be a finite number >= 0, got -1\.0'),
    (dict(viscous_friction=[0.0, -2.0, 0.0]),
     r'viscous_friction\[1\] must be a finite number >= 0, got -2\.0'),
    (dict(coulomb_friction=[1.0, 2.0]),
     r'coulomb_friction must be one value or one per joint \(3\), got 2: \[1\.0, 2\.0\]'),
    (dict(kv=0.0), r'plant_kv must be a finite number > 0, got 0\.0'),
    (dict(kp=[KP, float('nan'), KP]), r'plant_kp\[1\] must be a finite number > 0, got nan'),
    (dict(feedback_resolution=-1e-3),
     r'feedback_resolution must be a finite number >= 0, got -0\.001'),
])
def test_bad_plant_values_are_rejected_naming_field_and_value(options, match):
    with pytest.raises(ValueError, match=match):
        Drive(KP, KV, T, W_M, [0.0, 0.0, 0.0], plant=Plant(**options))


# -- the node's configuration -------------------------------------------------------------

def test_config_defaults_are_the_ideal_plant_and_values_become_floats():
    cfg = validate(ServoConfig())
    p = plant(cfg)
    assert (p.kp, p.kv, p.coulomb_friction, p.viscous_friction, p.feedback_resolution) == (
        None, None, 0.0, 0.0, 0.0)
    cfg = validate(ServoConfig(plant_kv=(120,), coulomb_friction=(1, 2, 3),
                               feedback_resolution=0))
    assert cfg.plant_kv == (120.0,) and cfg.coulomb_friction == (1.0, 2.0, 3.0)
    assert isinstance(cfg.plant_kv[0], float) and isinstance(cfg.feedback_resolution, float)
    drive = Drive(KP, KV, T, W_M, [0.0] * 3, plant=plant(cfg))
    np.testing.assert_array_equal(drive.plant_gains[1], [120.0] * 3)


@pytest.mark.parametrize(('fields', 'match'), [
    (dict(coulomb_friction=(-1.0,)),
     r'coulomb_friction must be a list of finite numbers >= 0 \[rad/s\^2\], got \(-1\.0,\)'),
    (dict(viscous_friction=(1.0, 2.0)),
     (r"viscous_friction must have no value \(0\), one value \(every joint\) or one per "
      r"joint name \(3: \['joint1', 'joint2', 'joint3'\]\), got 2: \[1\.0, 2\.0\]")),
    (dict(plant_kp=(0.0,)),
     r'plant_kp must be a list of finite numbers > 0 \[1/s\], got \(0\.0,\)'),
    (dict(plant_kv=(150.0, 150.0, 150.0, 150.0)),
     r"plant_kv must have no value \(the model's kv\)"),
    (dict(feedback_resolution=-1e-5),
     r'feedback_resolution must be a finite number >= 0, got -1e-05'),
    (dict(feedback_resolution='x'), r"feedback_resolution must be a finite number >= 0, got 'x'"),
])
def test_bad_plant_config_is_refused_naming_field_and_value(fields, match):
    with pytest.raises(ServoConfigError, match=match):
        validate(ServoConfig(**fields))
