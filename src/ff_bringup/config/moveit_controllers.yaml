# MoveIt 2: execute planned trajectories through the feedforward compensator (docs/cell.md).
# Merge into your MoveIt config package's config/moveit_controllers.yaml (the file that
# moveit_configs_utils' trajectory_execution() loads for move_group). MoveIt's simple
# controller manager sends each trajectory as a control_msgs/FollowJointTrajectory goal to
# /<controller name>/<action_ns>: here /ff_compensator/follow_joint_trajectory, the
# compensator's action. The compensator resamples the goal's points onto its T grid
# (quintic with positions, velocities and accelerations, as MoveIt sends them), selects the
# pole, and commands the drives (command_topic: a forward_position_controller; or
# output: trajectory: a joint_trajectory_controller), relaying feedback and the result.
# Installed as share/ff_bringup/config/moveit_controllers.yaml.
moveit_controller_manager: moveit_simple_controller_manager/MoveItSimpleControllerManager

moveit_simple_controller_manager:
  controller_names:
    - ff_compensator
  ff_compensator:
    type: FollowJointTrajectory
    action_ns: follow_joint_trajectory
    default: true
    joints:               # the planning group's joints (any order: matched by name)
      - joint1
      - joint2
      - joint3
