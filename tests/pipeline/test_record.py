"""The recorder's parameters: one frozen dataclass, one validator, as the other nodes.

``ff_bringup.record_config`` declares the README's ``ff_bringup record``
table (names, defaults); :func:`validate` names the field and the value, at
start-up (the node raises, ``ros2 run`` exits with code 2 and one FATAL line)
and in the set-parameters callback.
"""

from __future__ import annotations

import subprocess

import pytest

from ff_bringup.bag import DEFAULT_TOPICS
from ff_bringup.record_config import (PIPELINE_NODES, RecorderConfig, RecorderConfigError,
                                      validate)


def test_defaults_are_the_readme_table():
    cfg = validate(RecorderConfig())
    assert cfg.output == '' and cfg.flush_period == 1.0 and cfg.batch_period == 0.05
    assert cfg.topics == DEFAULT_TOPICS and cfg.topic_names == list(DEFAULT_TOPICS)
    assert cfg.nodes == PIPELINE_NODES == ('trajectory_planner', 'ff_compensator', 'servo_sim')
    assert RecorderConfig(topics=('a', '/b')).topic_names == ['/a', '/b']


@pytest.mark.parametrize(('values', 'message'), [
    ({'flush_period': 0.0}, 'flush_period must be a finite number > 0 s, got 0.0'),
    ({'flush_period': float('nan')}, 'flush_period must be a finite number > 0 s, got nan'),
    ({'flush_period': 'fast'}, "flush_period must be a finite number > 0 s, got 'fast'"),
    ({'topics': ()}, 'topics must name at least one, got []'),
    ({'topics': ('/a', '')}, "topics must be a list of non-empty names, got ('/a', '')"),
    ({'topics': ('/a', '/a')}, "topics must not repeat a name, got ['/a', '/a']"),
    ({'nodes': (3,)}, 'nodes must be a list of non-empty names, got (3,)'),
    ({'output': 5}, 'output must be a string (a directory), got 5'),
    ({'batch_period': 0.0}, 'batch_period must be a number in (0, 0.5] s, got 0.0'),
    ({'batch_period': 0.6}, 'batch_period must be a number in (0, 0.5] s, got 0.6'),
    ({'batch_period': float('inf')}, 'batch_period must be a number in (0, 0.5] s, got inf'),
    ({'batch_period': True}, 'batch_period must be a number in (0, 0.5] s, got True'),
])
def test_invalid_values_name_field_and_value(values, message):
    with pytest.raises(RecorderConfigError) as info:
        validate(RecorderConfig(**values))
    assert str(info.value) == message


def test_every_problem_is_listed():
    with pytest.raises(RecorderConfigError, match=r'^topics .*; flush_period .*-1\.0$'):
        validate(RecorderConfig(topics=(), flush_period=-1.0))


@pytest.mark.ros
def test_node_declares_the_table_and_rejects_bad_values(graph, tmp_path):
    from rclpy.parameter import Parameter

    from ff_bringup.record import RecorderNode

    with pytest.raises(RecorderConfigError, match='flush_period .* got -2.0'):
        RecorderNode(context=graph.context, parameter_overrides=[
            Parameter('output', value=str(tmp_path / 'never')),
            Parameter('flush_period', value=-2.0)])
    assert not (tmp_path / 'never').exists()

    node = graph.add(RecorderNode(context=graph.context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag')),
        Parameter('topics', value=['taught_data']),
        Parameter('flush_period', value=2)]))          # an integer is what people type
    assert node.cfg == RecorderConfig(output=str(tmp_path / 'bag'), topics=('taught_data',),
                                      flush_period=2.0)
    assert node.topics == ['/taught_data']
    for name in ('output', 'topics', 'nodes', 'flush_period', 'batch_period'):
        assert node.describe_parameter(name).read_only, name
    result = node.set_parameters([Parameter('flush_period', value=0.5)])[0]
    assert not result.successful and node.cfg.flush_period == 2.0


@pytest.mark.ros
def test_invalid_parameter_exits_2_with_one_fatal_line(tmp_path):
    from ff_bringup.pipeline import executable, ros_args

    try:
        exe = executable('ff_bringup', 'record')
    except Exception as exc:  # not built or not sourced: any lookup error
        pytest.skip(f'workspace not built/sourced: {exc}')
    proc = subprocess.run([exe, *ros_args({'output': str(tmp_path / 'bag'),
                                           'flush_period': -1.0})],
                          capture_output=True, text=True, timeout=30, check=False)
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stderr
    assert 'invalid parameters: flush_period must be a finite number > 0 s, got -1.0' \
        in proc.stderr
    assert not (tmp_path / 'bag').exists()
