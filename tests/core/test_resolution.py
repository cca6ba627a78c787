"""Taught-data resolution (issue 11, item 4): ``resolution`` quantizes r before the selection.

Measured on the reference scenario with 17-bit resolution (2 pi / 2^17 = 4.794e-5 rad),
Kv = 150, Kp = 37.5, T = 2 ms, w_max = 0.7 rad/s:

* dr_m rises from 1.1738e-3 to 1.1984e-3 rad (a quantization step more on one sample), so
  the paper's mu_m moves from -165.14 to -154.78 1/s;
* at mu = -1500 (tustin) the simulated peak |w| per joint rises from (0.528, 0.595, 0.525)
  to (0.696, 0.768, 0.715) rad/s: past w_max on joint2 (the issue's observation; zoh:
  (1.92, 1.64, 1.67) -> (2.35, 2.23, 2.12));
* ``selection: optimal`` (tustin) picks -1500 on the unquantized data (whose quantized
  peak is then 0.768 > w_max) and -1182.6 with the resolution (peak 0.700 <= w_max).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from ff_common.taught import TaughtData
from ff_compensator.compensator import simulated_peak
from ff_compensator.config import CompensatorConfig, ConfigError, validate
from ff_common.servo_model import quantize
from ff_compensator.prepare import prepare, summary_rows

KV, KP, T, W_M = 150.0, 37.5, 0.002, 0.7
RES17 = 2.0 * math.pi / 2**17


@pytest.fixture(scope='module')
def taught() -> TaughtData:
    from trajectory_planner.planning import plan
    from trajectory_planner.scenario import default_scenario_path, load_scenario

    return plan(load_scenario(default_scenario_path())).taught


def _multiples(r: np.ndarray, res: float) -> bool:
    k = r / res
    return bool(np.all(np.abs(k - np.round(k)) <= 1e-6))


@pytest.mark.parametrize('res', [RES17, 1e-3])
def test_quantize_multiples_within_half_step(taught: TaughtData, res: float) -> None:
    r = taught.positions
    rq = quantize(r, res)
    assert _multiples(rq, res)
    assert np.max(np.abs(rq - r)) <= 0.5 * res * (1 + 1e-9)
    assert quantize(r, 0.0) is r


def test_prepare_uses_quantized_data(taught: TaughtData) -> None:
    cfg = CompensatorConfig(resolution=RES17)
    prep = prepare(taught, cfg)
    rq = quantize(taught.positions, RES17)
    assert _multiples(prep.reference, RES17)
    h = prep.settle_samples                          # the settling tail holds rq[-1]
    assert h > 0 and np.array_equal(prep.reference[:rq.shape[0]], rq)
    assert np.array_equal(prep.reference[rq.shape[0]:], np.repeat(rq[-1:], h, axis=0))
    assert prep.dr_max == pytest.approx(1.1984e-3, abs=1e-7)
    assert prepare(taught, CompensatorConfig()).dr_max == pytest.approx(1.1738e-3, abs=1e-7)
    assert prep.mu == pytest.approx(-154.78, abs=0.01)
    np.testing.assert_array_equal(prep.simulated_peak,
                                  simulated_peak(prep.reference, prep.mu, KV, KP, T))
    np.testing.assert_array_equal(prep.simulated_peak, simulated_peak(rq, prep.mu, KV, KP, T))
    rows = dict(summary_rows(prep))
    assert rows['resolution [rad]'].startswith('4.79369e-05')
    assert 'resolution [rad]' not in dict(summary_rows(prepare(taught, CompensatorConfig())))


def test_quantization_raises_peak_towards_w_max(taught: TaughtData) -> None:
    """The issue's observation, tustin at mu = -1500: quantization steps feed |w|."""
    r = taught.positions
    plain = simulated_peak(r, -1500.0, KV, KP, T, discretization='tustin')
    quant = simulated_peak(quantize(r, RES17), -1500.0, KV, KP, T, discretization='tustin')
    np.testing.assert_allclose(plain, [0.528, 0.595, 0.525], atol=1e-3)
    np.testing.assert_allclose(quant, [0.696, 0.768, 0.715], atol=1e-3)
    assert np.all(quant > plain)
    assert np.max(plain) < W_M < np.max(quant)


@pytest.mark.parametrize('selection', ['optimal', 'exact'])
def test_selection_with_resolution_stays_within_w_max(taught: TaughtData,
                                                       selection: str) -> None:
    cfg = CompensatorConfig(selection=selection, discretization='tustin')
    rq = quantize(taught.positions, RES17)
    blind = prepare(taught, cfg)
    assert blind.mu == -1500.0       # without the resolution: the range bound
    assert np.max(simulated_peak(rq, blind.mu, KV, KP, T, discretization='tustin')) > W_M
    prep = prepare(taught, replace(cfg, resolution=RES17))
    assert prep.mu == pytest.approx(-1182.6, abs=0.5)
    check = simulated_peak(rq, prep.mu, KV, KP, T, discretization='tustin')
    np.testing.assert_array_equal(check, prep.simulated_peak)
    assert np.max(check) <= W_M and prep.within_limit


@pytest.mark.parametrize('value', [-1e-4, float('nan'), float('inf'), True, 'a'])
def test_resolution_validated(value: object) -> None:
    with pytest.raises(ConfigError, match='resolution must be a finite number >= 0'):
        validate(CompensatorConfig(resolution=value))  # type: ignore[arg-type]
