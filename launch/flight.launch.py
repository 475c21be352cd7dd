"""Closed-loop flight in simulation: reference -> controller -> sim, for real ROS 2 installs.

``ros2 launch dq_nmpc_ros flight.launch.py [namespace:=uav1] [controller_type:=dq|baseline]
[trajectory:=circle] [mission:=circle] [arena:=paper]`` starts the ``sim``, ``reference``,
``controller`` and ``flight_manager`` executables of package dq_nmpc_ros with the parameter
files ``share/dq_nmpc_ros/config/{sim,reference,controller,flight_manager}.yaml``. The
manager arms the sim and flies the phases through its services (``flight_manager/arm``,
``takeoff``, ``start_mission``, ``land``, ``kill``; docs/flight.md); ``mission`` and
``arena`` are its ``mission_file`` and ``arena_file`` (shipped names or paths; '' for none).
``use_flight_manager:=false`` starts the ``reference`` node instead (both publish
``reference/trajectory``), for driving the controller directly.
Needs ``launch`` and ``launch_ros`` (not installed in the pip-only venv; there, use
``python -m dq_nmpc_ros.tools.flight`` or ``scripts/run_flight.sh``).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'dq_nmpc_ros'
# ROS parameter names the launch arguments set (ControllerConfig / ReferenceConfig fields).
CONTROLLER_TYPE_PARAM = 'nmpc.controller_type'
# Without the flight manager the controller tracks the reference node from the first odometry
# (docs/flight.md, "The controller's side"); with it, it waits for the manager's phases.
WAIT_FOR_MANAGER_PARAM = 'wait_for_flight_manager'
TRAJECTORY_PARAM = 'trajectory'
#: The sim's start for a flight through the manager (SimNodeConfig fields).
FLOOR_START = {'start_armed': False, 'plant.ground.enabled': True,
               'initial_position': [0.0, 0.0, 0.0]}
MISSION_PARAM = 'mission_file'
ARENA_PARAM = 'arena_file'


def generate_launch_description():
    """Launch description: arguments, then the sim, reference, controller and manager."""
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    namespace = LaunchConfiguration('namespace')
    controller_type = LaunchConfiguration('controller_type')
    trajectory = LaunchConfiguration('trajectory')

    manager = LaunchConfiguration('use_flight_manager')

    def node(executable, params_file, overrides=None, condition=None):
        parameters = [os.path.join(config, params_file)]
        if overrides:
            parameters.append(overrides)
        return Node(package=PACKAGE, executable=executable, name=executable,
                    namespace=namespace, parameters=parameters, output='screen',
                    emulate_tty=True, condition=condition)

    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='ROS namespace of the vehicle (e.g. uav1)'),
        DeclareLaunchArgument('controller_type', default_value='dq',
                              choices=['dq', 'baseline'],
                              description='dq: DQ-NMPC; baseline: quaternion NMPC (Sun et al.)'),
        DeclareLaunchArgument('trajectory', default_value='circle',
                              description='reference trajectory name (see reference.yaml)'),
        DeclareLaunchArgument('use_flight_manager', default_value='true',
                              choices=['true', 'false'],
                              description='true: the flight manager; false: the reference node'),
        DeclareLaunchArgument('mission', default_value='',
                              description='flight manager mission (config/missions) or file'),
        DeclareLaunchArgument('arena', default_value='',
                              description='arena (config/arenas) or file; empty: none'),
        # With the manager the flight starts on the floor, disarmed, motors stopped.
        node('sim', 'sim.yaml', FLOOR_START, condition=IfCondition(manager)),
        node('sim', 'sim.yaml', condition=UnlessCondition(manager)),
        node('reference', 'reference.yaml', {TRAJECTORY_PARAM: trajectory},
             condition=UnlessCondition(manager)),
        node('controller', 'controller.yaml', {CONTROLLER_TYPE_PARAM: controller_type,
                                               WAIT_FOR_MANAGER_PARAM: manager}),
        node('flight_manager', 'flight_manager.yaml',
             {MISSION_PARAM: LaunchConfiguration('mission'),
              ARENA_PARAM: LaunchConfiguration('arena')}, condition=IfCondition(manager)),
    ])
