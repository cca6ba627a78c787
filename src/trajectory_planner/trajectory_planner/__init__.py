"""Trajectory planner: rounded-corner Cartesian paths to time-optimal taught data.

The pure core (no ROS) is in :mod:`.kinematics`, :mod:`.path`, :mod:`.planning`
and :mod:`.scenario`; :mod:`.node` wires it to ROS 2. Typical use::

    from trajectory_planner.scenario import load_scenario, default_scenario_path
    from trajectory_planner.planning import plan

    taught = plan(load_scenario(default_scenario_path()))
    taught.positions      # (N, 3) rad, r[n] at t = n T
"""

__all__ = ['kinematics', 'path', 'planning', 'scenario']
