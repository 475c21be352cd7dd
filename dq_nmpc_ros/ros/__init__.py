"""ROS 2 layer: message conversions, QoS, parameter glue, nodes and process plumbing.

This is the only sub-package (with the executables) that imports ``rclpy`` or message
packages. :mod:`dq_nmpc_ros.ros.processes` starts and stops ROS processes on the loopback
interface without importing ``rclpy``.
"""
