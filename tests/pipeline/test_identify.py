"""``ros2 run ff_bringup identify BAG`` (issue 11, item 5): gains from a recorded run.

The committed reference run bags/reference/zoh_mu_m was recorded in lockstep
with Kv = 150, Kp = 37.5 and no noise, so the recorded y, y' and w are the
model's to rounding: every estimate is within a relative 1e-9 of the truth
(measured: 1e-15 with w and y', 1.4e-13 from positions only), and the
saturating run zoh_mu-1500 (389 samples at w_m) too (1e-15; 8e-12 from
positions only, the output error simulated with saturation), its saturated
samples excluded from the Kp fit. No ROS graph: the CLI reads the bag with rosbags.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from ff_bringup.identify import main, recorded_signals
from ff_bringup.pipeline import executable
from ff_bringup.run_data import load_run
from ff_compensator.identification import identify_gains

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / 'bags' / 'reference' / 'zoh_mu_m'
SATURATED = ROOT / 'bags' / 'reference' / 'zoh_mu-1500'
KV, KP = 150.0, 37.5
RTOL = 1e-9


def _rows(out: str) -> dict[str, list[str]]:
    """The printed table's joint rows: name -> fields."""
    return {line.split()[0]: line.split() for line in out.splitlines()
            if line.startswith('joint') and '+-' in line}


@pytest.mark.parametrize('positions_only', [False, True])
def test_cli_recovers_reference_gains(positions_only, tmp_path, capsys):
    params = tmp_path / 'gains.yaml'
    argv = [str(BAG), '--write-params', str(params)]
    if positions_only:
        argv.append('--positions-only')
    assert main([*argv, '--ros-args', '-p', 'x:=1']) == 0
    out = capsys.readouterr().out
    method = 'arx+output-error' if positions_only else 'control-input+velocity'
    assert f'method {method}' in out
    rows = _rows(out)
    assert list(rows) == ['joint1', 'joint2', 'joint3']
    for fields in rows.values():
        assert float(fields[1]) == pytest.approx(KV, rel=1e-6)   # printed with 4 decimals
        assert float(fields[4]) == pytest.approx(KP, rel=1e-6)
        assert float(fields[7]) < 1e-12                           # residual [rad]
        assert int(fields[8]) > 1700                              # samples
    text = params.read_text(encoding='utf-8')
    loaded = yaml.safe_load(text)
    gains = loaded['ff_compensator']['ros__parameters']
    assert set(gains) == {'joint_names', 'kv', 'kp'}
    assert gains['joint_names'] == ['joint1', 'joint2', 'joint3']
    assert gains['kv'] == pytest.approx([KV] * 3, rel=RTOL)
    assert gains['kp'] == pytest.approx([KP] * 3, rel=RTOL)
    from ff_compensator.config import CompensatorConfig, validate   # the node takes it as is
    cfg = validate(CompensatorConfig(joint_names=tuple(gains['joint_names']),
                                     kv=tuple(gains['kv']), kp=tuple(gains['kp'])))
    assert cfg.gains(3)[0] == pytest.approx([KV] * 3, rel=RTOL)


@pytest.mark.parametrize(('bag', 'positions_only'), [(BAG, False), (BAG, True),
                                                     (SATURATED, False), (SATURATED, True)])
def test_estimates_within_tolerance(bag, positions_only):
    run = load_run(bag)
    sig = recorded_signals(run, range(3), positions_only=positions_only)
    est = identify_gains(sig.commands, sig.positions, run.period,
                         control_input=sig.control_input, velocities=sig.velocities,
                         w_max=run.parameter('servo_sim', 'w_max'))
    assert np.max(np.abs(est.kv / KV - 1)) < RTOL
    assert np.max(np.abs(est.kp / KP - 1)) < RTOL
    assert np.all(est.kv_ci[:, 0] <= est.kv) and np.all(est.kv <= est.kv_ci[:, 1])
    if bag == SATURATED and not positions_only:
        saturated = np.count_nonzero(np.abs(sig.control_input) >= 0.7 * (1 - 1e-9), axis=0)
        assert saturated.sum() > 0
        assert np.all(est.samples <= sig.commands.shape[0] - saturated)


def test_joint_selection(capsys):
    assert main([str(BAG), '--joints', 'joint3', 'joint1']) == 0
    assert list(_rows(capsys.readouterr().out)) == ['joint3', 'joint1']


def test_unknown_joint_exits_2(capsys):
    assert main([str(BAG), '--joints', 'elbow']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and "--joints: ['elbow'] not in the bag" in err


def test_missing_bag_exits_2_with_one_line(tmp_path):
    missing = tmp_path / 'no_such_bag'
    proc = subprocess.run([executable('ff_bringup', 'identify'), str(missing)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2
    assert proc.stdout == ''
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('error: ') and str(missing) in lines[0]


def test_unwritable_params_exits_2(tmp_path, capsys):
    assert main([str(BAG), '--write-params', str(tmp_path / 'no' / 'dir' / 'p.yaml')]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('error: cannot write')


def test_help_describes_the_parameters_file():
    proc = subprocess.run([executable('ff_bringup', 'identify'), '--help'],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0
    text = ' '.join(proc.stdout.split())
    assert 'one kv and one kp per joint' in text
    assert 'ros2 run ff_bringup identify' in text
