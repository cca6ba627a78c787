"""Servo drive simulator: the stand-in for a cell's joint drives (demo and tests only).

:mod:`servo_sim.drive` is the stepwise :class:`~servo_sim.drive.Drive` on top
of the shared loop model :mod:`ff_common.servo_model`; :mod:`servo_sim.config`
its settings. No rclpy import here: the ROS node is ``servo_sim.node``.
"""
