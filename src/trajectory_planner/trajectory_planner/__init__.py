"""Trajectory planner: rounded-corner Cartesian paths to time-optimal taught data.

The pure core (no ROS) is in :mod:`.kinematics`, :mod:`.path`, :mod:`.planning`
and :mod:`.scenario`, with the node's parameters in :mod:`.config`;
:mod:`.node` wires it to ROS 2. Typical use::

    from trajectory_planner.scenario import load_scenario, default_scenario_path
    from trajectory_planner.planning import plan

    planned = plan(load_scenario(default_scenario_path()))
    planned.taught.positions   # (N, 3) rad, r[n] at t = n T (ff_common.taught.TaughtData)
    planned.cartesian          # (N, 3) m, p[n]
"""

__all__ = ['config', 'kinematics', 'path', 'planning', 'scenario']
