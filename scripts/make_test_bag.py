"""Make the committed playback bag and its expected controller commands (no ROS processes).

``python scripts/make_test_bag.py [--out test/data/circle_bag]
[--expectation test/data/controller_setpoints.json] [--duration 3.0] [--seed 7] [--force]
[--params FILE] [--record-expectation]`` flies the offline simulator
(:class:`~dq_nmpc_ros.simulation.Plant` + the controller node's steps without ROS,
:class:`~dq_nmpc_ros.tools.replay.engine.ReplayController`, with the NMPC of
``config/controller.yaml``) along a 1 m circle at 1.5 m/s and writes a rosbag2 (MCAP) bag:

- ``/odom`` (nav_msgs/Odometry, 100 Hz): the plant's mocap measurement (seeded noise), pose in
  ``world`` (ENU), twist in ``base_link`` (FLU, REP 105), built by
  :func:`~dq_nmpc_ros.ros.conversions.state_to_odometry`;
- ``/reference/trajectory`` (trajectory_msgs/MultiDOFJointTrajectory, 20 Hz): windows of
  :data:`WINDOW_POINTS` points every 0.1 s (:data:`WINDOW_DT_NS`), built by
  :func:`~dq_nmpc_ros.ros.conversions.samples_to_trajectory`;
- ``/cmd/rates_thrust``, ``/cmd/wrench``: the commands flown, stamped with their odometry's
  stamp (as the controller node publishes them), logged :data:`SETPOINT_DELAY_NS` after it;
- ``/controller/step`` (std_msgs/Float64MultiArray, :mod:`dq_nmpc_ros.ros.step_record`): each
  command's record (its odometry's stamp, the window in force by its header stamp, no flight
  phase, the status, the offline solve time, the warm start reset on the first step),
  logged :data:`RECORD_DELAY_NS` after the odometry;
- ``params.yaml`` in the bag folder: the controller's effective parameters
  (:mod:`dq_nmpc_ros.tools.replay.params`), as the main job writes them.

Timing: message ``k`` of ``/odom`` is stamped (header and bag time alike) ``t0 + k * 10 ms``
with ``t0 = START_S``. Window ``j`` is logged 5 ms *before* odometry ``5 j``; its points lie
on one absolute 0.1 s grid ``t0 + n * 0.1 s`` shared by all windows, from the last grid point
at or before the odometry preceding it. So every odometry message is covered (its stamp plus
the 1.5 s horizon) by the newest window and by the one before, and both interpolate to the
same reference (to rounding): the setpoints do not depend on which of the two topics a
subscriber happens to deliver first.

Expected commands: the bag's offline replay (``python -m dq_nmpc_ros.tools.bag replay BAG
--record-expectation FILE``, the same code through :func:`~dq_nmpc_ros.tools.replay.offline.
replay_bag`): its thrust and body rates per odometry stamp, as JSON
(:mod:`dq_nmpc_ros.tools.replay.compare`). The closed loop itself runs through the same
ReplayController on the messages as written, so the bag's odometry is the flight of exactly
these commands. ``--record-expectation`` recomputes only the JSON from an existing bag.
"""

import argparse
import dataclasses
import math
import shutil
import sys
import types
from pathlib import Path

import numpy as np

CHECKOUT = Path(__file__).resolve().parent.parent
if str(CHECKOUT) not in sys.path:
    sys.path.insert(0, str(CHECKOUT))

from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String  # noqa: E402

from dq_nmpc_ros.common.config_io import flatten, read_yaml, ros_parameters_block  # noqa: E402
from dq_nmpc_ros.common.paths import config_file  # noqa: E402
from dq_nmpc_ros.controllers.ocp import ReferenceWindow  # noqa: E402
from dq_nmpc_ros.ros import conversions as conv  # noqa: E402
from dq_nmpc_ros.ros.node_config import ControllerNodeConfig  # noqa: E402
from dq_nmpc_ros.ros.step_record import (  # noqa: E402
    FIELDS, FLAG_ESTIMATOR_FROZEN, FLAG_WARM_START_RESET, StepRecord, encode,
)
from dq_nmpc_ros.simulation import Plant  # noqa: E402
from dq_nmpc_ros.simulation.config import PlantConfig  # noqa: E402
from dq_nmpc_ros.tools.bag_files import write_bag  # noqa: E402
from dq_nmpc_ros.tools.replay.bag_inputs import Odometry  # noqa: E402
from dq_nmpc_ros.tools.replay.compare import (  # noqa: E402
    expectation_document, values, write_expectation,
)
from dq_nmpc_ros.tools.replay.engine import ReplayController  # noqa: E402
from dq_nmpc_ros.tools.replay.offline import replay_bag  # noqa: E402
from dq_nmpc_ros.tools.replay.params import PARAMS_FILE_NAME, write_params_file  # noqa: E402
from dq_nmpc_ros.tools.replay.schedule import Step  # noqa: E402
from dq_nmpc_ros.trajectories.flatness import sample_reference  # noqa: E402
from dq_nmpc_ros.trajectories.sources import Circle  # noqa: E402
from dq_nmpc_ros.vehicles import load_vehicle  # noqa: E402

DEFAULT_BAG = CHECKOUT / 'test' / 'data' / 'circle_bag'
DEFAULT_EXPECTATION = CHECKOUT / 'test' / 'data' / 'controller_setpoints.json'
ODOM_TOPIC = '/odom'
REFERENCE_TOPIC = '/reference/trajectory'
ODOM_TYPE = 'nav_msgs/msg/Odometry'
REFERENCE_TYPE = 'trajectory_msgs/msg/MultiDOFJointTrajectory'
COMMAND_TOPICS = {'/cmd/rates_thrust': 'geometry_msgs/msg/TwistStamped',
                  '/cmd/wrench': 'geometry_msgs/msg/WrenchStamped',
                  '/controller/step': 'std_msgs/msg/Float64MultiArray'}
FLIGHT_STATE_TOPIC, FLIGHT_STATE_TYPE = '/flight/state', 'std_msgs/msg/String'
#: The setpoints and the step record are logged this long after their odometry (ns).
SETPOINT_DELAY_NS = 1_000_000
RECORD_DELAY_NS = 1_500_000
WORLD_FRAME, BODY_FRAME = 'world', 'base_link'
#: Start time (s) of the bag's clock: stamps and bag times alike.
START_S = 1.0
ODOM_PERIOD_NS = 10_000_000          # 100 Hz
WINDOW_EVERY = 5                     # a reference window with every 5th odometry: 20 Hz
WINDOW_LEAD_NS = 5_000_000           # logged 5 ms before that odometry
WINDOW_DT_NS = 100_000_000           # window grid step: 0.1 s
WINDOW_POINTS = 19                   # span 1.8 s: the 1.5 s horizon + 0.3 s of slack
#: The flight: circle (m, m/s, s), start offset (m) of the vehicle from the reference.
CIRCLE = {'radius_m': 1.0, 'speed_m_s': 1.5, 'height_m': 1.0, 'ramp_s': 1.0}
START_OFFSET_M = (0.05, -0.03, -0.04)
#: Mocap-like noise (standard deviations, SI) and a 5 % heavier vehicle than the model.
PLANT = {'position_noise_m': 0.002, 'velocity_noise_m_s': 0.01, 'attitude_noise_rad': 0.003,
         'rate_noise_rad_s': 0.01, 'mass_factor': 1.05}


def controller_parts(params_file=None):
    """``(ControllerNodeConfig, VehicleConfig)`` of the controller's parameters.

    The shipped ``config/controller.yaml``, and over it ``params_file``'s controller block.
    """
    path = config_file('controller.yaml')
    config = ControllerNodeConfig.from_yaml(path, node='controller')
    if params_file is not None:
        config = ControllerNodeConfig.from_flat({**config.to_flat(), **flatten(
            ros_parameters_block(read_yaml(params_file), 'controller', params_file))})
    return config, load_vehicle(config.vehicle)


def step_record_message(record):
    """A ``controller/step`` Float64MultiArray of a StepRecord (the node's layout)."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=','.join(FIELDS), size=len(FIELDS),
                                          stride=len(FIELDS))]
    msg.data = encode(record)
    return msg


def window_message(source, vehicle, index):
    """Reference window ``index`` (MultiDOFJointTrajectory) and its bag time (ns).

    Its first point is the last grid point at or before the odometry preceding its bag time.
    """
    start_ns = int(round(START_S * 1e9))
    log_offset_ns = index * WINDOW_EVERY * ODOM_PERIOD_NS
    first_ns = WINDOW_DT_NS * ((log_offset_ns - ODOM_PERIOD_NS) // WINDOW_DT_NS)
    times = (first_ns + WINDOW_DT_NS * np.arange(WINDOW_POINTS)) * 1e-9
    samples = dataclasses.replace(sample_reference(source, times, vehicle),
                                  time_s=times + START_S)
    msg = conv.samples_to_trajectory(samples, START_S + first_ns * 1e-9, WORLD_FRAME,
                                     BODY_FRAME)
    return msg, start_ns + log_offset_ns - WINDOW_LEAD_NS


def fly(duration_s=3.0, seed=7, params_file=None, skip=(), idle_steps=0):
    """Run the closed loop; returns ``(messages, commands)``.

    ``messages``: ``[(topic, typename, bag_time_ns, msg)]`` (odometry, windows, the commands
    and their step records); ``commands``: the engine's Commands flown, one per solved
    odometry message. ``skip``: indices of odometry messages the controller does not solve
    (a busy controller: the plant keeps the previous command); ``idle_steps``: the first
    odometry messages get the idle stream in phase ``armed`` (then ``takeoff``, published on
    ``/flight/state``), as the node's with a flight manager.
    """
    node_config, vehicle = controller_parts(params_file)
    source = Circle(**CIRCLE)
    plant = Plant(vehicle, PlantConfig(seed=seed, **PLANT))
    start = sample_reference(source, [0.0], vehicle)
    state = np.concatenate([start.position[0] + START_OFFSET_M, start.velocity[0],
                            start.rotation[0], start.body_rates[0]])
    plant.reset(state)
    replay = ReplayController(node_config, vehicle)
    start_ns = int(round(START_S * 1e9))
    messages, commands, window, reset = [], [], None, True
    for k in range(int(round(duration_s * 1e9 / ODOM_PERIOD_NS))):
        if k % WINDOW_EVERY == 0:
            msg, window_ns = window_message(source, vehicle, k // WINDOW_EVERY)
            messages.append((REFERENCE_TOPIC, REFERENCE_TYPE, window_ns, msg))
            samples, note = conv.trajectory_to_samples(msg, vehicle,
                                                       node_config.quaternion_tolerance,
                                                       joint_name=BODY_FRAME)
            if samples is None or note:
                raise ValueError(f'reference window refused or filled: {note}')
            window = (conv.stamp_to_seconds(msg.header.stamp), ReferenceWindow(samples))
        stamp_ns = start_ns + k * ODOM_PERIOD_NS
        if idle_steps and k in (0, idle_steps):
            phase = 'armed' if k == 0 else 'takeoff'
            messages.append((FLIGHT_STATE_TOPIC, FLIGHT_STATE_TYPE, stamp_ns - 2_000_000,
                             String(data=phase)))
        _, measured = plant.measured_state()
        odom = conv.state_to_odometry(stamp_ns * 1e-9, measured, WORLD_FRAME, BODY_FRAME)
        messages.append((ODOM_TOPIC, ODOM_TYPE, stamp_ns, odom))
        stamp_s, state, reason = conv.odometry_to_state(odom, node_config.quaternion_tolerance)
        if state is None:
            raise ValueError(f'odometry refused: {reason}')
        if k not in skip:
            idle = k < idle_steps
            step = Step(Odometry(stamp_s, stamp_ns, stamp_ns, state),
                        'idle' if idle else 'trajectory', None if idle else window[1],
                        reset=reset)
            command = replay.run([step])[0]
            commands.append(command)
            phase = None if not idle_steps else 'armed' if idle else 'takeoff'
            messages += command_messages(command, window[0], stamp_ns, step.reset, phase,
                                         vehicle)
            reset = idle
            plant.command_rates_thrust(command.body_rates_rad_s, command.thrust_n)
        plant.advance(ODOM_PERIOD_NS * 1e-9)
    return messages, commands


def command_messages(command, window_stamp_s, odom_ns, reset, phase, vehicle):
    """The bag's ``cmd/rates_thrust``, ``cmd/wrench`` and ``controller/step`` of a command."""
    control = command.control or types.SimpleNamespace(  # the idle stream's
        body_rates_rad_s=command.body_rates_rad_s, thrust_n=command.thrust_n,
        collective_acceleration_m_s2=command.thrust_n / vehicle.mass_kg,
        torque_n_m=np.zeros(3))
    twist = conv.command_to_twist(control, command.stamp_s, BODY_FRAME)
    wrench = conv.command_to_wrench(control, command.stamp_s, BODY_FRAME)
    idle = command.kind == 'idle'
    flags = (FLAG_WARM_START_RESET if reset else 0) | (FLAG_ESTIMATOR_FROZEN if idle else 0)
    record = StepRecord(command.stamp_s, command.kind, math.nan if idle else window_stamp_s,
                        phase, command.status, command.solve_ms, math.nan, flags)
    rates, wrenches, steps = COMMAND_TOPICS
    return [(rates, COMMAND_TOPICS[rates], odom_ns + SETPOINT_DELAY_NS, twist),
            (wrenches, COMMAND_TOPICS[wrenches], odom_ns + SETPOINT_DELAY_NS, wrench),
            (steps, COMMAND_TOPICS[steps], odom_ns + RECORD_DELAY_NS,
             step_record_message(record))]


def max_difference(a, b):
    """Largest |difference| of thrust (N) and body rates (rad/s) between two command lists.

    Engine Commands or expectation dicts; ValueError if their stamps differ.
    """
    if [c.stamp_ns if hasattr(c, 'stamp_ns') else c['stamp_ns'] for c in a] != \
            [c.stamp_ns if hasattr(c, 'stamp_ns') else c['stamp_ns'] for c in b]:
        raise ValueError('command lists have different odometry stamps')
    return float(max((np.max(np.abs(values(x) - values(y))) for x, y in zip(a, b)),
                     default=0.0))


def record_expectation(bag_dir, path):
    """Replay ``bag_dir`` offline and write its expectation to ``path``; returns the commands."""
    result = replay_bag(bag_dir)
    write_expectation(path, expectation_document(result.commands, bag_dir,
                                                 result.summary['controller'],
                                                 result.summary['params']))
    return result.commands


def main(argv=None):
    """Command line; see the module docstring. Returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', type=Path, default=DEFAULT_BAG, help='bag folder to write')
    parser.add_argument('--expectation', type=Path, default=DEFAULT_EXPECTATION)
    parser.add_argument('--duration', type=float, default=3.0, help='seconds of flight')
    parser.add_argument('--seed', type=int, default=7, help='plant noise seed')
    parser.add_argument('--params', type=Path, default=None,
                        help='controller parameter file over config/controller.yaml')
    parser.add_argument('--force', action='store_true', help='replace an existing bag')
    parser.add_argument('--record-expectation', action='store_true',
                        help='only recompute the expectation JSON from the existing bag')
    args = parser.parse_args(argv)
    if not args.record_expectation:
        if not 0.5 <= args.duration <= 20.0:
            parser.error(f'--duration must be in [0.5, 20] s, got {args.duration}')
        if args.out.exists():
            if not args.force:
                parser.error(f'{args.out} exists (use --force to replace it)')
            shutil.rmtree(args.out)
        messages, flown = fly(args.duration, args.seed, args.params)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        counts = write_bag(args.out, sorted(messages, key=lambda m: m[2]))
        config, _ = controller_parts(args.params)
        write_params_file(args.out / PARAMS_FILE_NAME, {'controller': config.to_flat()})
        print(f'wrote {args.out}: {counts}')
    commands = record_expectation(args.out, args.expectation)
    if not args.record_expectation:
        print(f'replayed bag vs flown commands: max |difference| = '
              f'{max_difference(commands, flown):.3g}')
    print(f'wrote {args.expectation}: {len(commands)} commands')
    return 0


if __name__ == '__main__':
    sys.exit(main())
