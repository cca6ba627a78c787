"""The committed reference runs in bags/reference (issue 5, item 4).

Each Table I row has a bag that opens with rosbags and with the mcap
package's own reader and ROS 2 decoder, holds every sample, and has its
report beside it; the reports are current (equal to a fresh report of the
bag). The Table I ordering of the paper (mu_m lowest RMS contouring error of
-40, mu_m and -1500; Table I: 3.03, 0.64, 1.63 mm) holds on the zoh runs.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader

from ff_bringup.report import report_numbers
from ff_bringup.run_data import load_run

REFERENCE = Path(__file__).resolve().parents[2] / 'bags' / 'reference'
ROWS = ('uncompensated', 'zoh_mu-40', 'zoh_mu_m', 'zoh_mu_exact', 'zoh_mu-1500',
        'tustin_mu-40', 'tustin_mu_m', 'tustin_mu_exact', 'tustin_mu-1500')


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
def test_report_beside_the_bag_is_current(name):
    stored = json.loads((REFERENCE / name / 'report.json').read_text())
    fresh = json.loads(json.dumps(report_numbers(load_run(REFERENCE / name))))
    for key in ('mu', 'mu_m', 'dr_m', 'contour_rms', 'window_contour_rms', 'peak_w',
                'saturated', 'complete'):
        if stored[key] is None:                     # mu of the uncompensated run
            assert fresh[key] is None, key
        else:
            assert fresh[key] == pytest.approx(stored[key], rel=1e-12), key
    assert stored['complete'] is True


def test_table_i_ordering_on_the_zoh_runs():
    rms = {name: json.loads((REFERENCE / name / 'report.json').read_text())['contour_rms']
           for name in ('zoh_mu-40', 'zoh_mu_m', 'zoh_mu-1500')}
    assert rms['zoh_mu_m'] < rms['zoh_mu-40'] and rms['zoh_mu_m'] < rms['zoh_mu-1500'], rms
