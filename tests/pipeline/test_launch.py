"""Bring-up for real installs (issue 10, item 6): the parameter YAMLs, cell.launch.py, the
MoveIt controllers example, and what setup.py installs.

* Each node's installed parameters YAML (src/<pkg>/config/<pkg>.yaml) names exactly
  the parameters the node declares, each with its declared default, and a node
  started with the file (``--params-file``: rcl's parser) has the same values and
  types as one started without it.
* ``cell.launch.py`` runs with stand-ins for ``launch`` and ``launch_ros`` (not
  installable here): the nodes it starts, and their parameters, are the ones
  :func:`ff_bringup.pipeline.run_cell` starts (both come from ``cell_specs``).
* The MoveIt example points MoveIt at /ff_compensator/follow_joint_trajectory.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
from glob import glob
from pathlib import Path
from typing import Any

import pytest
import yaml

from ff_bringup import pipeline
from ff_bringup.bag import ACCEPTED_TOPIC, DEFAULT_TOPICS
from ff_bringup.send_goal import DEFAULT_ACTION

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / 'src'
LAUNCH_FILE = SRC / 'ff_bringup' / 'launch' / 'cell.launch.py'
MOVEIT_FILE = SRC / 'ff_bringup' / 'config' / 'moveit_controllers.yaml'

#: package -> (module, node class); the YAML is src/<package>/config/<package>.yaml.
NODES = {'ff_compensator': ('ff_compensator.node', 'CompensatorNode'),
         'servo_sim': ('servo_sim.node', 'ServoSimNode'),
         'trajectory_planner': ('trajectory_planner.node', 'TrajectoryPlannerNode')}
#: Declared by rclpy itself, not by our nodes.
RCLPY_PARAMETERS = {'use_sim_time', 'start_type_description_service'}
#: A commented-out parameter: an empty-list default (a parameter file cannot type []).
COMMENTED = re.compile(r'^ {4}# (\w+): \[[^\]]*\] +# .*default \[\]', re.MULTILINE)
#: A parameter line: name, value, then '# <unit>, <meaning>'.
PARAM_LINE = re.compile(r'^ {4}(?:# )?(\w+): .*?  # (\S+), \S', re.MULTILINE)


def yaml_file(package: str) -> Path:
    return SRC / package / 'config' / f'{package}.yaml'


def yaml_parameters(package: str) -> tuple[dict[str, Any], set[str]]:
    """(the parameters of the YAML, the commented-out empty-list parameters)."""
    text = yaml_file(package).read_text(encoding='utf-8')
    data = yaml.safe_load(text)
    assert list(data) == ['/**'] and list(data['/**']) == ['ros__parameters']
    return data['/**']['ros__parameters'], set(COMMENTED.findall(text))


def _plain(value: Any) -> Any:
    """A parameter value as (type, value), arrays as lists, so 150 != 150.0."""
    if isinstance(value, (list, tuple)) or type(value).__name__ == 'array':
        return ('list', [_plain(v) for v in value])
    return (type(value).__name__, value)


def declared(package: str, args: list[str] | None = None) -> dict[str, Any]:
    """Name -> value of every parameter the node declares, in a fresh rclpy context."""
    import rclpy

    module, cls = NODES[package]
    node_class = getattr(importlib.import_module(module), cls)
    context = rclpy.Context()
    rclpy.init(args=args, context=context,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    try:
        node = node_class(context=context)
        try:
            params = node.get_parameters_by_prefix('')
            return {name: p.value for name, p in params.items() if name not in RCLPY_PARAMETERS}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.ros
@pytest.mark.parametrize('package', sorted(NODES))
def test_yaml_names_every_declared_parameter(package):
    """The YAML's parameters (and the commented empty lists) are exactly the declared ones."""
    params, commented = yaml_parameters(package)
    names = set(declared(package))
    assert not set(params) & commented
    listed = set(params) | commented
    assert not listed - names, f'{package}.yaml names parameters the node does not declare'
    assert not names - listed, f'{package}.yaml lacks declared parameters'


@pytest.mark.ros
@pytest.mark.parametrize('package', sorted(NODES))
def test_yaml_values_are_the_declared_defaults(package):
    params, commented = yaml_parameters(package)
    defaults = declared(package)
    differ = {name: (value, defaults[name]) for name, value in params.items()
              if name in defaults and _plain(value) != _plain(defaults[name])}
    assert not differ, f'{package}.yaml: (yaml, default) differ'
    assert all(list(defaults[name]) == [] for name in commented & set(defaults))


@pytest.mark.ros
@pytest.mark.parametrize('package', sorted(NODES))
def test_node_started_with_the_yaml_has_its_defaults(package):
    """rcl parses the file, and every value keeps its type (a float stays a float)."""
    loaded = declared(package, ['node', '--ros-args', '--params-file', str(yaml_file(package))])
    defaults = declared(package)
    assert {k: _plain(v) for k, v in loaded.items()} == {k: _plain(v) for k, v in defaults.items()}


@pytest.mark.parametrize('package', sorted(NODES))
def test_every_yaml_parameter_has_a_unit_comment(package):
    text = yaml_file(package).read_text(encoding='utf-8')
    params, commented = yaml_parameters(package)
    units = dict(PARAM_LINE.findall(text))
    assert set(units) == set(params) | commented, 'a parameter line without "# <unit>, ..."'
    assert all(re.fullmatch(r'-|[A-Za-z0-9/^]+', u) for u in units.values()), units


# --- setup.py installs the files ------------------------------------------------------

def _data_files(package: str) -> dict[str, set[str]]:
    """setup.py's data_files of ``package`` (evaluated in its directory): dir -> names."""
    import setuptools

    captured: dict[str, Any] = {}
    code = (SRC / package / 'setup.py').read_text(encoding='utf-8')
    old_setup, old_cwd = setuptools.setup, Path.cwd()
    try:
        setuptools.setup = lambda **kw: captured.update(kw)
        os.chdir(SRC / package)
        exec(compile(code, str(SRC / package / 'setup.py'), 'exec'), {'__name__': 'setup'})
    finally:
        setuptools.setup = old_setup
        os.chdir(old_cwd)
    out: dict[str, set[str]] = {}
    for target, files in captured['data_files']:
        out.setdefault(target, set()).update(files)
    return out


@pytest.mark.parametrize(('package', 'target', 'file'), [
    ('ff_compensator', 'share/ff_compensator/config', 'config/ff_compensator.yaml'),
    ('servo_sim', 'share/servo_sim/config', 'config/servo_sim.yaml'),
    ('trajectory_planner', 'share/trajectory_planner/config', 'config/trajectory_planner.yaml'),
    ('ff_bringup', 'share/ff_bringup/launch', 'launch/cell.launch.py'),
    ('ff_bringup', 'share/ff_bringup/config', 'config/moveit_controllers.yaml'),
])
def test_setup_py_installs(package, target, file):
    assert (SRC / package / file).is_file()
    assert file in _data_files(package).get(target, set())


def test_send_goal_is_a_console_script():
    code = (SRC / 'ff_bringup' / 'setup.py').read_text(encoding='utf-8')
    assert "'send_goal = ff_bringup.send_goal:main'" in code


@pytest.mark.parametrize(('package', 'file'), [
    ('ff_compensator', 'config/ff_compensator.yaml'), ('servo_sim', 'config/servo_sim.yaml'),
    ('trajectory_planner', 'config/trajectory_planner.yaml'),
    ('ff_bringup', 'launch/cell.launch.py'), ('ff_bringup', 'config/moveit_controllers.yaml')])
def test_installed_share_has_the_file(package, file):
    """In the built workspace (after ``make build``): the installed copy is the source."""
    from ament_index_python.packages import get_package_share_directory

    installed = Path(get_package_share_directory(package)) / file
    assert installed.is_file(), f'{installed} missing: rebuild the workspace (make build)'
    assert installed.read_bytes() == (SRC / package / file).read_bytes()


# --- cell.launch.py with stand-ins for launch and launch_ros --------------------------


def _share(package: str, name: str) -> str:
    from ament_index_python.packages import get_package_share_directory

    return f'{get_package_share_directory(package)}/config/{name}'


@pytest.fixture(scope='module')
def runner_specs():
    """The NodeSpecs ``run_cell`` starts (its process runner replaced by a recorder)."""
    captured: list[Any] = []

    def fake_run(bag, specs, follow, **kwargs):
        captured.extend(specs)
        assert kwargs['trigger'] == 'send_goal'
        return pipeline.PipelineResult(bag=bag, log_dir=Path('.'))

    original = pipeline._run
    pipeline._run = fake_run
    try:
        pipeline.run_cell('/tmp/ff_cell_bag_that_is_never_created')
    finally:
        pipeline._run = original
    return captured


def test_launch_starts_what_the_cell_run_starts(launch_cell, runner_specs):
    nodes = launch_cell(bag='/tmp/ff_cell_bag_that_is_never_created')
    processes = [s for s in runner_specs if s.name != 'send_goal']
    assert [s.name for s in runner_specs] == ['servo_sim', 'recorder', 'ff_compensator',
                                              'send_goal']
    assert [(n['package'], n['executable'], n['name']) for n in nodes] == [
        (s.package, s.executable, s.name) for s in processes]
    files = {'servo_sim': [_share('servo_sim', 'servo_sim.yaml')],
             'ff_compensator': [_share('ff_compensator', 'ff_compensator.yaml')]}
    for node, spec in zip(nodes, processes, strict=True):
        assert node['parameters'] == [*files.get(spec.name, []), dict(spec.params)]


def test_cell_run_wiring(runner_specs):
    """The cell: forward controller commands in the drive's joint order, goal-driven."""
    from ff_bringup.goal_points import reference_taught

    specs = {s.name: s for s in runner_specs}
    taught = reference_taught()
    servo, comp, rec = (specs[n].params for n in ('servo_sim', 'ff_compensator', 'recorder'))
    assert servo['command_source'] == 'forward' and servo['mode'] == 'wall_clock'
    assert servo['joint_names'] == list(taught.joint_names)
    assert servo['initial_positions'] == taught.positions[0].tolist()
    assert comp['command_topic'] == '/forward_position_controller/commands'
    assert comp['command_joints'] == servo['joint_names']
    assert comp['start'] == 'on_taught_data'
    assert rec['output'] == '/tmp/ff_cell_bag_that_is_never_created'
    assert rec['topics'] == [*DEFAULT_TOPICS, ACCEPTED_TOPIC,
                             '/forward_position_controller/commands']
    assert ACCEPTED_TOPIC == '/ff_compensator/accepted'
    assert specs['send_goal'].args == () and specs['send_goal'].package == 'ff_bringup'


def test_launch_without_sim_starts_compensator_and_recorder(launch_cell):
    nodes = launch_cell(use_sim='false', compensator_params='/cell/ff_compensator.yaml',
                        bag='/tmp/b')
    assert [n['name'] for n in nodes] == ['recorder', 'ff_compensator']
    assert nodes[1]['parameters'] == ['/cell/ff_compensator.yaml', {'start': 'on_taught_data'}]
    assert launch_cell(use_sim='false', record='false')[0]['name'] == 'ff_compensator'


def test_launch_command_source_trajectory(launch_cell):
    servo, _, comp = launch_cell(command_source='trajectory', servo_params='/s.yaml')
    assert servo['parameters'][0] == '/s.yaml'
    assert servo['parameters'][1]['command_source'] == 'trajectory'
    assert comp['parameters'][1]['output'] == 'trajectory'
    assert comp['parameters'][1]['controller_action'] == \
        '/joint_trajectory_controller/follow_joint_trajectory'
    assert 'command_topic' not in comp['parameters'][1]
    assert 'output' not in launch_cell(bag='')[1]['parameters'][0]   # recorder's default path


def test_launch_rejects_bad_arguments(launch_cell):
    with pytest.raises(ValueError, match='command_source'):
        launch_cell(command_source='teleport')
    with pytest.raises(ValueError, match='use_sim'):
        launch_cell(use_sim='yes')


def test_launch_file_imports_only_launch_ament_and_ff_bringup():
    """It must run unchanged on a full Jazzy install: only launch, launch_ros, the ament
    index and ff_bringup."""
    import ast

    tree = ast.parse(LAUNCH_FILE.read_text(encoding='utf-8'))
    tops = {(n.module or '').split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    tops |= {a.name.split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
             for a in n.names}
    assert tops == {'launch', 'launch_ros', 'ament_index_python', 'ff_bringup'}


# --- the MoveIt example ----------------------------------------------------------------

def test_moveit_controllers_point_at_the_compensator_action():
    config = yaml.safe_load(MOVEIT_FILE.read_text(encoding='utf-8'))
    assert config['moveit_controller_manager'] == \
        'moveit_simple_controller_manager/MoveItSimpleControllerManager'
    manager = config['moveit_simple_controller_manager']
    assert manager['controller_names'] == ['ff_compensator']
    controller = manager['ff_compensator']
    assert controller['type'] == 'FollowJointTrajectory' and controller['default'] is True
    # MoveIt's simple controller manager: the action is /<controller name>/<action_ns>.
    action = f'/{manager["controller_names"][0]}/{controller["action_ns"]}'
    assert action == '/ff_compensator/follow_joint_trajectory' == DEFAULT_ACTION
    from ff_bringup.goal_points import reference_taught
    assert controller['joints'] == list(reference_taught().joint_names)


def test_config_dirs_hold_only_yaml():
    for package in ('ff_compensator', 'servo_sim', 'trajectory_planner', 'ff_bringup'):
        assert all(p.endswith('.yaml') for p in glob(str(SRC / package / 'config' / '*')))
