"""Closed-loop flight in simulation: reference -> controller -> sim, for real ROS 2 installs.

``ros2 launch dq_nmpc_ros flight.launch.py [namespace:=uav1] [controller_type:=dq|baseline]
[trajectory:=circle]`` starts the ``sim``, ``reference`` and ``controller`` executables of
package dq_nmpc_ros with the parameter files ``share/dq_nmpc_ros/config/{sim,reference,
controller}.yaml``. Needs ``launch`` and ``launch_ros`` (not installed in the pip-only venv;
there, use ``python -m dq_nmpc_ros.tools.flight`` or ``scripts/run_flight.sh``).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'dq_nmpc_ros'
# ROS parameter names the launch arguments set (ControllerConfig / ReferenceConfig fields).
CONTROLLER_TYPE_PARAM = 'nmpc.controller_type'
# No flight manager here: the sim starts in the air and the controller tracks the reference
# node from the first odometry (docs/flight.md, "The controller's side").
WAIT_FOR_MANAGER_PARAM = 'wait_for_flight_manager'
TRAJECTORY_PARAM = 'trajectory'


def generate_launch_description():
    """Launch description: arguments, then the sim, reference and controller nodes."""
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    namespace = LaunchConfiguration('namespace')
    controller_type = LaunchConfiguration('controller_type')
    trajectory = LaunchConfiguration('trajectory')

    def node(executable, params_file, overrides=None):
        parameters = [os.path.join(config, params_file)]
        if overrides:
            parameters.append(overrides)
        return Node(package=PACKAGE, executable=executable, name=executable,
                    namespace=namespace, parameters=parameters, output='screen',
                    emulate_tty=True)

    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='ROS namespace of the vehicle (e.g. uav1)'),
        DeclareLaunchArgument('controller_type', default_value='dq',
                              choices=['dq', 'baseline'],
                              description='dq: DQ-NMPC; baseline: quaternion NMPC (Sun et al.)'),
        DeclareLaunchArgument('trajectory', default_value='circle',
                              description='reference trajectory name (see reference.yaml)'),
        node('sim', 'sim.yaml'),
        node('reference', 'reference.yaml', {TRAJECTORY_PARAM: trajectory}),
        node('controller', 'controller.yaml', {CONTROLLER_TYPE_PARAM: controller_type,
                                               WAIT_FOR_MANAGER_PARAM: False}),
    ])
