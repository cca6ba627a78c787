"""The model watchdog (ff_compensator.model_watch): the robot against the response the
closed loop predicts from the commands sent.

The plants here are written independently of the module (tests/core/reference_models.py:
the per-sample servo loop of the paper's model, with scipy's expm), and the stream is the
reference scenario compensated at the paper's mu_m:

* a plant whose gains are 20 % off the model's (Kv +20 %, Kp -20 %), with a 17-bit
  encoder and any feedback lag up to the window, never trips it;
* a robot that never moves (a drive that refuses every command) trips it before its
  prediction has moved 2 tolerances away, and before the path tolerance (0.5 rad) would;
* commands sent in the wrong joint order trip it within 100 ms and 50 mrad of motion.
"""

from __future__ import annotations

import numpy as np
import pytest

from core.reference_models import simulate_plain
from ff_compensator.compensator import compensate
from ff_compensator.model_watch import (MODEL_TOLERANCE_FLOOR, ModelWatch, default_tolerance,
                                        window_samples)
from ff_compensator.pole_selection import select_pole_for_trajectory

KV, KP, T, W_M = 150.0, 37.5, 0.002, 0.7
NAMES = ('joint1', 'joint2', 'joint3')
#: The window of the default feedback_timeout (0.1 s).
WINDOW = window_samples(0.1, T)
BITS17 = 2 * np.pi / 2**17


@pytest.fixture(scope='module')
def stream():
    from trajectory_planner.planning import plan
    from trajectory_planner.scenario import default_scenario_path, load_scenario

    r = plan(load_scenario(default_scenario_path())).taught.positions
    r = np.vstack([r, np.repeat(r[-1:], 200, axis=0)])          # and a rest at r_end
    mu = select_pole_for_trajectory(r, W_M, KV, T).mu
    return r, compensate(r, mu, KV, KP, T)


def _watch(r, u, **kwargs):
    return ModelWatch(u, r, NAMES, kp=KP, kv=KV, period=T, w_max=W_M, window=WINDOW, **kwargs)


def _first_trip(watch, y_of):
    """First sample n whose reading y_of(n) trips the watch, or None."""
    for n in range(watch.predicted.shape[0]):
        if watch.check(n, y_of(n)) is not None:
            return n
    return None


def test_the_window_covers_the_feedback_timeout():
    assert window_samples(0.1, 0.002) == 51 and window_samples(0.0, 0.002) == 1
    with pytest.raises(ValueError, match='latency must be a finite number >= 0 s'):
        window_samples(-1.0, T)


def test_default_tolerance_is_the_floor_plus_half_the_error_plus_two_resolutions():
    r = np.array([[0.0, 0.0], [1.0, 2.0]])
    y = np.array([[0.0, 0.0], [0.9, 2.0]])
    np.testing.assert_allclose(default_tolerance(r, y, resolution=1e-3),
                               [MODEL_TOLERANCE_FLOOR + 0.05 + 2e-3,
                                MODEL_TOLERANCE_FLOOR + 2e-3], rtol=1e-15)


@pytest.mark.parametrize('lag', [0, 1, 10, WINDOW - 1])
def test_a_plant_20_percent_off_with_a_17_bit_encoder_never_trips_it(stream, lag):
    r, u = stream
    y, _, _, _ = simulate_plain(u, KP * 0.8, KV * 1.2, T, W_M)
    y = np.round(y / BITS17) * BITS17                  # what a 17-bit encoder reports
    watch = _watch(r, u, resolution=BITS17)
    assert _first_trip(watch, lambda n: y[max(0, n - lag)]) is None


def test_the_model_itself_is_the_prediction(stream):
    """The prediction is the paper's loop (an independent per-sample simulation)."""
    r, u = stream
    y, _, _, _ = simulate_plain(u, KP, KV, T, W_M)
    np.testing.assert_allclose(_watch(r, u).predicted, y, rtol=0, atol=1e-12)


def test_a_robot_that_never_moves_trips_it_early(stream):
    r, u = stream
    watch = _watch(r, u)
    held = u[0]
    n = _first_trip(watch, lambda n: held)
    assert n is not None
    moved = np.max(np.abs(watch.predicted[n] - held))
    # Caught once the prediction over the whole window is beyond the tolerance: about
    # the tolerance plus the window's motion, far inside the path tolerance.
    assert moved < 2 * np.max(watch.tolerance) + 0.05, (n, moved)
    found = watch.check(n, held)
    assert found is not None and found.joint in NAMES and found.residual > found.tolerance
    assert 'does not follow its commands' in str(found)


def test_commands_in_the_wrong_joint_order_trip_it_within_100_ms_and_50_mrad(stream):
    """The controller takes the columns in another order (joint1 and joint3 swapped):
    its first command is a step, and the drive moves at up to w_max towards it."""
    r, u = stream
    swapped = u[:, [2, 1, 0]]                       # what each joint is told to do
    y, _, _, _ = simulate_plain(swapped, KP, KV, T, W_M, initial=u[0])   # rests on u[0]
    watch = _watch(r, u)
    n = _first_trip(watch, lambda n: y[n])
    assert n is not None
    moved = np.max(np.abs(y[n] - y[0]))
    assert n * T <= 0.1 and moved <= 0.05, (n, moved)


def test_an_explicit_tolerance_is_used_per_joint(stream):
    r, u = stream
    watch = _watch(r, u, tolerance=[0.1, 0.2, 0.3])
    np.testing.assert_array_equal(watch.tolerance, [0.1, 0.2, 0.3])
    assert watch.check(0, u[0] + [0.05, 0.15, 0.25]) is None
    found = watch.check(0, u[0] + [0.05, 0.25, 0.25])
    assert found is not None and found.joint == 'joint2'


def test_a_start_offset_within_start_tolerance_is_allowed_for(stream):
    """The robot may stand up to start_tolerance (0.01 rad) from where the prediction began
    (prepared at one position, launched at another): allow_offset widens the tolerance by
    that offset, which only decays through the loop."""
    r, u = stream
    offset = np.array([0.015, -0.015, 0.015])
    y, _, _, _ = simulate_plain(u, KP, KV, T, W_M, initial=u[0] + offset)
    watch = _watch(r, u)
    assert watch.check(0, y[0]) is not None                   # the offset alone trips it
    watch.allow_offset(offset)
    assert _first_trip(watch, lambda n: y[n]) is None


def _paused_drive(u, k0, gap):
    """What a drive answers when ``gap`` commands from k0 on do not reach it (it keeps
    the last one) and the next one does: it jumps to the newest."""
    held = u.copy()
    held[k0:k0 + gap] = u[k0 - 1]
    y, _, _, _ = simulate_plain(held, KP, KV, T, W_M)
    return y


def test_a_pause_of_the_feedback_timeout_is_allowed_for_by_the_slack(stream):
    """A pause of 100 ms (feedback_timeout) at the fastest motion: judged with the plain
    tolerance, the drive's jump after it trips the watch; with the slack of the pause over
    twice the pause (what the node grants), it does not."""
    r, u = stream
    gap = WINDOW - 1
    k0 = int(np.argmax(np.max(np.abs(np.diff(u, axis=0)), axis=1))) - gap // 2
    y = _paused_drive(u, k0, gap)
    watch = _watch(r, u)
    readings = [n for n in range(u.shape[0]) if not k0 <= n < k0 + gap]   # none in the pause
    plain = [n for n in readings if watch.check(n, y[n]) is not None]
    assert plain and min(plain) >= k0 + gap, plain[:3]
    slack = [n for n in readings
             if watch.check(n, y[n], gap if n < k0 + 3 * gap else 0) is not None]
    assert slack == []


def test_the_slack_is_what_the_prediction_moves_over_twice_the_gap(stream):
    r, u = stream
    watch = _watch(r, u)
    n, gap = 700, 10
    np.testing.assert_array_equal(watch.slack(n, 0), 0.0)
    expected = (np.max(watch.predicted[n + 1 - 2 * gap:n + 2], axis=0)
                - np.min(watch.predicted[n + 1 - 2 * gap:n + 2], axis=0))
    np.testing.assert_allclose(watch.slack(n, gap), expected, rtol=0, atol=0)


@pytest.mark.parametrize('gap', [0, 10, WINDOW - 1])
def test_the_wrong_joint_order_trips_it_even_after_pauses(stream, gap):
    """On a busy machine every reading may follow a pause: the wrong order is still caught
    within 100 ms and 50 mrad (the slack is what the prediction moves, small at a start)."""
    r, u = stream
    y, _, _, _ = simulate_plain(u[:, [2, 1, 0]], KP, KV, T, W_M, initial=u[0])
    watch = _watch(r, u)
    n = next((n for n in range(u.shape[0]) if watch.check(n, y[n], gap) is not None), None)
    assert n is not None
    assert n * T <= 0.1 and np.max(np.abs(y[n] - y[0])) <= 0.05, n


def test_a_frozen_reading_is_judged_against_its_own_time(stream):
    """Feedback that froze (a link down, a dead drive) is the feedback timeout's to name:
    a reading ``age`` samples old is compared with the prediction of its own time too, so
    it is no residual however late it is judged (a stall of the stream may postpone the
    staleness check past the window); judged as if fresh, it would be."""
    r, u = stream
    k0 = int(np.argmax(np.max(np.abs(np.diff(u, axis=0)), axis=1)))
    y, _, _, _ = simulate_plain(u, KP, KV, T, W_M)
    watch = _watch(r, u)
    late = range(k0, k0 + 2 * WINDOW)
    assert [n for n in late if watch.check(n, y[k0]) is not None]
    assert [n for n in late if watch.check(n, y[k0], age=n - k0) is not None] == []
