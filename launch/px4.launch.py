"""The PX4 chain: reference -> controller -> px4_bridge -> MAVLink -> PX4, for real ROS 2 installs.

``ros2 launch dq_nmpc_ros px4.launch.py url:=serial:/dev/ttyACM0:921600 [namespace:=uav1]
[controller_type:=dq|baseline] [trajectory:=hover] [controller_odom:=px4/odom]
[mission:=circle] [arena:=paper]`` starts the ``reference``, ``controller``, ``px4_bridge`` and
``flight_manager`` executables of package dq_nmpc_ros with the parameter files
``share/dq_nmpc_ros/config/{reference,controller,bridge,flight_manager}.yaml``.

- ``url``: the bridge's MAVLink URL (``serial:<device>:<baud>`` for a flight controller on a
  serial port, ``udpin:127.0.0.1:14540`` for PX4 SITL; default: bridge.yaml's).
- ``controller_odom``: the odometry the controller flies on; ``px4/odom`` (default) is PX4's
  EKF2 estimate republished by the bridge, ``odom`` the external (mocap) odometry, which the
  bridge also forwards to EKF2 as vision odometry.

The flight manager arms the vehicle and switches it to OFFBOARD through the bridge's
``~/offboard``, ``~/arm`` and ``~/kill`` services when asked to (its ``~/arm`` service), never
this file; it reads the same odometry as the controller (``controller_odom``).
``use_flight_manager:=false`` starts the ``reference`` node instead (both publish
``reference/trajectory``). Needs
``launch`` and ``launch_ros`` (not in the pip-only venv; ``test/test_launch.py`` checks this
file structurally).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'dq_nmpc_ros'
# ROS parameter names the launch arguments set (ControllerConfig / ReferenceConfig /
# BridgeNodeConfig fields).
CONTROLLER_TYPE_PARAM = 'nmpc.controller_type'
# With the flight manager the controller waits for its phases; without, it tracks the
# reference node from the first odometry (docs/flight.md, "The controller's side").
WAIT_FOR_MANAGER_PARAM = 'wait_for_flight_manager'
TRAJECTORY_PARAM = 'trajectory'
URL_PARAM = 'url'
MISSION_PARAM = 'mission_file'
ARENA_PARAM = 'arena_file'
ODOM_TOPIC_PARAM = 'odom_topic'
ARM_SERVICE_PARAM = 'arm_service'
KILL_SERVICE_PARAM = 'kill_service'
OFFBOARD_SERVICE_PARAM = 'offboard_service'
DEFAULT_URL = 'udpin:127.0.0.1:14540'


def generate_launch_description():
    """Launch description: arguments, then the reference, controller, bridge and manager."""
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    namespace = LaunchConfiguration('namespace')

    manager = LaunchConfiguration('use_flight_manager')

    def node(executable, params_file, overrides=None, remappings=None, condition=None):
        parameters = [os.path.join(config, params_file)]
        if overrides:
            parameters.append(overrides)
        return Node(package=PACKAGE, executable=executable, name=executable,
                    namespace=namespace, parameters=parameters, remappings=remappings or [],
                    output='screen', emulate_tty=True, condition=condition)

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
        DeclareLaunchArgument('use_flight_manager', default_value='true',
                              choices=['true', 'false'],
                              description='true: the flight manager; false: the reference node'),
        DeclareLaunchArgument('mission', default_value='',
                              description='flight manager mission (config/missions) or file'),
        DeclareLaunchArgument('arena', default_value='',
                              description='arena (config/arenas) or file; empty: none'),
        node('reference', 'reference.yaml',
             {TRAJECTORY_PARAM: LaunchConfiguration('trajectory')},
             condition=UnlessCondition(manager)),
        node('controller', 'controller.yaml',
             {CONTROLLER_TYPE_PARAM: LaunchConfiguration('controller_type'),
              WAIT_FOR_MANAGER_PARAM: manager},
             [('odom', LaunchConfiguration('controller_odom'))]),
        node('px4_bridge', 'bridge.yaml', {URL_PARAM: LaunchConfiguration('url')}),
        node('flight_manager', 'flight_manager.yaml',
             {MISSION_PARAM: LaunchConfiguration('mission'),
              ARENA_PARAM: LaunchConfiguration('arena'),
              ODOM_TOPIC_PARAM: LaunchConfiguration('controller_odom'),
              ARM_SERVICE_PARAM: 'px4_bridge/arm', KILL_SERVICE_PARAM: 'px4_bridge/kill',
              OFFBOARD_SERVICE_PARAM: 'px4_bridge/offboard'}, condition=IfCondition(manager)),
    ])
