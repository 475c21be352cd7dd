"""What a flight starts (:class:`Plan`): argv lists, parameters, topics and paths."""

import dataclasses
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

from dq_nmpc_ros.common.config_io import unflatten
from dq_nmpc_ros.mavlink.config import BridgeConfig
from dq_nmpc_ros.ros.node_config import ControllerNodeConfig
from dq_nmpc_ros.ros.processes import EXECUTABLE_MODULES
from dq_nmpc_ros.ros.scheduling import fifo_available
from dq_nmpc_ros.tools.flight.mission_plan import MissionPlan
from dq_nmpc_ros.tools.flight.params import (
    P_ARENA_FILE, P_BRIDGE_URL, P_CONTROLLER_TYPE, P_GROUND_ENABLED, P_GROUND_HEIGHT,
    P_INITIAL_POSITION, P_INITIAL_YAW, P_SEED, P_START_ARMED, P_TIMER_RATE, P_TRAJECTORY,
    P_TRIGGER, P_V_MAX, P_VEHICLE, P_WAIT_FOR_FLIGHT_MANAGER, node_parameters, reference_start,
    ros_args, user_block,
)

#: Trajectories of ``--trajectory``: a whole flight's mission step, or ``--in-air`` the
#: reference node's.
TRAJECTORIES = ('hover', 'circle', 'lissajous', 'aggressive')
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
#: Extra topics of a whole flight: the phases, the mission step, the vehicle's state, the
#: controller's per-step records and disturbance estimate, and (with an arena) its prediction.
WHOLE_FLIGHT_TOPICS = {
    'flight/state': 'std_msgs/msg/String',
    'flight/step': 'std_msgs/msg/String',
    'vehicle/armed': 'std_msgs/msg/Bool',
    'vehicle/landed_state': 'std_msgs/msg/String',
    'controller/step': 'std_msgs/msg/Float64MultiArray',
    'disturbance/estimate': 'geometry_msgs/msg/WrenchStamped',
}
ARENA_TOPICS = {'predicted_path': 'nav_msgs/msg/Path'}
#: Extra topics recorded with ``--px4``.
PX4_TOPICS = {'px4/odom': 'nav_msgs/msg/Odometry',
              'px4/battery': 'sensor_msgs/msg/BatteryState'}
#: Node names (the blocks of the parameter files) and their ready lines.
NODES = {'sim': 'sim ready', 'reference': 'reference ready', 'controller': 'controller ready',
         'px4_bridge': 'px4_bridge ready', 'flight_manager': 'flight_manager ready'}
BRIDGE_NODE = 'px4_bridge'
#: Processes off the control loop, started with ``--background-nice`` (default
#: :data:`BACKGROUND_NICE`, 10: on the README's 2-core VM it lowered the p99 from the
#: odometry's stamp from 2.8-3.8 ms to 2.5-3.1 ms; README, "The main job").
BACKGROUND_PROCESSES = ('recorder', 'reference')
BACKGROUND_NICE = 10
#: Processes on the control loop (odometry source, controller, link, and the flight manager:
#: its reference windows and its flight/state heartbeat, which the controller holds
#: position without; beside the unniced recorder it once went 1 s without one), started with the
#: scheduler slice ``--control-slice-ms`` (:mod:`dq_nmpc_ros.ros.scheduling`): woken, they
#: preempt a running task with a longer slice. Off by default (:data:`CONTROL_SLICE_MS`): 0.1
#: ms measured no better on the README's VM.
CONTROL_PROCESSES = ('sim', 'controller', 'px4_sim', BRIDGE_NODE, 'flight_manager')
CONTROL_SLICE_MS = 0.0
#: SCHED_FIFO priority of :data:`CONTROL_PROCESSES` (``--control-priority``; 0: the normal
#: policy). Woken, they preempt the recorder and every other normal task at once. On the
#: README's 2-core VM the p99 from the odometry's stamp was 1.57-2.94 ms in 15 runs against
#: 1.76-3.74 ms without, and 1.9-2.1 against 5.4-5.6 ms beside a busy loop (README, "The
#: main job"). Below the interrupt threads of a PREEMPT_RT kernel (50).
CONTROL_PRIORITY = 10
#: Processes off the control loop that run on every CPU while it runs SCHED_FIFO.
BACKGROUND_ON_ALL_CPUS = ('recorder', 'reference')
#: px4_sim's ODOMETRY rate (Hz; its maximum): the controller's odometry rate with ``--px4``.
PX4_TELEMETRY_RATE_HZ = 100.0


def node_argv(executable, *tail):
    """``[python, -m, module, *tail]`` of an executable of :data:`EXECUTABLE_MODULES`."""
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
    ``DIR-logs`` next to it), ``bridge_params`` (flat, with ``--px4``), ``whole`` (a whole
    flight from the floor: not ``--in-air``, not ``--soak``) and ``mission``
    (:class:`MissionPlan`, or None). ValueError for bad files or a mission outside the arena.
    """

    def __init__(self, args, now=None):
        self.args = args
        self.params = args.params
        self._fifo_granted = None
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
        # The controller's effective parameters over its config type's defaults (one place);
        # not validated here: the node refuses bad ones itself (exit 1 with its log).
        controller = {**ControllerNodeConfig().to_flat(),
                      **node_parameters('controller', self.params)}
        self.vehicle = args.vehicle or str(controller[P_VEHICLE])
        self.controller_type = args.controller or str(controller[P_CONTROLLER_TYPE])
        self.truth_topic = 'px4/odom' if args.px4 else 'sim/ground_truth'
        self.input_topic = 'px4/odom' if args.px4 else 'odom'
        if args.rate is not None:
            self.trigger, self.timer_rate_hz = 'timer', float(args.rate)
        else:
            self.trigger = str(controller[P_TRIGGER])
            self.timer_rate_hz = float(controller[P_TIMER_RATE])
        self.rate_cap_hz = float(controller['rate_cap_hz'])
        self.goal_speed_m_s = float(controller['goal_speed_m_s'])
        self.goal_min_duration_s = float(controller['goal_min_duration_s'])
        self.topics = dict(RECORDED_TOPICS, **(PX4_TOPICS if args.px4 else {}))
        self.bridge_params = {**BridgeConfig().to_flat(),
                              **node_parameters(BRIDGE_NODE, self.params)} if args.px4 else {}
        self.port = free_udp_port() if args.px4 else None
        self.first_trajectory = SOAK_CYCLE[0] if args.soak is not None else args.trajectory
        self.whole = args.soak is None and not args.in_air
        self.mission = None
        if self.whole:
            self.floor_z_m = float(node_parameters('sim', self.params).get(P_GROUND_HEIGHT, 0.0))
            self.mission = MissionPlan(args, self.params, self.log_dir, self.floor_z_m,
                                       self.vehicle, px4=args.px4)
            self.start_position = self.mission.start_position
            self.start_yaw = self.mission.start_yaw
            self.topics.update(WHOLE_FLIGHT_TOPICS)
            if self.mission.arena is not None:
                self.topics.update(ARENA_TOPICS)
        else:
            self.start_position, self.start_yaw = reference_start(
                self.reference_parameters(self.first_trajectory))

    def nice(self, name):
        """Niceness to start process ``name`` with (``--background-nice`` or 0).

        Not the recorder while the control loop runs SCHED_FIFO (it cannot delay the loop
        then): niced beside the flight manager, it recorded 95 of the sim's 240 Hz.
        """
        if name not in BACKGROUND_PROCESSES or (name == 'recorder' and self.fifo_granted()):
            return 0
        return int(self.args.background_nice)

    def cpus(self, name):
        """CPUs to start process ``name`` on (``--pin-controller``, default), or None (all).

        Pinned: the controller alone on the last CPU this process may use, every other
        process on the rest (None with fewer than 2 CPUs). Measured on the README's 2-core VM:
        the latency's p99 1.7-1.9 ms instead of 2.9-3.5 ms (README, "The main job"): the
        recorder's, the sim's and the reference node's threads no longer wake on the
        controller's CPU and preempt its callback. When the control loop runs SCHED_FIFO
        (``--control-priority``, granted), :data:`BACKGROUND_ON_ALL_CPUS` run on every CPU:
        they cannot preempt a SCHED_FIFO thread, and beside the sim alone (most of a CPU at
        240 Hz) the recorder starved.
        """
        available = sorted(os.sched_getaffinity(0))
        if not self.args.pin_controller or len(available) < 2:
            return None
        if name == 'controller':
            return {available[-1]}
        if name in BACKGROUND_ON_ALL_CPUS and self.fifo_granted():
            return None
        return set(available[:-1])

    def fifo_granted(self):
        """Whether the control processes will run SCHED_FIFO (``--control-priority``)."""
        if self._fifo_granted is None:
            priority = int(self.args.control_priority)
            self._fifo_granted = priority > 0 and fifo_available(priority)
        return self._fifo_granted

    def slice_ns(self, name):
        """Scheduler slice (ns) to start process ``name`` with, or None (the kernel's)."""
        slice_ms = float(self.args.control_slice_ms)
        return int(round(slice_ms * 1e6)) if name in CONTROL_PROCESSES and slice_ms > 0 \
            else None

    def fifo_priority(self, name):
        """SCHED_FIFO priority to start process ``name`` with, or None (the normal policy)."""
        priority = int(self.args.control_priority)
        return priority if name in CONTROL_PROCESSES and priority > 0 else None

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
        return node_argv('bag', 'record', str(self.bag), '--topics', *self.topics,
                          '--types', *types)

    def vehicle_processes(self):
        """``[(name, argv, ready regex)]`` of the vehicle: sim, or px4_sim and px4_bridge."""
        if not self.args.px4:
            return [('sim', node_argv('sim', *ros_args('sim', self.params,
                                                       self.sim_overrides())), NODES['sim'])]
        px4_argv = ['--url', f'udpout:127.0.0.1:{self.port}', '--vehicle', self.vehicle,
                    '--telemetry-rate', repr(PX4_TELEMETRY_RATE_HZ),
                    '--initial-position', *(repr(float(v)) for v in self.start_position)]
        if self.params is not None:
            px4_argv += self._px4_sim_params()
        if self.args.seed is not None:
            px4_argv += ['--seed', str(self.args.seed)]
        bridge_overrides = {P_BRIDGE_URL: f'udpin:127.0.0.1:{self.port}', P_VEHICLE: self.vehicle}
        return [('px4_sim', node_argv('px4_sim', *px4_argv), r'^px4_sim: '),
                (BRIDGE_NODE, node_argv('px4_bridge', *ros_args(
                    BRIDGE_NODE, self.params, bridge_overrides)), NODES[BRIDGE_NODE])]

    def sim_overrides(self):
        """``-p`` overrides of the sim node (flat)."""
        overrides = {P_VEHICLE: self.vehicle}
        if self.whole:  # on the floor, disarmed, motors stopped, until the manager arms
            overrides.update({P_START_ARMED: False, P_GROUND_ENABLED: True})
        if self.whole or P_INITIAL_POSITION not in user_block(self.params, 'sim'):
            overrides[P_INITIAL_POSITION] = [float(v) for v in self.start_position]
            overrides[P_INITIAL_YAW] = float(self.start_yaw)
        if self.args.seed is not None:
            overrides[P_SEED] = int(self.args.seed)
        return overrides

    def effective_parameters(self):
        """``{node: flat parameters}`` the flight's nodes ran with (for ``params.yaml``)."""
        blocks = {'controller': {**ControllerNodeConfig().to_flat(), **node_parameters(
            'controller', self.params, self.controller_overrides())}}
        if not self.args.px4:
            blocks['sim'] = node_parameters('sim', self.params, self.sim_overrides())
        if self.mission is not None:
            blocks['flight_manager'] = dict(self.mission.manager)
        return blocks

    def _px4_sim_params(self):
        """``--sim-params`` option giving px4_sim the user's plant values.

        px4_sim reads a whole PlantConfig block, so it gets a file written to the log folder:
        the shipped block updated with the user's, keeping only that config's fields. It does
        not get the bridge's thrust map: px4_sim has its own motors, so a wrong map shows.
        """
        import yaml

        from dq_nmpc_ros.simulation.config import PlantConfig

        options = []
        for node, option, config_type, section in (
                ('sim', '--sim-params', PlantConfig, 'plant'),):
            user = user_block(self.params, node)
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
        """Command line of the controller node.

        A whole flight: it follows the flight manager's phases (idle until the takeoff) and
        keeps its prediction in the arena; else it tracks the reference node from the first
        odometry.
        """
        remaps = {'odom': 'px4/odom'} if self.args.px4 else None
        return node_argv('controller', *ros_args('controller', self.params,
                                                 self.controller_overrides(), remaps))

    def controller_overrides(self):
        """``-p`` overrides of the controller node (flat)."""
        overrides = {P_VEHICLE: self.vehicle, P_CONTROLLER_TYPE: self.controller_type,
                     P_WAIT_FOR_FLIGHT_MANAGER: self.whole}
        if self.mission is not None and self.mission.arena_file:
            overrides[P_ARENA_FILE] = self.mission.arena_file
        if self.args.rate is not None:
            overrides[P_TRIGGER] = 'timer'
            overrides[P_TIMER_RATE] = float(self.args.rate)
        return overrides

    def manager_argv(self):
        """Command line of the flight manager (a whole flight only)."""
        return self.mission.manager_argv(node_argv)

    def reference_argv(self, trajectory, extra=None):
        """Command line of the reference node flying ``trajectory`` (``extra``: overrides)."""
        return node_argv('reference', *ros_args(
            'reference', self.params, self.reference_overrides(trajectory, extra)))
