"""dq_nmpc_ros: dual-quaternion NMPC for quadrotors, with a ROS 2 layer on a pure-Python core."""

__version__ = '0.1.0'
