"""Parameters of the flight's nodes: the shipped files, the user's file, the overrides.

Every node gets ``--ros-args --params-file config/<node>.yaml [--params-file FILE] -p ...``: the
shipped file, then ``--params`` (one ROS parameter file that may hold ``controller:``, ``sim:``,
``reference:`` and ``px4_bridge:`` blocks), then the options' overrides.
"""

import dataclasses

import numpy as np

from dq_nmpc_ros.common.config_io import flatten, read_yaml, ros_parameters_block, unflatten
from dq_nmpc_ros.common.paths import config_file

PARAMS_FILES = {'sim': 'sim.yaml', 'reference': 'reference.yaml',
                'controller': 'controller.yaml', 'px4_bridge': 'bridge.yaml',
                'flight_manager': 'flight_manager.yaml'}

# Parameter names of the nodes (dq_nmpc_ros/ros/node_config.py, trajectories/config.py).
P_CONTROLLER_TYPE = 'nmpc.controller_type'
P_TRIGGER = 'trigger'
P_TIMER_RATE = 'timer_rate_hz'
P_VEHICLE = 'vehicle'
P_TRAJECTORY = 'trajectory'
P_V_MAX = 'v_max_m_s'
P_START_DELAY = 'start_delay_s'
P_INITIAL_POSITION = 'initial_position'
P_INITIAL_YAW = 'initial_yaw_rad'
P_SEED = 'plant.seed'
P_BRIDGE_URL = 'url'
P_START_ARMED = 'start_armed'
P_GROUND_ENABLED = 'plant.ground.enabled'
P_GROUND_HEIGHT = 'plant.ground.height_m'
P_WAIT_FOR_FLIGHT_MANAGER = 'wait_for_flight_manager'
P_ARENA_FILE = 'arena_file'
P_MISSION_FILE = 'mission_file'


def user_block(path, node):
    """The ``node`` block of the user's parameter file as a flat dict ({} if none)."""
    if path is None:
        return {}
    try:
        return flatten(ros_parameters_block(read_yaml(path), node, path))
    except ValueError:
        return {}


def node_parameters(node, user_params=None, overrides=None):
    """Effective flat parameters (dotted names) of ``node``.

    The shipped file's block, updated with ``user_params``' block and then ``overrides`` (a
    flat dict). Raises ValueError for a shipped file without the block.
    """
    path = config_file(PARAMS_FILES[node])
    flat = flatten(ros_parameters_block(read_yaml(path), node, path))
    flat.update(user_block(user_params, node))
    flat.update(overrides or {})
    return flat


def reference_start(flat):
    """Start ``(position (3,) m world ENU, yaw rad)`` of a reference.

    ``flat``: the reference node's flat parameters (a :class:`ReferenceConfig`); raises
    ValueError for bad parameters.
    """
    from dq_nmpc_ros.trajectories.config import ReferenceConfig, make_trajectory

    fields = {f.name for f in dataclasses.fields(ReferenceConfig)}
    own = {k: v for k, v in flat.items() if k.split('.')[0] in fields}  # not vehicle, frames
    config = ReferenceConfig.from_dict(unflatten(own))
    start = make_trajectory(config).flat_output(0.0)
    return np.array(start.position), float(start.yaw)


def _param_value(value):
    """``value`` as the text of a ``-p name:=value`` override (floats keep a decimal point)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(float(value))
    if isinstance(value, (list, tuple, np.ndarray)):
        return '[' + ','.join(_param_value(v) for v in value) + ']'
    return str(value)


def ros_args(node, user_params=None, overrides=None, remaps=None):
    """The ``--ros-args`` tail of ``node``'s argv (a list of strings).

    Its shipped parameter file, ``user_params``, ``-p`` for each of ``overrides`` (flat dict)
    and ``-r`` for each of ``remaps`` ({from: to}), in that order.
    """
    argv = ['--ros-args', '--params-file', str(config_file(PARAMS_FILES[node]))]
    if user_params is not None:
        argv += ['--params-file', str(user_params)]
    for name, value in (overrides or {}).items():
        argv += ['-p', f'{name}:={_param_value(value)}']
    for old, new in (remaps or {}).items():
        argv += ['-r', f'{old}:={new}']
    return argv
