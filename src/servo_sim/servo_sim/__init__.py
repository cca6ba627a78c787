"""Servo drive simulator: the pure numerical model lives in :mod:`servo_sim.drive`.

:mod:`servo_sim.validation` holds the argument checks shared with ``ff_compensator``.
No rclpy import here: the ROS node is ``servo_sim.node``.
"""
