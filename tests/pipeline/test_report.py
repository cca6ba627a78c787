"""``ros2 run ff_bringup report BAG`` (issue 5, item 2 "Report" and its tests).

* The report's numbers equal the offline core's numbers for the same run.
* The command writes both figures, report.txt and report.json next to the bag.
* A truncated or corrupt bag gets one clear line on stderr and exit code 1.
* A bag without a scenario still reports the joint-space numbers.
* With the default discretization, mu_m has the lowest RMS error of the three
  poles of the paper's Table I (pure core, no bag).
* The error-against-mu numbers (``error_vs_mu``) equal the core's compensate,
  simulate and contouring distance, its marks the core's selections, and the
  command writes its figure (issue 11, item 7).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ff_bringup.pipeline import executable
from ff_bringup.report import FIG8_NAME, FIG9_NAME, JSON_NAME, TEXT_NAME, main, report_numbers
from ff_bringup.run_data import deceleration_window, load_run
from ff_compensator.compensator import compensate, simulated_peak
from ff_compensator.evaluation import (cartesian_error, saturated_samples, time_window,
                                       tracking_error)
from ff_compensator.pole_selection import (decay_horizon, peak_control_input,
                                           select_pole_for_trajectory)
from ff_common.servo_model import simulate
from ff_common.taught import max_differential_input
from trajectory_planner.kinematics import forward
from trajectory_planner.planning import plan
from trajectory_planner.scenario import default_scenario_path, load_scenario, scenario_from_dict

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
RTOL = 1e-9


def _copy(bag, tmp_path, name='bag'):
    dst = tmp_path / name
    shutil.copytree(bag, dst)
    return dst


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    """The installed console script, as ``ros2 run ff_bringup report`` starts it."""
    return subprocess.run([executable('ff_bringup', 'report'), *args], capture_output=True,
                          text=True, timeout=120, check=False)


# ---------------------------------------------------------------------------
# the numbers

@pytest.mark.ros
@pytest.mark.slow
def test_report_numbers_equal_offline_core(demo_bag):
    """The report's numbers equal the offline core's numbers for the same run.

    Recomputed from the bag's taught data and recorded parameters with the core
    alone: compensate with the recorded mu, simulate the servo with saturation,
    the evaluation helpers and the planner's forward kinematics. The demo runs
    the servo in lockstep, so the recorded y and w are the simulation's
    (tests/pipeline/test_demo.py: within 1e-15 rad), and every number agrees to
    a relative 1e-9.
    """
    run = load_run(demo_bag)
    got = report_numbers(run)
    comp, servo = run.parameters['ff_compensator'], run.parameters['servo_sim']
    kv, kp, period, p = comp['kv'], comp['kp'], comp['period'], comp['p']
    disc, w_max = comp['discretization'], servo['w_max']
    r = run.taught
    mu = float(run.selection['mu [1/s]'])

    u = compensate(r, mu, kv, kp, period, discretization=disc)
    y, _, w = simulate(u, servo['kp'], servo['kv'], period, w_max)
    te = tracking_error(r, y)
    geometry = scenario_from_dict(yaml.safe_load(run.scenario_text)).geometry

    def fk(q):
        return forward(q, geometry)

    ce = cartesian_error(r, y, fk)
    window = deceleration_window(r, period)
    cw = cartesian_error(r, y, fk, window=time_window(*window, period))
    dr = max_differential_input(r)
    eta = decay_horizon(kv, period, p)
    mu_m = select_pole_for_trajectory(r, comp['w_max'], kv, period, p).mu

    assert got['selection'] == 'paper' and got['discretization'] == disc == 'zoh'
    assert got['mu'] == mu and got['mu_m'] == mu_m        # the demo used the paper's mu_m
    assert got['eta'] == eta == 62
    assert (got['dr_m'], got['dr_m_joint_index'], got['dr_m_sample']) == (dr.value, dr.joint,
                                                                          dr.sample)
    assert got['dr_m_joint'] == 'joint2'                   # the paper's joint 2
    assert got['window'] == list(window) and got['window_source'] == 'deceleration_window'
    assert got['w_max'] == w_max
    assert got['saturated'] == saturated_samples(w, w_max).tolist()
    expected = {
        'predicted_peak': peak_control_input(mu, dr.value, kv, period, eta),
        'simulated_peak': simulated_peak(r, mu, kv, kp, period, discretization=disc),
        'rms_error': te.rms, 'max_error': te.max,
        'peak_w': np.max(np.abs(w), axis=0),
        'cartesian_rms': ce.sync_rms, 'cartesian_max': ce.sync_max,
        'contour_rms': ce.contour_rms, 'contour_max': ce.contour_max,
        'window_contour_rms': cw.contour_rms, 'window_cartesian_rms': cw.sync_rms,
    }
    for key, value in expected.items():
        np.testing.assert_allclose(got[key], value, rtol=RTOL, atol=0, err_msg=key)
    assert got['predicted_peak'] <= comp['w_max']


# ---------------------------------------------------------------------------
# the command

@pytest.mark.ros
@pytest.mark.slow
def test_cli_writes_figures_text_and_json_next_to_the_bag(demo_bag, tmp_path):
    bag = _copy(demo_bag, tmp_path)
    res = _run_cli(str(bag))
    assert res.returncode == 0, res.stderr
    assert 'Traceback' not in res.stderr
    for name in (FIG8_NAME, FIG9_NAME):
        data = (bag / name).read_bytes()
        assert len(data) > 10_000 and data[:8] == PNG_MAGIC, name
        assert f'figure: {bag / name}' in res.stdout
    numbers = json.loads((bag / JSON_NAME).read_text())
    expected = report_numbers(load_run(bag)) | {
        'figures': [str(bag / FIG8_NAME), str(bag / FIG9_NAME)]}
    assert numbers == json.loads(json.dumps(expected))   # floats round-trip exactly
    text = (bag / TEXT_NAME).read_text()
    assert '=== ff_compensator pipeline run ===' in text and 'deceleration window' in text
    assert text.strip() == res.stdout.strip()
    # rosbag2 ignores the extra files: the bag still opens.
    assert load_run(bag).taught.shape == load_run(demo_bag).taught.shape


@pytest.mark.ros
@pytest.mark.slow
def test_out_json_window_and_no_figures(demo_bag, tmp_path, capsys):
    out, jpath = tmp_path / 'out', tmp_path / 'numbers.json'
    assert main([str(demo_bag), '--out', str(out), '--json', str(jpath),
                 '--window', '0.5', '1.0', '--no-figures']) == 0
    assert not (out / FIG8_NAME).exists() and not (demo_bag / FIG8_NAME).exists()
    numbers = json.loads(jpath.read_text())
    assert numbers['window'] == [0.5, 1.0] and numbers['window_source'] == 'given'
    run = load_run(demo_bag)
    n = run.taught.shape[0]             # the states after the taught samples answer the
    assert run.states.count > n         # settling tail: the report evaluates r's samples
    y = run.states.position[:n]
    geometry = scenario_from_dict(yaml.safe_load(run.scenario_text)).geometry
    cw = cartesian_error(run.taught, y, lambda q: forward(q, geometry),
                         window=time_window(0.5, 1.0, run.period))
    assert numbers['window_contour_rms'] == pytest.approx(cw.contour_rms, rel=RTOL)
    assert 'given window [0.500 s, 1.000 s]' in capsys.readouterr().out
    assert (out / TEXT_NAME).is_file()


@pytest.mark.ros
@pytest.mark.slow
def test_bag_without_scenario_reports_joint_space(demo_bag, tmp_path, capsys):
    """A run recorded in a real cell has no scenario: joint-space numbers, a note."""
    bag = _copy(demo_bag, tmp_path)
    meta_path = bag / 'metadata.yaml'
    meta = yaml.safe_load(meta_path.read_text())
    del meta['rosbag2_bagfile_information']['custom_data']['ff_pipeline.scenario']
    meta_path.write_text(yaml.safe_dump(meta))
    assert main([str(bag)]) == 0
    out = capsys.readouterr().out
    assert 'no scenario in this bag' in out and 'Cartesian [mm]' not in out
    numbers = json.loads((bag / JSON_NAME).read_text())
    assert numbers['contour_rms'] is None and numbers['window_contour_rms'] is None
    full = report_numbers(load_run(demo_bag))
    assert numbers['rms_error'] == full['rms_error'] and numbers['mu'] == full['mu']
    assert (bag / FIG9_NAME).read_bytes()[:8] == PNG_MAGIC


def _assert_clean_failure(res: subprocess.CompletedProcess, *, mentions: str) -> None:
    assert res.returncode == 1, (res.stdout, res.stderr)
    assert 'Traceback' not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('error: '), res.stderr
    assert mentions in lines[0]
    assert res.stdout == ''


@pytest.mark.ros
@pytest.mark.slow
def test_truncated_mcap_fails_cleanly(demo_bag, tmp_path):
    bag = _copy(demo_bag, tmp_path)
    mcap = bag / f'{demo_bag.name}.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    _assert_clean_failure(_run_cli(str(bag)), mentions=str(bag))


@pytest.mark.ros
@pytest.mark.slow
def test_garbage_metadata_fails_cleanly(demo_bag, tmp_path):
    bag = _copy(demo_bag, tmp_path)
    (bag / 'metadata.yaml').write_bytes(b'\x00\xff rosbag2: [unclosed\n  - {: :\n')
    _assert_clean_failure(_run_cli(str(bag)), mentions=str(bag))


def test_missing_bag_fails_cleanly(tmp_path):
    _assert_clean_failure(_run_cli(str(tmp_path / 'no_such_bag')),
                          mentions=str(tmp_path / 'no_such_bag'))


def test_module_imports_no_rclpy():
    code = ('import sys, ff_bringup.report; '
            'sys.exit(1 if "rclpy" in sys.modules else 0)')
    assert subprocess.run([sys.executable, '-c', code], check=False).returncode == 0


# ---------------------------------------------------------------------------
# Table I ordering, pure core

def test_mu_m_has_lowest_rms_error_of_table1_poles_with_zoh():
    """With the default discretization, mu_m has the lowest RMS error of the three poles.

    Source: the paper's Table I (seeds/000_844d7be06a052fe9.txt, section V-A),
    RMS contouring error over its interval of maximum deceleration: 3.03 mm at
    mu = -40, 0.64 mm at mu = -165 (mu_m), 1.63 mm at mu = -1500, on the real
    robot. Here: the reference scenario planned by the trajectory planner, the
    zoh compensator, the servo model with saturation at w_m = 0.7 rad/s, and
    our deceleration window. mu_m is lowest for the contouring and the
    time-synchronous Cartesian RMS, over the whole run and over the window
    (numbers in docs/bags.md). The paper's order of the other two (-40 worse
    than -1500) does not hold: our -1500 saturates hard with zoh.
    """
    scenario = load_scenario(default_scenario_path())
    taught = plan(scenario).taught
    r, period = taught.positions, taught.period
    kv, kp, w_max = 150.0, 37.5, 0.7
    mu_m = select_pole_for_trajectory(r, w_max, kv, period).mu
    assert mu_m == pytest.approx(-165.0, abs=1.0)
    window = time_window(*deceleration_window(r, period), period)

    def fk(q):
        return forward(q, scenario.geometry)

    rms: dict[str, dict[float, float]] = {k: {} for k in
                                         ('contour', 'contour_window', 'sync', 'sync_window')}
    for mu in (-40.0, mu_m, -1500.0):
        u = compensate(r, mu, kv, kp, period, discretization='zoh')
        y, _, _ = simulate(u, kp, kv, period, w_max)
        whole = cartesian_error(r, y, fk)
        win = cartesian_error(r, y, fk, window=window)
        rms['contour'][mu], rms['sync'][mu] = whole.contour_rms, whole.sync_rms
        rms['contour_window'][mu], rms['sync_window'][mu] = win.contour_rms, win.sync_rms
    for metric, values in rms.items():
        assert min(values, key=values.get) == mu_m, (metric, values)


# ---------------------------------------------------------------------------
# error and peak against mu (issue 11, item 7)

REFERENCE_MU_M = Path(__file__).resolve().parents[2] / 'bags' / 'reference' / 'zoh_mu_m'


def test_polyline_distance_equals_contouring_distance():
    """The report's KD-tree search finds the same distance to the path as the brute force
    of ff_compensator.evaluation, on runs close to the path and far off it (saturated)."""
    from ff_bringup.report import _Polyline
    from ff_compensator.evaluation import contouring_distance

    scenario = load_scenario(default_scenario_path())
    r = plan(scenario).taught.positions
    path = forward(r, scenario.geometry)
    poly = _Polyline(path)
    for mu, disc in ((-40.0, 'zoh'), (-165.0, 'tustin'), (-1500.0, 'zoh')):
        u = compensate(r, mu, 150.0, 37.5, 0.002, discretization=disc)
        y, _, _ = simulate(u, 37.5, 150.0, 0.002, 0.7)
        points = forward(y, scenario.geometry)
        np.testing.assert_allclose(poly.distance(points), contouring_distance(points, path),
                                   rtol=1e-12, atol=1e-18, err_msg=f'{mu} {disc}')


def test_error_vs_mu_equals_the_core():
    """Grid points of ``error_vs_mu`` (an unsaturated and a saturated one) against compensate,
    simulate (with saturation where the peak exceeds w_max) and cartesian_error; the marks
    against the core's selections."""
    from ff_bringup.report import error_vs_mu, recorded_config
    from ff_compensator.optimal import select_pole_optimal
    from ff_compensator.pole_selection import select_pole_exact

    run = load_run(REFERENCE_MU_M)
    cfg, _ = recorded_config(run)
    r, kv, kp, period = run.taught, 150.0, 37.5, 0.002
    mu_m = select_pole_for_trajectory(r, 0.7, kv, period).mu
    data = error_vs_mu(run, cfg, w_max=0.7, mu_run=mu_m, mu_m=mu_m, points=12)
    geometry = scenario_from_dict(yaml.safe_load(run.scenario_text)).geometry
    assert len(data['mu']) == 12 and data['saturated'][0] and not data['saturated'][-1]
    for i in (0, len(data['mu']) - 1):
        mu = data['mu'][i]
        u = compensate(r, mu, kv, kp, period, discretization='zoh')
        _, _, w = simulate(u, kp, kv, period)
        y, _, _ = simulate(u, kp, kv, period, 0.7 if data['saturated'][i] else None)
        ce = cartesian_error(r, y, lambda q: forward(q, geometry))
        assert data['peak'][i] == pytest.approx(float(np.max(np.abs(w))), rel=1e-12)
        assert data['joint_rms'][i] == pytest.approx(float(np.sqrt(np.mean((r - y) ** 2))),
                                                     rel=1e-9)
        assert data['contour_rms'][i] == pytest.approx(ce.contour_rms, rel=1e-9)
    marks = data['marks']
    assert marks['mu_m']['mu'] == marks['run']['mu'] == mu_m
    assert marks['exact']['mu'] == select_pole_exact(r, 0.7, kv, kp, period).mu
    assert marks['optimal']['mu'] == select_pole_optimal(r, 0.7, kv, kp, period).mu
    assert -230.0 < marks['optimal']['mu'] < -220.0          # issue 11: near -225 with zoh
    assert marks['optimal']['joint_rms'] < marks['mu_m']['joint_rms'] / 10


def test_cli_writes_the_error_figure(tmp_path, capsys):
    """The report writes fig_error_vs_mu.png beside Figs. 8 and 9 and names it; report.json
    carries ``error_vs_mu`` ('figures' stays Figs. 8 and 9)."""
    from ff_bringup.report import FIG_ERROR_NAME

    out = tmp_path / 'out'
    assert main([str(REFERENCE_MU_M), '--out', str(out)]) == 0
    data = (out / FIG_ERROR_NAME).read_bytes()
    assert len(data) > 10_000 and data[:8] == PNG_MAGIC
    assert f'figure: {out / FIG_ERROR_NAME}' in capsys.readouterr().out
    numbers = json.loads((out / JSON_NAME).read_text())
    assert numbers['figures'] == [str(out / FIG8_NAME), str(out / FIG9_NAME)]
    assert len(numbers['error_vs_mu']['mu']) == 100
    assert set(numbers['error_vs_mu']['marks']) == {'mu_m', 'exact', 'optimal', 'run'}
