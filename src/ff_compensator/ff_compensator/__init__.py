"""Feedforward compensator with pole selection under a bounded control input.

Pure numerical core (numpy/scipy, no rclpy):

* :mod:`ff_compensator.pole_selection` -- eqs. (18)-(22) of the paper and the
  exact (simulated) selection;
* :mod:`ff_compensator.compensator` -- F(s) of eq. (2), applied offline;
* :mod:`ff_compensator.evaluation` -- tracking, saturation and Cartesian errors.

The ROS node is ``ff_compensator.node``.
"""
