"""The planner node's configuration: defaults, every rejection names field and value."""

from __future__ import annotations

from dataclasses import replace

import pytest
import yaml

from trajectory_planner.config import PlannerConfig, PlannerConfigError, build_scenario, validate
from trajectory_planner.scenario import default_scenario_path, load_scenario, scenario_to_dict


def test_defaults_are_the_documented_ones():
    cfg = validate(PlannerConfig())
    assert (cfg.scenario, cfg.period, cfg.max_speed, cfg.frame_id) == ('', 0.0, 0.0, 'base_link')


@pytest.mark.parametrize(('field', 'value', 'reason'), [
    ('period', -0.002,
     r'period must be a finite number >= 0 \(0 = use the scenario file\), got -0\.002'),
    ('period', 'fast', r"period must be a finite number >= 0 .*got 'fast'"),
    ('period', True, r'period must be a finite number >= 0 .*got True'),
    ('max_speed', float('inf'), r'max_speed must be a finite number >= 0 .*got inf'),
    ('max_speed', float('nan'), r'max_speed must be a finite number >= 0 .*got nan'),
    ('frame_id', '', r"frame_id must be a non-empty string, got ''"),
    ('frame_id', 3, r'frame_id must be a non-empty string, got 3'),
    ('scenario', '/no/such/file.yaml', r"scenario file '/no/such/file\.yaml' does not exist"),
    ('scenario', 7, r'scenario must be a file path string, got 7'),
])
def test_invalid_field_is_named_with_its_value(field, value, reason):
    with pytest.raises(PlannerConfigError, match=reason):
        validate(replace(PlannerConfig(), **{field: value}))


def test_every_problem_is_reported_at_once():
    with pytest.raises(PlannerConfigError, match=r'period must .*; frame_id must'):
        validate(PlannerConfig(period=-1.0, frame_id=''))


def test_zero_overrides_keep_the_scenario_and_others_replace_it(tmp_path):
    shipped = load_scenario(default_scenario_path())
    assert scenario_to_dict(build_scenario(PlannerConfig())) == scenario_to_dict(shipped)
    data = scenario_to_dict(shipped)
    data['period'] = 0.004
    other = tmp_path / 'other.yaml'
    other.write_text(yaml.safe_dump(data))
    assert build_scenario(validate(PlannerConfig(scenario=str(other)))).period == 0.004
    changed = build_scenario(PlannerConfig(period=0.001, max_speed=0.1))
    assert (changed.period, changed.limits.max_speed) == (0.001, 0.1)
    assert changed.limits.joint_acceleration.tolist() == shipped.limits.joint_acceleration.tolist()
