# trajectory_planner node: every parameter with its default (docs/planner.md, docs/cell.md).
#   ros2 run trajectory_planner node --ros-args --params-file <copy of this file>
# Installed as share/trajectory_planner/config/trajectory_planner.yaml.
/**:
  ros__parameters:
    scenario: ''                  # -, scenario YAML file; '' = the installed paper_reference.yaml
    period: 0.0                   # s, override of the scenario's sample period T; 0.0 = the scenario's
    max_speed: 0.0                # m/s, override of the end-effector speed limit; 0.0 = the scenario's
    frame_id: base_link           # -, frame of reference_path
