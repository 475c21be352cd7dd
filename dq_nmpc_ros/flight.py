"""Closed-loop flight: sim, reference and controller as separate ROS 2 processes.

``python -m dq_nmpc_ros.flight --trajectory {hover,circle,lissajous} --duration S
[--controller dq|baseline] [--rate HZ] [--params FILE] [--bag DIR] [--json FILE] [--px4]
[--soak S] [--vehicle NAME] [--v-max V] [--seed N] [--skip S] [--domain-id N]
[--ready-timeout S]``

What it does (the job ``ros2 launch`` + ``ros2 bag record`` would do, without them):

1. picks a fresh random ``ROS_DOMAIN_ID`` with loopback-only discovery and the fast-discovery
   Fast DDS profile (:func:`dq_nmpc_ros.ros.processes.ros_environment`), for the children and
   for its own small monitor node;
2. starts ``python -m dq_nmpc_ros.tools.bag record`` (the bag, default
   ``out/flight-<time>/bag``) on
   ``odom``, ``sim/ground_truth``, ``reference/trajectory``, ``cmd/rates_thrust``,
   ``cmd/wrench`` and ``diagnostics`` (+ ``px4/odom``, ``px4/battery`` with ``--px4``);
3. starts the vehicle: the ``sim`` node placed at the reference's start, or with ``--px4`` the
   PX4-like MAVLink vehicle ``px4_sim`` on a free loopback UDP port and the ``px4_bridge`` node;
4. starts the ``controller`` node (``odom`` remapped to ``px4/odom`` with ``--px4``) and waits
   until its setpoints arrive; with ``--px4`` it lets the bridge stream for
   ``pre_offboard_stream_s`` + 0.5 s, then calls ``/px4_bridge/offboard`` (std_srvs/Trigger) and
   ``/px4_bridge/arm`` (std_srvs/SetBool) and requires both to succeed;
5. starts the ``reference`` node (the trajectory starts then), flies for ``--duration`` s,
   stops every process (also on Ctrl-C, SIGTERM or an error), and
6. computes the summary from the bag: position / orientation RMSE of ``sim/ground_truth`` (or
   ``px4/odom``) against the reference window interpolated at each stamp (the controller's own
   reading of ``reference/trajectory``), skipping the first ``--skip`` s (default 1 s); the
   achieved control rate (``cmd/rates_thrust`` messages per second); the controller's
   odometry-receipt -> setpoint-publish latency and solve-step time (its ``diagnostics``).

Every node gets ``--ros-args --params-file config/<node>.yaml [--params-file FILE] -p ...``:
the shipped file, then ``--params`` (one ROS parameter file that may hold ``controller:``,
``sim:``, ``reference:`` and ``px4_bridge:`` blocks), then the options' overrides.

``--soak S`` flies S seconds, cycling circle -> lissajous -> hover, a new reference node per
segment (``min(60, S/3)`` s). Between segments the old reference node is stopped and the
monitor sends the controller a ``reference/pose`` goal at the next trajectory's start (the
controller's own minimum-jerk move from its current state), then the next reference node
starts there. It samples every process's RSS at the start and the end, and reports the
controller's ticks and missed ticks, the step time overall and per time window, and the
tracking RMSE of the trajectory segments (transitions and the first ``--skip`` s of each
segment excluded).

Exit codes: 0 success; 1 a node did not come up or died, or the flight failed (the message
shows the tail of the node's log); 2 bad options or files; 130 interrupted.
"""

import argparse
import dataclasses
import json
import math
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from dq_nmpc_ros.common.config_io import flatten, read_yaml, ros_parameters_block, unflatten
from dq_nmpc_ros.common.paths import config_file
from dq_nmpc_ros.ros.processes import EXECUTABLE_MODULES, ProcessGroup, ros_environment
from dq_nmpc_ros.simulation.metrics import orientation_errors, position_errors, rmse

TRAJECTORIES = ('hover', 'circle', 'lissajous')
CONTROLLERS = ('dq', 'baseline')
#: Trajectories a soak cycles through, in order.
SOAK_CYCLE = ('circle', 'lissajous', 'hover')
#: Longest soak segment (s) between reference restarts.
SOAK_SEGMENT_MAX_S = 60.0
#: No new transition + segment when less than this (s) of the soak is left.
SOAK_MIN_TAIL_S = 20.0
#: Topics recorded in every flight, with their types.
RECORDED_TOPICS = {
    'odom': 'nav_msgs/msg/Odometry',
    'sim/ground_truth': 'nav_msgs/msg/Odometry',
    'reference/trajectory': 'trajectory_msgs/msg/MultiDOFJointTrajectory',
    'cmd/rates_thrust': 'geometry_msgs/msg/TwistStamped',
    'cmd/wrench': 'geometry_msgs/msg/WrenchStamped',
    'diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
#: Extra topics recorded with ``--px4``.
PX4_TOPICS = {'px4/odom': 'nav_msgs/msg/Odometry',
              'px4/battery': 'sensor_msgs/msg/BatteryState'}
#: Node names (the blocks of the parameter files) and their ready lines.
NODES = {'sim': 'sim ready', 'reference': 'reference ready', 'controller': 'controller ready',
         'px4_bridge': 'px4_bridge ready'}
PARAMS_FILES = {'sim': 'sim.yaml', 'reference': 'reference.yaml',
                'controller': 'controller.yaml', 'px4_bridge': 'bridge.yaml'}
BRIDGE_NODE = 'px4_bridge'
#: px4_sim's ODOMETRY rate (Hz; its maximum): the controller's odometry rate with ``--px4``.
PX4_TELEMETRY_RATE_HZ = 100.0

# Parameter names of the nodes (dq_nmpc_ros/ros/node_config.py, trajectories/config.py).
P_CONTROLLER_TYPE = 'nmpc.controller_type'
P_TRIGGER = 'trigger'
P_TIMER_RATE = 'timer_rate_hz'
P_VEHICLE = 'vehicle'
P_TRAJECTORY = 'trajectory'
P_V_MAX = 'v_max_m_s'
P_INITIAL_POSITION = 'initial_position'
P_INITIAL_YAW = 'initial_yaw_rad'
P_SEED = 'plant.seed'
P_BRIDGE_URL = 'url'

# Keys of the controller's diagnostics (dq_nmpc_ros/ros/controller_node.py): percentiles and
# the rate are per diagnostics window (~0.5 s); the counters are cumulative.
D_RATE = 'control_rate_hz'
D_LATENCY_P50, D_LATENCY_P99 = 'latency_ms_p50', 'latency_ms_p99'
D_STEP_P50, D_STEP_P99 = 'solve_ms_p50', 'solve_ms_p99'
D_TICKS = 'setpoints_published'
D_MISSED = 'missed_ticks'
# Keys of the bridge's diagnostics (dq_nmpc_ros/ros/bridge_node.py).
D_LINK_RATE, D_LINK_CLAMPS = 'setpoint_rate_hz', 'thrust_clamps'
D_LINK_OFFBOARD, D_LINK_ARMED = 'offboard', 'armed'

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class FlightError(Exception):
    """The flight could not be flown (a node did not come up, died, or a call failed)."""


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived."""


# --- options ---------------------------------------------------------------------------------
def build_parser():
    """Command-line options of ``python -m dq_nmpc_ros.flight``."""
    parser = argparse.ArgumentParser(
        prog='python -m dq_nmpc_ros.flight',
        description='Fly sim (or px4_sim + px4_bridge), reference and controller as ROS 2 '
                    'processes; record a bag; print the tracking and timing summary.')
    parser.add_argument('--trajectory', choices=TRAJECTORIES, default='circle',
                        help='reference trajectory (default circle)')
    parser.add_argument('--duration', type=float, default=None,
                        help='flight time (s) from the reference start; needed unless --soak')
    parser.add_argument('--controller', choices=CONTROLLERS, default=None,
                        help='NMPC type (default: the parameter files\')')
    parser.add_argument('--rate', type=float, default=None, metavar='HZ',
                        help='controller timer mode at HZ (default: odometry-triggered, '
                             'with the rate cap)')
    parser.add_argument('--params', default=None, metavar='FILE',
                        help='ROS parameter file applied to every node after the shipped one')
    parser.add_argument('--bag', default=None, metavar='DIR',
                        help='bag folder to create (default out/flight-<time>/bag)')
    parser.add_argument('--json', default=None, metavar='FILE', help='write the summary here')
    parser.add_argument('--px4', action='store_true',
                        help='fly through px4_bridge and the PX4-like MAVLink vehicle px4_sim')
    parser.add_argument('--soak', type=float, default=None, metavar='S',
                        help='soak for S seconds, cycling through the trajectories')
    parser.add_argument('--vehicle', default=None, metavar='NAME',
                        help='vehicle (shipped name or YAML file) for every process')
    parser.add_argument('--v-max', type=float, default=None, metavar='V',
                        help='circle speed / Lissajous peak speed (m/s)')
    parser.add_argument('--seed', type=int, default=None, help='plant noise seed')
    parser.add_argument('--skip', type=float, default=1.0, metavar='S',
                        help='seconds after each reference start left out of the metrics')
    parser.add_argument('--domain-id', type=int, default=None, metavar='N',
                        help='ROS_DOMAIN_ID of the flight (default: a random one in 1..100)')
    parser.add_argument('--ready-timeout', type=float, default=60.0, metavar='S',
                        help='how long each process may take to come up (s)')
    return parser


def check_args(args):
    """Raise ValueError naming a bad option value (``args`` from :func:`build_parser`)."""
    if args.soak is None:
        if args.duration is None:
            raise ValueError('--duration is required (or --soak)')
        if not (math.isfinite(args.duration) and args.duration > args.skip):
            raise ValueError(f'--duration must be a finite number > --skip ({args.skip} s), '
                             f'got {args.duration}')
    elif not (math.isfinite(args.soak) and args.soak >= 15.0):
        raise ValueError(f'--soak must be >= 15 s, got {args.soak}')
    if not (math.isfinite(args.skip) and args.skip >= 0.0):
        raise ValueError(f'--skip must be >= 0 s, got {args.skip}')
    if args.rate is not None and not (math.isfinite(args.rate) and 1.0 <= args.rate <= 1000.0):
        raise ValueError(f'--rate must be in [1, 1000] Hz, got {args.rate}')
    if args.v_max is not None and not (math.isfinite(args.v_max) and args.v_max > 0.0):
        raise ValueError(f'--v-max must be a positive speed (m/s), got {args.v_max}')
    if not (math.isfinite(args.ready_timeout) and args.ready_timeout > 0.0):
        raise ValueError(f'--ready-timeout must be positive, got {args.ready_timeout}')
    if args.domain_id is not None and not 0 <= args.domain_id <= 101:
        raise ValueError(f'--domain-id must be in [0, 101], got {args.domain_id}')
    if args.params is not None:
        read_yaml(args.params)  # ValueError: missing file, bad YAML, not a mapping
    if args.bag is not None and Path(args.bag).exists():
        raise ValueError(f'--bag folder already exists: {args.bag}')


# --- parameters ------------------------------------------------------------------------------
def _user_block(path, node):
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
    flat.update(_user_block(user_params, node))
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


def _node_argv(executable, *tail):
    return [sys.executable, '-m', EXECUTABLE_MODULES[executable], *tail]


def free_udp_port():
    """A UDP port on 127.0.0.1 that is free right now (``int``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


class Plan:
    """What to start for the options ``args``: argv lists, parameters, topics and paths.

    Attributes: ``vehicle`` (name or file), ``controller_type``, ``truth_topic``
    (``sim/ground_truth``, or ``px4/odom`` with ``--px4``), ``topics`` ({topic: type}),
    ``bag`` and ``log_dir`` (Paths: ``out/flight-<time>/{bag,logs}``, or ``--bag`` DIR and
    ``DIR-logs`` next to it), ``bridge_params`` (flat, with ``--px4``).
    """

    def __init__(self, args, now=None):
        self.args = args
        self.params = args.params
        stamp = time.strftime('%Y%m%d-%H%M%S', time.localtime(now))
        if args.bag is None:
            run_dir = (Path('out') / f'flight-{stamp}').absolute()
            while run_dir.exists():
                run_dir = run_dir.with_name(run_dir.name + '-1')
            self.bag = run_dir / 'bag'
            self.log_dir = run_dir / 'logs'
        else:
            self.bag = Path(args.bag)
            self.log_dir = self.bag.with_name(self.bag.name + '-logs')
            if self.log_dir.exists():
                self.log_dir = Path(tempfile.mkdtemp(prefix=f'{self.log_dir.name}-',
                                                     dir=self.log_dir.parent))
        controller = node_parameters('controller', self.params)
        self.vehicle = args.vehicle or str(controller.get(P_VEHICLE, 'paper_quad'))
        self.controller_type = args.controller or str(controller.get(P_CONTROLLER_TYPE, 'dq'))
        self.truth_topic = 'px4/odom' if args.px4 else 'sim/ground_truth'
        self.input_topic = 'px4/odom' if args.px4 else 'odom'
        if args.rate is not None:
            self.trigger, self.timer_rate_hz = 'timer', float(args.rate)
        else:
            self.trigger = str(controller.get(P_TRIGGER, 'odometry'))
            self.timer_rate_hz = float(controller.get(P_TIMER_RATE, 100.0))
        self.rate_cap_hz = float(controller.get('rate_cap_hz', 200.0))
        self.goal_speed_m_s = float(controller.get('goal_speed_m_s', 0.5))
        self.goal_min_duration_s = float(controller.get('goal_min_duration_s', 2.0))
        self.topics = dict(RECORDED_TOPICS, **(PX4_TOPICS if args.px4 else {}))
        self.bridge_params = node_parameters(BRIDGE_NODE, self.params) if args.px4 else {}
        self.port = free_udp_port() if args.px4 else None
        self.first_trajectory = SOAK_CYCLE[0] if args.soak is not None else args.trajectory
        self.start_position, self.start_yaw = reference_start(
            self.reference_parameters(self.first_trajectory))

    def reference_overrides(self, trajectory, extra=None):
        """``-p`` overrides of the reference node for ``trajectory`` (+ ``extra``)."""
        overrides = {P_TRAJECTORY: trajectory, P_VEHICLE: self.vehicle}
        if self.args.v_max is not None:
            overrides[P_V_MAX] = float(self.args.v_max)
        overrides.update(extra or {})
        return overrides

    def reference_parameters(self, trajectory, extra=None):
        """Effective flat parameters of the reference node for ``trajectory``."""
        return node_parameters('reference', self.params,
                               self.reference_overrides(trajectory, extra))

    def recorder_argv(self):
        """Command line of the bag recorder."""
        types = [f'{topic}={typename}' for topic, typename in self.topics.items()]
        return _node_argv('bag', 'record', str(self.bag), '--topics', *self.topics,
                          '--types', *types)

    def vehicle_processes(self):
        """``[(name, argv, ready regex)]`` of the vehicle: sim, or px4_sim and px4_bridge."""
        if not self.args.px4:
            overrides = {P_VEHICLE: self.vehicle}
            user_sim = _user_block(self.params, 'sim')
            if P_INITIAL_POSITION not in user_sim:
                overrides[P_INITIAL_POSITION] = [float(v) for v in self.start_position]
                overrides[P_INITIAL_YAW] = float(self.start_yaw)
            if self.args.seed is not None:
                overrides[P_SEED] = int(self.args.seed)
            return [('sim', _node_argv('sim', *ros_args('sim', self.params, overrides)),
                     NODES['sim'])]
        px4_argv = ['--url', f'udpout:127.0.0.1:{self.port}', '--vehicle', self.vehicle,
                    '--telemetry-rate', repr(PX4_TELEMETRY_RATE_HZ),
                    '--initial-position', *(repr(float(v)) for v in self.start_position)]
        if self.params is not None:
            px4_argv += self._px4_sim_params()
        if self.args.seed is not None:
            px4_argv += ['--seed', str(self.args.seed)]
        bridge_overrides = {P_BRIDGE_URL: f'udpin:127.0.0.1:{self.port}', P_VEHICLE: self.vehicle}
        return [('px4_sim', _node_argv('px4_sim', *px4_argv), r'^px4_sim: '),
                (BRIDGE_NODE, _node_argv('px4_bridge', *ros_args(
                    BRIDGE_NODE, self.params, bridge_overrides)), NODES[BRIDGE_NODE])]

    def _px4_sim_params(self):
        """``--bridge-params`` / ``--sim-params`` options giving px4_sim the user's values.

        px4_sim reads whole blocks (a BridgeConfig, a PlantConfig), so it gets files written
        to the log folder: the shipped block updated with the user's, keeping only the
        fields of those configs.
        """
        import yaml

        from dq_nmpc_ros.mavlink.config import BridgeConfig
        from dq_nmpc_ros.simulation.config import PlantConfig

        options = []
        for node, option, config_type, section in (
                (BRIDGE_NODE, '--bridge-params', BridgeConfig, None),
                ('sim', '--sim-params', PlantConfig, 'plant')):
            user = _user_block(self.params, node)
            if section is not None:
                user = {k[len(section) + 1:]: v for k, v in user.items()
                        if k.startswith(section + '.')}
            if not user:
                continue
            flat = node_parameters(node, None)
            if section is not None:
                flat = {k[len(section) + 1:]: v for k, v in flat.items()
                        if k.startswith(section + '.')}
            flat.update(user)
            fields = {f.name for f in dataclasses.fields(config_type)}
            block = unflatten({k: v for k, v in flat.items() if k.split('.')[0] in fields})
            if section is not None:
                block = {section: block}
            path = self.log_dir / f'px4_sim-{node}.yaml'
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(yaml.safe_dump({node: {'ros__parameters': block}}))
            options += [option, str(path)]
        return options

    def controller_argv(self):
        """Command line of the controller node."""
        overrides = {P_VEHICLE: self.vehicle, P_CONTROLLER_TYPE: self.controller_type}
        if self.args.rate is not None:
            overrides[P_TRIGGER] = 'timer'
            overrides[P_TIMER_RATE] = float(self.args.rate)
        remaps = {'odom': 'px4/odom'} if self.args.px4 else None
        return _node_argv('controller', *ros_args('controller', self.params, overrides, remaps))

    def reference_argv(self, trajectory, extra=None):
        """Command line of the reference node flying ``trajectory`` (``extra``: overrides)."""
        return _node_argv('reference', *ros_args(
            'reference', self.params, self.reference_overrides(trajectory, extra)))


# --- the live monitor ------------------------------------------------------------------------
class Monitor:
    """A small rclpy node in this process: the latest vehicle pose, setpoint count, services.

    Subscriptions keep only the newest message and are processed only while :meth:`spin`
    runs, so the monitor costs nothing during the flight. ``truth_topic``: the odometry
    to follow (``sim/ground_truth`` or ``px4/odom``).
    """

    def __init__(self, truth_topic):
        import rclpy
        from geometry_msgs.msg import PoseStamped, TwistStamped
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from dq_nmpc_ros.ros.qos import (
            LATEST_SENSOR_QOS, REFERENCE_SUBSCRIPTION_QOS, SENSOR_QOS,
        )

        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('dq_nmpc_flight_monitor', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.truth = None
        self.setpoints = 0
        self.node.create_subscription(Odometry, truth_topic, self._on_truth, LATEST_SENSOR_QOS)
        self.node.create_subscription(TwistStamped, 'cmd/rates_thrust', self._on_setpoint,
                                      SENSOR_QOS)
        self.goal_publisher = self.node.create_publisher(PoseStamped, 'reference/pose',
                                                         REFERENCE_SUBSCRIPTION_QOS)

    def _on_truth(self, msg):
        self.truth = msg

    def _on_setpoint(self, msg):
        self.setpoints += 1

    def spin(self, seconds):
        """Process callbacks for ``seconds`` (s)."""
        deadline = time.monotonic() + seconds
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return
            self.executor.spin_once(timeout_sec=min(remaining, 0.05))

    def wait_for(self, predicate, timeout, check=None):
        """Spin until ``predicate()`` (True) or ``timeout`` s (False); ``check()`` each turn."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.spin(0.05)
            if check is not None:
                check()
            if predicate():
                return True
        return False

    def pose(self):
        """Latest ``(position (3,) m, yaw rad)`` of the followed odometry, or None."""
        from dq_nmpc_ros.algebra import yaw_of
        from dq_nmpc_ros.ros.conversions import odometry_to_state
        if self.truth is None:
            return None
        _, state, _ = odometry_to_state(self.truth)
        if state is None:
            return None
        return state[0:3].copy(), yaw_of(state[6:10])

    def send_goal(self, position, yaw, timeout=5.0):
        """Publish a ``reference/pose`` goal: ``position`` (3,) m world ENU, ``yaw`` (rad).

        Waits (up to ``timeout`` s) for the controller's subscription to match first;
        FlightError if it does not.
        """
        from dq_nmpc_ros.algebra import quat_from_axis_angle
        from dq_nmpc_ros.ros.conversions import pose_to_pose_stamped

        if not self.wait_for(lambda: self.goal_publisher.get_subscription_count() > 0, timeout):
            raise FlightError('no subscriber on reference/pose (the controller) for the goal')
        rotation = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), float(yaw))
        self.goal_publisher.publish(pose_to_pose_stamped(time.time(), position, rotation))
        self.spin(0.05)

    def call(self, srv_type, name, request, timeout=10.0, check=None):
        """Call service ``name`` (``srv_type``) with ``request``; returns the response.

        FlightError if the service does not appear or answer within ``timeout`` s.
        """
        client = self.node.create_client(srv_type, name)
        try:
            if not self.wait_for(client.service_is_ready, timeout, check):
                raise FlightError(f'service {name} is not available after {timeout} s')
            future = client.call_async(request)
            if not self.wait_for(future.done, timeout, check):
                raise FlightError(f'service {name} did not answer within {timeout} s')
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self):
        """Destroy the node and shut its context down (idempotent)."""
        if self.node is not None:
            self.executor.shutdown()
            self.node.destroy_node()
            self.context.try_shutdown()
            self.node = None


# --- metrics from the bag --------------------------------------------------------------------
def _float(values, key):
    try:
        return float(values[key])
    except (KeyError, TypeError, ValueError):
        return float('nan')


class FlightData:
    """What a flight's bag holds, for the metrics (all times in s, wall clock).

    ``truth``: ``(times (K,), states (K, 13))`` of ``truth_topic`` (header stamps);
    ``references``: list of :class:`ReferenceSamples` (absolute times) in stamp order;
    ``setpoint_times`` (M,): receive times of ``cmd/rates_thrust``; ``diagnostics``: list of
    ``(receive time, status name, {key: value string})``.
    """

    def __init__(self, bag, truth_topic, vehicle, input_topic='odom'):
        from rclpy.serialization import deserialize_message

        from dq_nmpc_ros.tools.bag import full_topic, message_class, read_raw
        from dq_nmpc_ros.ros.conversions import (
            odometry_to_state, stamp_to_seconds, trajectory_to_samples,
        )
        from dq_nmpc_ros.vehicles import load_vehicle

        vehicle_config = load_vehicle(vehicle)
        truth_name, input_name = full_topic(truth_topic), full_topic(input_topic)
        reference_name, setpoint_name = '/reference/trajectory', '/cmd/rates_thrust'
        times, states, references, setpoints, inputs, diagnostics = [], [], [], [], [], []
        classes = {}
        topics = {truth_name, input_name, reference_name, setpoint_name, '/diagnostics'}
        for topic, typename, stamp_ns, data in read_raw(bag, sorted(topics)):
            if topic == input_name:
                inputs.append(stamp_ns * 1e-9)
            if topic == setpoint_name:
                setpoints.append(stamp_ns * 1e-9)
                continue
            if topic not in (truth_name, reference_name, '/diagnostics'):
                continue
            if typename not in classes:
                classes[typename] = message_class(typename)
            msg = deserialize_message(data, classes[typename])
            if topic == truth_name:
                t, state, _ = odometry_to_state(msg)
                if state is not None:
                    times.append(t)
                    states.append(state)
            elif topic == reference_name:
                samples, _ = trajectory_to_samples(msg, vehicle_config)
                if samples is not None:
                    references.append((stamp_to_seconds(msg.header.stamp), samples))
            else:
                for status in msg.status:
                    diagnostics.append((stamp_ns * 1e-9, status.name,
                                        {kv.key: kv.value for kv in status.values}))
        order = np.argsort(times, kind='stable')
        self.truth = (np.asarray(times, dtype=float)[order],
                      np.asarray(states, dtype=float).reshape(-1, 13)[order])
        references.sort(key=lambda item: item[0])
        self.reference_stamps = np.array([s for s, _ in references], dtype=float)
        self.references = [samples for _, samples in references]
        self.setpoint_times = np.sort(np.asarray(setpoints, dtype=float))
        self.input_times = np.sort(np.asarray(inputs, dtype=float))
        self.diagnostics = diagnostics

    def tracking_errors(self, t_from, t_to):
        """Position (m) and orientation (rad) errors (K,) of the truth in [t_from, t_to] s.

        Each truth sample (by header stamp) is compared with the latest reference window
        stamped at or before it, interpolated at the sample's stamp (slerp for the attitude;
        held past its end), as the controller reads the window.
        """
        times, states = self.truth
        keep = (times >= t_from) & (times <= t_to)
        times, states = times[keep], states[keep]
        if not times.size or not self.reference_stamps.size:
            return np.zeros(0), np.zeros(0)
        window = np.searchsorted(self.reference_stamps, times, side='right') - 1
        pos_err, ori_err = [], []
        for index in np.unique(window[window >= 0]):
            rows = window == index
            reference = self.references[index].interpolate(times[rows])
            pos_err.append(position_errors(reference.position, states[rows, 0:3]))
            ori_err.append(orientation_errors(reference.rotation, states[rows, 6:10]))
        if not pos_err:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(pos_err), np.concatenate(ori_err)

    def first_reference_after(self, t):
        """Stamp (s) of the first reference window stamped at or after ``t``, or None."""
        later = self.reference_stamps[self.reference_stamps >= t]
        return float(later[0]) if later.size else None

    def control_rate_hz(self, t_from, t_to):
        """Setpoints received per second in [t_from, t_to] (nan with fewer than 2)."""
        return _rate(self.setpoint_times, t_from, t_to)

    def input_rate_hz(self, t_from, t_to):
        """Controller odometry messages received (by the recorder) per second in [t_from, t_to]."""
        return _rate(self.input_times, t_from, t_to)

    def statuses(self, name_part, t_from=-math.inf, t_to=math.inf, key=None):
        """Diagnostics ``[(receive time s, {key: value})]`` of the statuses named ``name_part``.

        Status names are matched by substring, case-insensitive; only statuses received in
        [t_from, t_to] and holding ``key`` (if given) are returned.
        """
        part = name_part.lower()
        return [(t, values) for t, name, values in self.diagnostics
                if part in name.lower() and t_from <= t <= t_to
                and (key is None or key in values)]


def _rate(times, t_from, t_to):
    """Events per second of sorted ``times`` (s) within [t_from, t_to]; nan with < 2."""
    times = times[(times >= t_from) & (times <= t_to)]
    if times.size < 2 or times[-1] <= times[0]:
        return float('nan')
    return float((times.size - 1) / (times[-1] - times[0]))


def missed_ticks(statuses, expected_rate_hz):
    """``(ticks, missed)`` over the diagnostics ``statuses`` of the controller.

    ``ticks``: solves published (the cumulative ``setpoints_published`` counter, last minus
    first). ``missed``: the controller's own cumulative ``missed_ticks`` counter if it
    publishes one; otherwise estimated: for each interval between two diagnostics, the ticks
    ``expected_rate_hz`` would have given minus those published, if positive, summed.
    Returns ``(ticks, missed, source)`` with source ``'controller'`` or ``'estimated'``.
    """
    ticks = _counter_delta(statuses, D_TICKS)
    if any(D_MISSED in values for _, values in statuses):
        return ticks, _counter_delta(statuses, D_MISSED), 'controller'
    missed = 0.0
    previous = None
    for t, values in statuses:
        count = _float(values, D_TICKS)
        if previous is not None and math.isfinite(count):
            dt, done = t - previous[0], count - previous[1]
            missed += max(0.0, expected_rate_hz * dt - done)
        if math.isfinite(count):
            previous = (t, count)
    return ticks, int(round(missed)), 'estimated'


def _window_percentiles(statuses, key50, key99):
    """Overall ``{'p50', 'p99'}`` (ms) from per-window diagnostics percentiles.

    p50: the median of the windows' p50; p99: the 99th percentile of their p99 (nan if none).
    """
    p50 = [v for v in (_float(values, key50) for _, values in statuses) if math.isfinite(v)]
    p99 = [v for v in (_float(values, key99) for _, values in statuses) if math.isfinite(v)]
    return {'p50': float(np.median(p50)) if p50 else float('nan'),
            'p99': float(np.percentile(p99, 99)) if p99 else float('nan')}


def _counter_delta(statuses, key):
    """Last minus first value of a cumulative counter in ``statuses`` (0 if absent)."""
    values = [v for v in (_float(values, key) for _, values in statuses) if math.isfinite(v)]
    if not values:
        return 0
    return int(round(values[-1] - (values[0] if len(values) > 1 else 0.0)))


def _nan_to_none(value):
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_to_none(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _as_bool(text):
    return str(text).strip().lower() in ('true', '1', 'yes', 'on')


def link_summary(data, t_from, t_to):
    """The bridge's ``{"setpoint_rate_hz", "thrust_clamps", "offboard", "armed"}``.

    From its diagnostics received in [t_from, t_to] s: the rate is their median, the rest
    come from the last message.
    """
    statuses = data.statuses(BRIDGE_NODE, t_from, t_to, key=D_LINK_RATE) or \
        data.statuses('bridge', t_from, t_to, key=D_LINK_RATE)
    if not statuses:
        return {'setpoint_rate_hz': float('nan'), 'thrust_clamps': None, 'offboard': False,
                'armed': False}
    rates = [_float(values, D_LINK_RATE) for _, values in statuses]
    last = statuses[-1][1]
    clamps = _float(last, D_LINK_CLAMPS)
    return {'setpoint_rate_hz': float(np.nanmedian(rates)),
            'thrust_clamps': int(clamps) if math.isfinite(clamps) else None,
            'offboard': _as_bool(last.get(D_LINK_OFFBOARD)),
            'armed': _as_bool(last.get(D_LINK_ARMED))}


# --- the run ---------------------------------------------------------------------------------
def _log_tail(process, lines=20):
    """The last ``lines`` lines of a :class:`NodeProcess`'s log (``str``)."""
    return '\n'.join(process.log_text().splitlines()[-lines:])


class Flight:
    """One run: the processes, the monitor, the timeline. Use :meth:`fly` or :meth:`soak`."""

    def __init__(self, plan, out=sys.stdout):
        self.plan = plan
        self.args = plan.args
        self.out = out
        self.group = ProcessGroup(env=ros_environment(plan.args.domain_id), log_dir=plan.log_dir)
        self.monitor = None
        self.reference = None
        self.segments = []  # (trajectory, start time s, end time s)
        self._stopped = set()  # processes stopped on purpose (replaced reference nodes)

    def say(self, text):
        """A progress line on ``out``."""
        print(f'flight: {text}', file=self.out, flush=True)

    def check_alive(self):
        """Raise FlightError if a started process has exited."""
        for process in self.group.processes:
            if process.returncode is not None and process not in self._stopped:
                raise FlightError(
                    f'{process.name} exited with code {process.returncode} during the flight; '
                    f'log {process.log_path}:\n{_log_tail(process)}')

    def start(self, name, argv, ready):
        """Start ``argv`` as ``name`` and wait for its ``ready`` line (FlightError if not)."""
        return self.start_all([(name, argv, ready)])[0]

    def start_all(self, entries):
        """Start ``[(name, argv, ready regex)]`` together, then wait for every ready line.

        Returns the :class:`NodeProcess` list. FlightError (with the log's tail) if one exits
        first or is not ready within ``--ready-timeout`` s.
        """
        self.check_alive()
        processes = [(self.group.start(argv, name=name), ready) for name, argv, ready in entries]
        pending = list(processes)
        deadline = time.monotonic() + self.args.ready_timeout
        while pending:
            for process, ready in list(pending):
                try:
                    process.wait_for_line(ready, timeout=0.0)
                except TimeoutError as error:
                    if time.monotonic() > deadline:
                        raise FlightError(f'{process.name} did not come up within '
                                          f'{self.args.ready_timeout:g} s: {error}') from error
                    continue
                except RuntimeError as error:
                    raise FlightError(f'{process.name} did not come up: {error}') from error
                pending.remove((process, ready))
                self.say(f'{process.name} up (pid {process.pid})')
            if pending:
                time.sleep(0.05)
        return [process for process, _ in processes]

    def sleep(self, seconds):
        """Wait ``seconds`` s, checking every 0.1 s that all processes still run."""
        deadline = time.monotonic() + seconds
        while True:
            self.check_alive()
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return
            time.sleep(min(remaining, 0.1))

    def bring_up(self):
        """Start recorder, vehicle and controller; arm through the bridge with --px4."""
        env = self.group.env
        for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                    'FASTRTPS_DEFAULT_PROFILES_FILE'):
            os.environ[key] = env[key]
        for key in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS'):
            os.environ.pop(key, None)
        if os.environ.get('RMW_IMPLEMENTATION') not in (None, 'rmw_fastrtps_cpp'):
            os.environ.pop('RMW_IMPLEMENTATION')
        self.say(f'ROS_DOMAIN_ID {self.group.domain_id}, logs in {self.plan.log_dir}')
        vehicle = self.plan.vehicle_processes()
        self.start_all([('recorder', self.plan.recorder_argv(), r'^recording to '), *vehicle,
                        ('controller', self.plan.controller_argv(), NODES['controller'])])
        self.monitor = Monitor(self.plan.truth_topic)
        if not self.monitor.wait_for(lambda: self.monitor.setpoints > 0, 20.0,
                                     self.check_alive):
            raise FlightError('the controller publishes no setpoints on cmd/rates_thrust '
                              f'(no odometry from {self.plan.truth_topic}?); log '
                              f'{self.group.processes[-1].log_path}')
        if self.args.px4:
            self.engage_px4()

    def engage_px4(self):
        """Stream, then OFFBOARD and arm through the bridge's services; FlightError if refused."""
        from std_srvs.srv import SetBool, Trigger

        stream_s = float(self.plan.bridge_params.get('pre_offboard_stream_s', 1.0)) + 0.5
        self.say(f'streaming setpoints for {stream_s:.1f} s before OFFBOARD')
        self.monitor.wait_for(lambda: False, stream_s, self.check_alive)
        for service, srv_type, request in (
                ('offboard', Trigger, Trigger.Request()),
                ('arm', SetBool, SetBool.Request(data=True))):
            name = f'/{BRIDGE_NODE}/{service}'
            response = self.monitor.call(srv_type, name, request, check=self.check_alive)
            if not response.success:
                raise FlightError(f'{name} refused: {response.message}')
            self.say(f'{name}: {response.message or "ok"}')

    def start_reference(self, trajectory, extra=None, label=None):
        """Start a reference node for ``trajectory``; stop the previous one once it is up.

        Returns the wall-clock time (s) at which it came up.
        """
        old = self.reference
        process = self.start('reference', self.plan.reference_argv(trajectory, extra),
                             NODES['reference'])
        started = time.time()
        self.reference = process
        if old is not None:
            self._stopped.add(old)
            old.stop()
        self.segments.append((label or trajectory, started, None))
        return started

    def end_segment(self):
        """Close the current segment at the present time."""
        if self.segments and self.segments[-1][2] is None:
            label, start, _ = self.segments[-1]
            self.segments[-1] = (label, start, time.time())

    def rss_mb(self):
        """``{process name: RSS MiB}`` of every running child (with its own children)."""
        import psutil

        sizes = {}
        for process in self.group.processes:
            if not process.running() or process in self._stopped:
                continue
            key = 'reference' if process is self.reference else process.name
            try:
                root = psutil.Process(process.pid)
                members = [root, *root.children(recursive=True)]
                sizes[key] = sum(m.memory_info().rss for m in members) / 2 ** 20
            except psutil.Error:
                continue
        return sizes

    def stop(self):
        """Stop the monitor and every process (reverse start order); returns exit codes."""
        if self.monitor is not None:
            self.monitor.close()
        return self.group.stop_all()

    # -- the two modes --
    def fly(self):
        """Fly ``--trajectory`` for ``--duration`` s; returns the summary dict."""
        args = self.args
        self.bring_up()
        started = self.start_reference(args.trajectory)
        self.say(f'flying {args.trajectory} for {args.duration:g} s')
        self.sleep(args.duration)
        self.end_segment()
        ended = time.time()
        self.stop()
        self.say(f'analysing {self.plan.bag}')
        data = FlightData(self.plan.bag, self.plan.truth_topic, self.plan.vehicle,
                          self.plan.input_topic)
        origin = data.first_reference_after(started - 2.0) or started
        t_from = origin + args.skip
        pos_err, ori_err = data.tracking_errors(t_from, ended)
        if not pos_err.size:
            raise FlightError(f'no {self.plan.truth_topic} samples with a reference in the bag '
                              f'{self.plan.bag}')
        controller = data.statuses('controller', t_from, ended, key=D_STEP_P50)
        expected = self.expected_rate_hz(data, t_from, ended)
        ticks, missed, missed_source = missed_ticks(controller, expected)
        summary = {
            'controller': self.plan.controller_type,
            'trajectory': args.trajectory,
            'duration_s': float(args.duration),
            'pos_rmse_m': rmse(pos_err),
            'ori_rmse_rad': rmse(ori_err),
            'pos_max_m': float(np.max(pos_err)),
            'control_rate_hz': data.control_rate_hz(t_from, ended),
            'controller_rate_hz': _median(controller, D_RATE),
            'latency_ms': _window_percentiles(controller, D_LATENCY_P50, D_LATENCY_P99),
            'step_ms': _window_percentiles(controller, D_STEP_P50, D_STEP_P99),
            'mode': self.plan.trigger,
            'expected_rate_hz': expected,
            'ticks': ticks,
            'missed_ticks': missed,
            'missed_ticks_source': missed_source,
            'samples': int(pos_err.size),
            'truth_topic': self.plan.truth_topic,
            'vehicle': self.plan.vehicle,
            'bag': str(self.plan.bag),
            'logs': str(self.plan.log_dir),
        }
        if args.rate is not None:
            summary['rate_set_hz'] = float(args.rate)
        if summary['control_rate_hz'] < 0.95 * expected:
            print(f'flight: warning: control rate {summary["control_rate_hz"]:.1f} Hz is below '
                  f'95 % of the {expected:.1f} Hz the loop should hold (a busy CPU?)',
                  file=sys.stderr, flush=True)
        if args.px4:
            summary['link'] = link_summary(data, t_from, ended)
        return summary

    def soak(self):
        """Soak for ``--soak`` s cycling the trajectories; returns the soak summary dict."""
        args = self.args
        total = float(args.soak)
        segment_s = min(SOAK_SEGMENT_MAX_S, total / len(SOAK_CYCLE))
        self.bring_up()
        start = time.time()
        deadline = time.monotonic() + total
        rss_start = None
        index = 0
        while time.monotonic() < deadline:
            trajectory = SOAK_CYCLE[index % len(SOAK_CYCLE)]
            if index > 0:
                if deadline - time.monotonic() < SOAK_MIN_TAIL_S:
                    # Too little time for a transition and a segment: keep flying this one.
                    self.sleep(max(0.0, deadline - time.monotonic()))
                    break
                self.end_segment()
                self.transition(trajectory, deadline)
                self.end_segment()
            self.start_reference(trajectory)
            if rss_start is None:
                rss_start = self.rss_mb()
            self.say(f'soak: {trajectory} for up to {segment_s:.0f} s')
            self.sleep(max(0.0, min(segment_s, deadline - time.monotonic())))
            index += 1
        self.end_segment()
        rss_end = self.rss_mb()
        ended = time.time()
        self.stop()
        self.say(f'analysing {self.plan.bag}')
        data = FlightData(self.plan.bag, self.plan.truth_topic, self.plan.vehicle,
                          self.plan.input_topic)
        pos_all, ori_all, segments = [], [], []
        for label, t0, t1 in self.segments:
            entry = {'trajectory': label, 'start_s': t0 - start, 'end_s': (t1 or ended) - start}
            if not label.startswith('transition'):
                pos_err, ori_err = data.tracking_errors(t0 + args.skip, t1 or ended)
                entry['pos_rmse_m'] = rmse(pos_err)
                pos_all.append(pos_err)
                ori_all.append(ori_err)
            segments.append(entry)
        pos_err = np.concatenate(pos_all) if pos_all else np.zeros(0)
        ori_err = np.concatenate(ori_all) if ori_all else np.zeros(0)
        controller = data.statuses('controller', start, ended, key=D_STEP_P50)
        expected = self.expected_rate_hz(data, start, ended)
        ticks, missed, missed_source = missed_ticks(controller, expected)
        names = sorted(set(rss_start or {}) | set(rss_end))
        window_s = max(5.0, total / 12.0)
        windows = []
        for k in range(int(math.ceil(total / window_s))):
            w0, w1 = start + k * window_s, start + (k + 1) * window_s
            part = [(t, v) for t, v in controller if w0 <= t < w1]
            windows.append({'start_s': k * window_s, 'end_s': min((k + 1) * window_s, total),
                            **_window_percentiles(part, D_STEP_P50, D_STEP_P99)})
        return {
            'controller': self.plan.controller_type,
            'duration_s': ended - start,
            'rss_mb': {
                'start': float(sum((rss_start or {}).values())),
                'end': float(sum(rss_end.values())),
                'per_process': {n: {'start': (rss_start or {}).get(n), 'end': rss_end.get(n)}
                                for n in names},
            },
            'ticks': ticks,
            'missed_ticks': missed,
            'missed_ticks_source': missed_source,
            'expected_rate_hz': expected,
            'step_ms': _window_percentiles(controller, D_STEP_P50, D_STEP_P99),
            'step_ms_windows': windows,
            'latency_ms': _window_percentiles(controller, D_LATENCY_P50, D_LATENCY_P99),
            'pos_rmse_m': rmse(pos_err),
            'ori_rmse_rad': rmse(ori_err),
            'control_rate_hz': data.control_rate_hz(start, ended),
            'segments': segments,
            'truth_topic': self.plan.truth_topic,
            'bag': str(self.plan.bag),
            'logs': str(self.plan.log_dir),
            **({'link': link_summary(data, start, ended)} if args.px4 else {}),
        }

    def expected_rate_hz(self, data, t_from, t_to):
        """The control rate (Hz) the loop should hold in [t_from, t_to].

        The timer rate in timer mode, else min(odometry rate seen in the bag, rate cap).
        """
        if self.plan.trigger == 'timer':
            return self.plan.timer_rate_hz
        odometry = data.input_rate_hz(t_from, t_to)
        return min(odometry, self.plan.rate_cap_hz) if math.isfinite(odometry) else \
            self.plan.rate_cap_hz

    def transition(self, trajectory, deadline):
        """Fly to ``trajectory``'s start with a ``reference/pose`` goal, then hover there.

        The old reference node is stopped first (the controller keeps following its last
        window, which covers 1.8 s, for the moment that takes); the controller then makes its
        own minimum-jerk move from its current state to the goal. Waits for the move's
        duration (the controller's ``goal_speed_m_s`` and ``goal_min_duration_s``) + 1 s.
        """
        goal, goal_yaw = reference_start(self.plan.reference_parameters(trajectory))
        old, self.reference = self.reference, None
        if old is not None:
            self._stopped.add(old)
            old.stop()
        self.segments.append((f'transition to {trajectory}', time.time(), None))
        self.monitor.spin(0.05)
        pose = self.monitor.pose()
        if pose is None:
            raise FlightError(f'no odometry on {self.plan.truth_topic} for the soak transition')
        distance = float(np.linalg.norm(goal - pose[0]))
        move_s = max(self.plan.goal_min_duration_s, distance / self.plan.goal_speed_m_s)
        self.monitor.send_goal(goal, goal_yaw)
        self.say(f'soak: goal {np.round(goal, 2).tolist()} ({distance:.2f} m, {move_s:.1f} s)')
        self.sleep(max(0.0, min(move_s + 1.0, deadline - time.monotonic())))


def _median(statuses, key):
    values = [v for v in (_float(values, key) for _, values in statuses) if math.isfinite(v)]
    return float(np.median(values)) if values else float('nan')


# --- output ----------------------------------------------------------------------------------
def _fmt(value, digits=4):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return 'n/a'
    if isinstance(value, float):
        return f'{value:.{digits}g}'
    return str(value)


def format_summary(summary):
    """The summary dict as an aligned text table (``str``)."""
    rows = []
    if 'rss_mb' in summary:
        rows += [('soak duration (s)', _fmt(summary['duration_s'])),
                 ('controller', summary['controller']),
                 ('position RMSE (m)', _fmt(summary['pos_rmse_m'])),
                 ('orientation RMSE (rad)', _fmt(summary['ori_rmse_rad'])),
                 ('ticks / missed', f'{summary["ticks"]} / {summary["missed_ticks"]}'),
                 ('step_ms p50 / p99', f'{_fmt(summary["step_ms"]["p50"])} / '
                                       f'{_fmt(summary["step_ms"]["p99"])}'),
                 ('RSS total start / end (MiB)', f'{_fmt(summary["rss_mb"]["start"])} / '
                                                 f'{_fmt(summary["rss_mb"]["end"])}')]
        for name, entry in summary['rss_mb']['per_process'].items():
            rows.append((f'  RSS {name} (MiB)', f'{_fmt(entry["start"])} / {_fmt(entry["end"])}'))
        for window in summary['step_ms_windows']:
            rows.append((f'  step_ms {window["start_s"]:.0f}-{window["end_s"]:.0f} s',
                         f'{_fmt(window["p50"])} / {_fmt(window["p99"])}'))
    else:
        rows += [('controller', summary['controller']),
                 ('trajectory', summary['trajectory']),
                 ('duration (s)', _fmt(summary['duration_s'])),
                 ('position RMSE (m)', _fmt(summary['pos_rmse_m'])),
                 ('orientation RMSE (rad)', _fmt(summary['ori_rmse_rad'])),
                 ('control rate (Hz)', _fmt(summary['control_rate_hz'])),
                 ('latency p50 / p99 (ms)', f'{_fmt(summary["latency_ms"]["p50"])} / '
                                            f'{_fmt(summary["latency_ms"]["p99"])}'),
                 ('step_ms p50 / p99 (ms)', f'{_fmt(summary["step_ms"]["p50"])} / '
                                            f'{_fmt(summary["step_ms"]["p99"])}')]
    if 'link' in summary:
        link = summary['link']
        rows += [('link setpoint rate (Hz)', _fmt(link['setpoint_rate_hz'])),
                 ('link thrust clamps', _fmt(link['thrust_clamps'])),
                 ('link offboard / armed', f'{link["offboard"]} / {link["armed"]}')]
    if 'speed_probe_ms' in summary:
        rows.append(('machine speed probe (ms)', _fmt(summary['speed_probe_ms'])))
    rows.append(('bag', summary['bag']))
    width = max(len(label) for label, _ in rows)
    return '\n'.join(f'{label:<{width}}  {value}' for label, value in rows)


def _install_signal_handlers():
    """Make SIGINT and SIGTERM raise :class:`Interrupted` (main thread only).

    Returns the previous handlers ({signal: handler}).
    """
    def handler(signum, frame):
        raise Interrupted(signal.Signals(signum).name)

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
    return previous


def main(argv=None):
    """Run a flight (or a soak) per ``argv``; print its summary; return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_args(args)
        plan = Plan(args)
    except (ValueError, FileNotFoundError) as error:
        print(f'flight: {error}', file=sys.stderr)
        return EXIT_USAGE
    flight = Flight(plan)
    code = EXIT_OK
    summary = None
    previous = _install_signal_handlers()
    try:
        try:
            summary = flight.soak() if args.soak is not None else flight.fly()
        except FlightError as error:
            print(f'flight: FAILED: {error}', file=sys.stderr)
            code = EXIT_FAILED
        except Interrupted as signame:
            print(f'flight: interrupted ({signame}); stopping every process', file=sys.stderr)
            code = EXIT_INTERRUPTED
    finally:
        for sig in previous:
            signal.signal(sig, signal.SIG_IGN)  # the clean-up must not be interrupted
        try:
            flight.stop()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    if summary is not None:
        # Read after the processes stopped: how fast this machine runs one thread (timings and
        # rates above scale with it; 18-20 ms on the README's VM type at its fastest).
        from dq_nmpc_ros.experiments.common import speed_probe_ms
        summary['speed_probe_ms'] = speed_probe_ms()
        print(format_summary(summary), flush=True)
        if args.json:
            path = Path(args.json)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(_nan_to_none(summary), indent=2) + '\n')
    return code

if __name__ == '__main__':
    sys.exit(main())
