"""Bring up the compensator in a cell (docs/cell.md): ``ros2 launch ff_bringup cell.launch.py``.

Starts ff_compensator with its parameters file, the recorder, and with
``use_sim:=true`` servo_sim as the cell's drives, taking the compensator's
output as ``command_source`` says. The processes and their parameters are
:func:`ff_bringup.pipeline.cell_specs`, the ones ``ros2 run ff_bringup demo
--cell`` runs; each node gets its installed YAML (or the one given), then
those parameters on top.

Arguments: ``use_sim`` (true), ``command_source`` (forward | trajectory |
stream; with use_sim), ``record`` (true), ``bag`` (the recorder's output;
'' = bags/run_<UTC time>), ``compensator_params`` and ``servo_params``
(YAML files; '' = the installed share/<package>/config/<package>.yaml).

With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and no Fast DDS profile set, the
nodes get share/ff_bringup/dds/fastdds_localhost.xml: loopback-only sockets.
"""

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from ff_bringup.pipeline import COMMAND_SOURCES, cell_specs, localhost_profile

ARGUMENTS = {
    'use_sim': ('true', 'start servo_sim as the drives (false: a real cell\'s controllers)'),
    'command_source': ('forward', 'with use_sim: how the drives take the compensator\'s output: '
                       + ' | '.join(COMMAND_SOURCES)),
    'record': ('true', 'record a bag (ff_bringup record)'),
    'bag': ('', 'bag directory of the recorder; empty = bags/run_<UTC time>'),
    'compensator_params': ('', 'ff_compensator parameters YAML; empty = the installed one'),
    'servo_params': ('', 'servo_sim parameters YAML; empty = the installed one'),
}


def _params_file(given: str, package: str) -> str:
    return given or f'{get_package_share_directory(package)}/config/{package}.yaml'


def _flag(value: str, name: str) -> bool:
    if value.lower() not in ('true', 'false'):
        raise ValueError(f'{name} must be true or false, got {value!r}')
    return value.lower() == 'true'


def _nodes(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    files = {'ff_compensator': _params_file(arg['compensator_params'], 'ff_compensator'),
             'servo_sim': _params_file(arg['servo_params'], 'servo_sim')}
    specs = cell_specs(arg['bag'], use_sim=_flag(arg['use_sim'], 'use_sim'),
                       command_source=arg['command_source'],
                       record=_flag(arg['record'], 'record'))
    # Loopback-only sockets under LOCALHOST unless a Fast DDS profile is set (docs/pipeline.md).
    env = localhost_profile(getattr(context, 'environment', None)) or None
    return [Node(package=spec.package, executable=spec.executable, name=spec.name,
                 parameters=[files[spec.name], dict(spec.params)] if spec.name in files
                 else [dict(spec.params)], additional_env=env, output='screen')
            for spec in specs]


def generate_launch_description():
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, (default, text) in ARGUMENTS.items()),
        OpaqueFunction(function=_nodes),
    ])
