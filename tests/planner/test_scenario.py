"""Scenario files: the shipped reference, round trip, validation errors."""

import numpy as np
import pytest
import yaml

from trajectory_planner.kinematics import ArmGeometry
from trajectory_planner.scenario import (
    ScenarioError,
    default_scenario_path,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
)


@pytest.fixture(scope='module')
def reference():
    return load_scenario(default_scenario_path())


def test_reference_holds_the_papers_numbers(reference):
    np.testing.assert_array_equal(
        reference.waypoints,
        [[0.35, 0.00, 0.10], [0.41, 0.10, 0.15], [0.28, -0.10, 0.30], [0.35, 0.00, 0.35]],
    )
    np.testing.assert_array_equal(reference.radii, [0.0075, 0.0074])
    assert reference.period == 0.002
    assert reference.limits.joint_acceleration[1] == 1.5
    assert reference.geometry == ArmGeometry(0.20, 0.25, 0.35, 'up')
    assert reference.joint_names == ('joint1', 'joint2', 'joint3')
    assert reference.name == 'paper_reference'


def test_round_trip(reference, tmp_path):
    data = scenario_to_dict(reference)
    again = scenario_from_dict(data)
    assert scenario_to_dict(again) == data
    f = tmp_path / 'copy.yaml'
    f.write_text(yaml.safe_dump(data))
    assert scenario_to_dict(load_scenario(f)) == data


def test_replace_overrides_and_validates(reference):
    faster = reference.replace(max_speed=0.3, period=0.001)
    assert faster.limits.max_speed == 0.3 and faster.period == 0.001
    assert reference.limits.max_speed == 0.1844
    with pytest.raises(ScenarioError, match=r'limits.max_speed must be > 0, got -1'):
        reference.replace(max_speed=-1)
    with pytest.raises(ScenarioError, match=r'period must be finite, got nan'):
        reference.replace(period=float('nan'))


def edited(reference, path, value):
    data = scenario_to_dict(reference)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize(
    ('path', 'value', 'match'),
    [
        (('period',), 0.0, r'period must be > 0, got 0.0'),
        (('period',), 'fast', r"period must be a number, got 'fast'"),
        (('limits', 'max_speed'), -0.1, r'limits.max_speed must be > 0, got -0.1'),
        (('limits', 'joint_velocity'), [1.0, 0.0, 1.0],
         r'limits.joint_velocity\[1\] must be > 0, got 0.0'),
        (('limits', 'joint_acceleration'), [1.0, 1.5],
         r'limits.joint_acceleration must have 3 entries'),
        (('limits', 'joint_acceleration'), KeyError, r'missing field limits.joint_acceleration'),
        (('waypoints',), [[0.35, 0.0, 0.1]], r'waypoints must hold at least 2 points, got 1'),
        (('waypoints',), [[0.35, 0.0, 0.1], [0.4, float('nan'), 0.1]],
         r'waypoints\[1\] must be finite, got \[0.4, nan, 0.1\]'),
        (('waypoints',), [[0.35, 0.0], [0.4, 0.1]],
         r'waypoints must be a list of \[x, y, z\] in m'),
        (('corner_radii',), [0.0075], r'corner_radii must have 2 entries .*got \[0.0075\]'),
        (('corner_radii',), [0.0075, -0.001], r'corner_radii\[1\] must be > 0, got -0.001'),
        (('geometry', 'upper_arm'), 0.0, r'geometry.upper_arm must be > 0, got 0.0'),
        (('geometry', 'elbow'), 'left', r"geometry.elbow must be 'up' or 'down', got 'left'"),
        (('geometry', 'wrist'), 0.1, r'unknown field geometry.wrist'),
        (('joint_names',), ['a', 'a', 'b'], r'joint_names must be 3 distinct'),
        (('colour',), 'red', r'unknown field colour'),
    ],
)
def test_invalid_fields_are_named(reference, path, value, match):
    with pytest.raises(ScenarioError, match=match):
        scenario_from_dict(edited(reference, path, value))


def test_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match=r"cannot read scenario file '.*missing.yaml'"):
        load_scenario(tmp_path / 'missing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('period: [0.002\n')
    with pytest.raises(ScenarioError, match='is not valid YAML'):
        load_scenario(bad)
    bad.write_text('- 1\n- 2\n')
    with pytest.raises(ScenarioError, match='must hold a mapping, got list'):
        load_scenario(bad)
    bad.write_text('period: -1\n')
    with pytest.raises(ScenarioError, match=r'bad.yaml: missing field corner_radii'):
        load_scenario(bad)
