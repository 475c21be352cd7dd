"""The PX4 chain: reference -> controller -> px4_bridge -> MAVLink -> PX4, for real ROS 2 installs.

``ros2 launch dq_nmpc_ros px4.launch.py url:=serial:/dev/ttyACM0:921600 [namespace:=uav1]
[controller_type:=dq|baseline] [trajectory:=hover] [controller_odom:=px4/odom]`` starts the
``reference``, ``controller`` and ``px4_bridge`` executables of package dq_nmpc_ros with the
parameter files ``share/dq_nmpc_ros/config/{reference,controller,bridge}.yaml``.

- ``url``: the bridge's MAVLink URL (``serial:<device>:<baud>`` for a flight controller on a
  serial port, ``udpin:127.0.0.1:14540`` for PX4 SITL; default: bridge.yaml's).
- ``controller_odom``: the odometry the controller flies on; ``px4/odom`` (default) is PX4's
  EKF2 estimate republished by the bridge, ``odom`` the external (mocap) odometry, which the
  bridge also forwards to EKF2 as vision odometry.

The vehicle is armed and switched to OFFBOARD through the bridge's ``~/arm`` and
``~/offboard`` services, never by this file. Needs ``launch`` and ``launch_ros`` (not in the
pip-only venv; ``test/test_launch.py`` checks this file structurally).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'dq_nmpc_ros'
# ROS parameter names the launch arguments set (ControllerConfig / ReferenceConfig /
# BridgeNodeConfig fields).
CONTROLLER_TYPE_PARAM = 'nmpc.controller_type'
TRAJECTORY_PARAM = 'trajectory'
URL_PARAM = 'url'
DEFAULT_URL = 'udpin:127.0.0.1:14540'


def generate_launch_description():
    """Launch description: arguments, then the reference, controller and px4_bridge nodes."""
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    namespace = LaunchConfiguration('namespace')

    def node(executable, params_file, overrides=None, remappings=None):
        parameters = [os.path.join(config, params_file)]
        if overrides:
            parameters.append(overrides)
        return Node(package=PACKAGE, executable=executable, name=executable,
                    namespace=namespace, parameters=parameters, remappings=remappings or [],
                    output='screen', emulate_tty=True)

    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='ROS namespace of the vehicle (e.g. uav1)'),
        DeclareLaunchArgument('url', default_value=DEFAULT_URL,
                              description='MAVLink URL: serial:/dev/ttyACM0:921600 or '
                                          'udpin:127.0.0.1:14540 (SITL)'),
        DeclareLaunchArgument('controller_type', default_value='dq',
                              choices=['dq', 'baseline'],
                              description='dq: DQ-NMPC; baseline: quaternion NMPC (Sun et al.)'),
        DeclareLaunchArgument('trajectory', default_value='hover',
                              description='reference trajectory name (see reference.yaml)'),
        DeclareLaunchArgument('controller_odom', default_value='px4/odom',
                              description='odometry topic the controller flies on'),
        node('reference', 'reference.yaml',
             {TRAJECTORY_PARAM: LaunchConfiguration('trajectory')}),
        node('controller', 'controller.yaml',
             {CONTROLLER_TYPE_PARAM: LaunchConfiguration('controller_type')},
             [('odom', LaunchConfiguration('controller_odom'))]),
        node('px4_bridge', 'bridge.yaml', {URL_PARAM: LaunchConfiguration('url')}),
    ])
