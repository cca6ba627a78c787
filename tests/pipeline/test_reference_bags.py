"""The committed reference runs in bags/reference (issue 5, item 4).

Each Table I row has a bag that opens with rosbags and with the mcap
package's own reader and ROS 2 decoder, holds every sample, and has its
report beside it; the reports are current: the report code, run on the bag
alone (no ROS graph) as ``table1 --reference`` runs it, reproduces the stored
``report.json`` (same keys in the same order; exact where the value is read
from the bag or follows from it by exact arithmetic, within a relative 1e-12
where it goes through libm, scipy or a reduction), ``report.txt`` (exact) and
both figures (the same pixels). ``table1.json`` and ``table1.txt`` agree with
the recomputed reports. The Table I ordering of the paper (mu_m lowest RMS
contouring error of -40, mu_m and -1500; Table I: 3.03, 0.64, 1.63 mm) holds
on the zoh runs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.image import imread
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader

from ff_bringup.report import FIG8_NAME, FIG9_NAME, JSON_NAME, TEXT_NAME, write_report
from ff_bringup.table1 import ROWS as TABLE_ROWS
from ff_bringup.table1 import format_table

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / 'bags' / 'reference'
ROWS = ('uncompensated', 'zoh_mu-40', 'zoh_mu_m', 'zoh_mu_exact', 'zoh_mu-1500',
        'tustin_mu-40', 'tustin_mu_m', 'tustin_mu_exact', 'tustin_mu-1500')

#: report.json keys whose values are read from the bag (recorded parameters, the
#: selection summary's repr of mu, the recorded w) or follow from it by exact
#: arithmetic (|r[n] - r[n-1]|, max, counts, n T): equal to the last bit.
EXACT_KEYS = ('bag', 'joint_names', 'period', 'n_samples', 'complete', 'selection',
              'discretization', 'kv', 'kp', 'p', 'w_max', 'mu', 'eta', 'dr_m', 'dr_m_joint',
              'dr_m_joint_index', 'dr_m_sample', 'dr_m_time', 'max_error', 'window',
              'window_source', 'peak_w', 'saturated', 'notes', 'figures')
#: Keys computed through exp/sin/cos, scipy's matrix exponential, Newton iterations or
#: sums over the run: equal within a relative 1e-12 (a few ulp on another libm or BLAS).
CLOSE_KEYS = ('mu_m', 'predicted_peak', 'simulated_peak', 'rms_error', 'cartesian_rms',
              'cartesian_max', 'contour_rms', 'contour_max', 'window_contour_rms',
              'window_cartesian_rms')
RTOL = 1e-12


@dataclass(frozen=True)
class Recomputed:
    """A fresh report of a reference bag, with paths as if written beside it."""

    numbers: dict[str, Any]
    text: str
    out: Path


@pytest.fixture(scope='module')
def recompute(tmp_path_factory):
    """``recompute(name)``: the report of bags/reference/<name>, made once per module.

    Written as ``table1 --reference`` writes it (``ros2 run ff_bringup report
    bags/reference/<name>`` from the repository root, so the bag path in the
    text, the JSON and the figure footers is the stored one), but into a
    temporary directory; its paths are then rewritten to the bag directory.
    """
    cache: dict[str, Recomputed] = {}

    def get(name: str) -> Recomputed:
        if name not in cache:
            out = tmp_path_factory.mktemp(name)
            bag = Path('bags') / 'reference' / name
            with pytest.MonkeyPatch.context() as mp:
                mp.chdir(ROOT)
                write_report(bag, out=out)
            numbers = json.loads((out / JSON_NAME).read_text())
            numbers['figures'] = [str(bag / Path(p).name) for p in numbers['figures']]
            text = (out / TEXT_NAME).read_text().replace(str(out), str(bag))
            cache[name] = Recomputed(numbers, text, out)
        return cache[name]

    return get


@pytest.mark.parametrize('name', ROWS)
def test_opens_with_rosbags_and_mcap_ros2(name):
    bag = REFERENCE / name
    assert (bag / 'fig8_peak_vs_mu.png').stat().st_size > 10_000
    assert (bag / 'fig9_run.png').stat().st_size > 10_000
    assert (bag / f'{name}.mcap').stat().st_size < 3_000_000     # small: zstd chunks
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        total = reader.message_count
    with (bag / f'{name}.mcap').open('rb') as f:
        decoded = {}
        for _, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages():
            decoded[channel.topic] = decoded.get(channel.topic, 0) + 1
            if channel.topic == '/joint_states':
                assert len(msg.position) == 3
    assert decoded == {t: n for t, n in counts.items() if n} and sum(decoded.values()) == total
    assert counts['/taught_data'] == 1
    assert counts['/modified_taught_data'] == counts['/joint_states'] == counts['/control_input']


@pytest.mark.parametrize('name', ROWS)
def test_report_beside_the_bag_is_current(name, recompute):
    stored = json.loads((REFERENCE / name / 'report.json').read_text())
    fresh = recompute(name).numbers
    for key in ('mu', 'mu_m', 'dr_m', 'contour_rms', 'window_contour_rms', 'peak_w',
                'saturated', 'complete'):
        if stored[key] is None:                     # mu of the uncompensated run
            assert fresh[key] is None, key
        else:
            assert fresh[key] == pytest.approx(stored[key], rel=1e-12), key
    assert stored['complete'] is True

    # Every key, in the stored order, and nothing else.
    assert list(fresh) == list(stored)
    assert set(EXACT_KEYS) | set(CLOSE_KEYS) == set(stored), 'a key is not compared'
    for key in EXACT_KEYS:
        assert fresh[key] == stored[key], key
    for key in CLOSE_KEYS:
        if stored[key] is None:
            assert fresh[key] is None, key
        else:
            np.testing.assert_allclose(fresh[key], stored[key], rtol=RTOL, atol=0, err_msg=key)


@pytest.mark.parametrize('name', ROWS)
def test_report_text_is_current(name, recompute):
    assert recompute(name).text == (REFERENCE / name / TEXT_NAME).read_text()


@pytest.mark.parametrize('name', ROWS)
def test_figures_are_current(name, recompute):
    """Same pixels (PNG bytes may differ with the zlib build; the pixels may not)."""
    for fig in (FIG8_NAME, FIG9_NAME):
        fresh = imread(recompute(name).out / fig)
        stored = imread(REFERENCE / name / fig)
        assert fresh.shape == stored.shape, fig
        assert np.array_equal(fresh, stored), (
            f'{fig} of {name} differs from a fresh report: regenerate with '
            f'`ros2 run ff_bringup report bags/reference/{name}`')


def test_table1_matches_the_reports(recompute):
    """bags/reference/table1.json holds each run's report numbers (in mm), table1.txt its
    rendering by ``format_table``."""
    table = json.loads((REFERENCE / 'table1.json').read_text())
    assert list(table) == list(ROWS) == [row.name for row in TABLE_ROWS]
    for name, row in table.items():
        numbers = recompute(name).numbers
        assert row['mu'] == numbers['mu'], name
        assert row['window_s'] == numbers['window'], name
        assert row['peak_w'] == max(numbers['peak_w']), name
        assert row['saturated'] == sum(numbers['saturated']), name
        assert row['complete'] is numbers['complete'] is True, name
        for key, of in (('contour_rms_window_mm', 'window_contour_rms'),
                        ('contour_rms_mm', 'contour_rms'), ('sync_rms_mm', 'cartesian_rms')):
            assert row[key] == pytest.approx(numbers[of] * 1e3, rel=RTOL), (name, key)
    text = format_table([(row, table[row.name]) for row in TABLE_ROWS])
    assert (REFERENCE / 'table1.txt').read_text() == text + '\n'


def test_table_i_ordering_on_the_zoh_runs():
    rms = {name: json.loads((REFERENCE / name / 'report.json').read_text())['contour_rms']
           for name in ('zoh_mu-40', 'zoh_mu_m', 'zoh_mu-1500')}
    assert rms['zoh_mu_m'] < rms['zoh_mu-40'] and rms['zoh_mu_m'] < rms['zoh_mu-1500'], rms
