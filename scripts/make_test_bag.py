"""Make the committed playback bag and its expected controller setpoints (no ROS processes).

``python scripts/make_test_bag.py [--out test/data/circle_bag]
[--expectation test/data/controller_setpoints.json] [--duration 3.0] [--seed 7] [--force]``
flies the offline simulator (:class:`~dq_nmpc_ros.simulation.Plant` + the NMPC of
``config/controller.yaml``) along a 1 m circle at 1.5 m/s and writes a rosbag2 (MCAP) bag:

- ``/odom`` (nav_msgs/Odometry, 100 Hz): the plant's mocap measurement (seeded noise), pose in
  ``world`` (ENU), twist in ``base_link`` (FLU, REP 105), built by
  :func:`~dq_nmpc_ros.ros.conversions.state_to_odometry`;
- ``/reference/trajectory`` (trajectory_msgs/MultiDOFJointTrajectory, 20 Hz): windows of
  :data:`WINDOW_POINTS` points every 0.1 s (:data:`WINDOW_DT_NS`), built by
  :func:`~dq_nmpc_ros.ros.conversions.samples_to_trajectory`.

Timing: message ``k`` of ``/odom`` is stamped (header and bag time alike) ``t0 + k * 10 ms``
with ``t0 = START_S``. Window ``j`` is logged 5 ms *before* odometry ``5 j``; its points lie
on one absolute 0.1 s grid ``t0 + n * 0.1 s`` shared by all windows, from the last grid point
at or before the odometry preceding it. So every odometry message is covered (its stamp plus
the 1.5 s horizon) by the newest window and by the one before, and both interpolate to the
same reference (to rounding): the setpoints do not depend on which of the two topics a
subscriber happens to deliver first.

Expected setpoints: the bag is read back and replayed offline through the same conversions
and core as the controller node (:class:`OfflineController`), and the resulting
``cmd/rates_thrust`` values, keyed by the odometry stamp, are written as JSON. The closed
loop itself also runs through :class:`OfflineController`, on the messages as written, so the
bag's odometry is the flight of exactly these commands. ``--record-expectation`` recomputes
only the JSON from an existing bag.
"""

import argparse
import dataclasses
import json
import shutil
import sys
import types
from pathlib import Path

import numpy as np

CHECKOUT = Path(__file__).resolve().parent.parent
if str(CHECKOUT) not in sys.path:
    sys.path.insert(0, str(CHECKOUT))

from dq_nmpc_ros.tools.bag_files import read_bag, write_bag  # noqa: E402
from dq_nmpc_ros.algebra.validation import QUATERNION_NORM_TOLERANCE  # noqa: E402
from dq_nmpc_ros.controllers.config import ControllerConfig  # noqa: E402
from dq_nmpc_ros.controllers.nmpc import NmpcController  # noqa: E402
from dq_nmpc_ros.controllers.ocp import ReferenceWindow  # noqa: E402
from dq_nmpc_ros.common.paths import config_file  # noqa: E402
from dq_nmpc_ros.ros import conversions as conv  # noqa: E402
from dq_nmpc_ros.ros.controller_node import ControllerNode  # noqa: E402
from dq_nmpc_ros.simulation import Plant  # noqa: E402
from dq_nmpc_ros.simulation.config import PlantConfig  # noqa: E402
from dq_nmpc_ros.trajectories.flatness import sample_reference  # noqa: E402
from dq_nmpc_ros.trajectories.sources import Circle  # noqa: E402
from dq_nmpc_ros.vehicles import load_vehicle  # noqa: E402

DEFAULT_BAG = CHECKOUT / 'test' / 'data' / 'circle_bag'
DEFAULT_EXPECTATION = CHECKOUT / 'test' / 'data' / 'controller_setpoints.json'
ODOM_TOPIC = '/odom'
REFERENCE_TOPIC = '/reference/trajectory'
ODOM_TYPE = 'nav_msgs/msg/Odometry'
REFERENCE_TYPE = 'trajectory_msgs/msg/MultiDOFJointTrajectory'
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
    """``(ControllerConfig, VehicleConfig)`` of the controller parameter file (default shipped)."""
    path = params_file or config_file('controller.yaml')
    nmpc = ControllerConfig.from_yaml(path, node='controller', section='nmpc')
    return nmpc, load_vehicle('paper_quad')


class OfflineController:
    """The controller node's input-to-setpoint path without ROS: messages in, TwistStamped out.

    The same steps as :class:`~dq_nmpc_ros.ros.controller_node.ControllerNode`: its warm-up
    solve (then reset), references from the latest ``reference/trajectory`` window, kept as a
    :class:`~dq_nmpc_ros.controllers.ocp.ReferenceWindow`, at the odometry stamp plus the
    stage times, ``NmpcController.step(state, refs, stamp)``, and
    :func:`~dq_nmpc_ros.ros.conversions.command_to_twist` stamped with the odometry stamp.
    Raises ValueError for a message the node would refuse, or odometry before any window.
    """

    def __init__(self, nmpc_config, vehicle, quaternion_tolerance=QUATERNION_NORM_TOLERANCE):
        self.vehicle = vehicle
        self.tolerance = quaternion_tolerance
        self.controller = NmpcController(nmpc_config, vehicle)
        ControllerNode._warm_up(types.SimpleNamespace(vehicle=vehicle,
                                                      controller=self.controller))
        self.window = None

    def on_trajectory(self, msg):
        """Take a MultiDOFJointTrajectory window (replaces the previous one)."""
        samples, note = conv.trajectory_to_samples(msg, self.vehicle, self.tolerance,
                                                   joint_name=BODY_FRAME)
        if samples is None or note:
            raise ValueError(f'reference window refused or filled: {note}')
        self.window = ReferenceWindow(samples)

    def on_odometry(self, msg):
        """Solve for an Odometry message; returns ``(ControlCommand, TwistStamped)``."""
        stamp_s, state, reason = conv.odometry_to_state(msg, self.tolerance)
        if state is None:
            raise ValueError(f'odometry refused: {reason}')
        if self.window is None:
            raise ValueError(f'odometry at {stamp_s:.3f} s before any reference window')
        refs = self.window.at(stamp_s + self.controller.stage_times_s)
        command = self.controller.step(state, refs, stamp_s)
        return command, conv.command_to_twist(command, stamp_s, BODY_FRAME)


def setpoint_record(odom_msg, twist):
    """JSON-ready dict of one setpoint: the odometry stamp (ns) and the TwistStamped values."""
    stamp = odom_msg.header.stamp
    return {'stamp_ns': int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec),
            'body_rates_rad_s': [twist.twist.angular.x, twist.twist.angular.y,
                                 twist.twist.angular.z],
            'collective_acceleration_m_s2': twist.twist.linear.z}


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


def fly(duration_s=3.0, seed=7, params_file=None):
    """Run the closed loop; returns ``(messages, setpoints)``.

    ``messages``: ``[(topic, typename, bag_time_ns, msg)]`` in time order; ``setpoints``:
    :func:`setpoint_record` dicts of the commands flown, one per odometry message.
    """
    nmpc, vehicle = controller_parts(params_file)
    source = Circle(**CIRCLE)
    plant = Plant(vehicle, PlantConfig(seed=seed, **PLANT))
    start = sample_reference(source, [0.0], vehicle)
    state = np.concatenate([start.position[0] + START_OFFSET_M, start.velocity[0],
                            start.rotation[0], start.body_rates[0]])
    plant.reset(state)
    offline = OfflineController(nmpc, vehicle)
    start_ns = int(round(START_S * 1e9))
    messages, setpoints = [], []
    for k in range(int(round(duration_s * 1e9 / ODOM_PERIOD_NS))):
        if k % WINDOW_EVERY == 0:
            window, window_ns = window_message(source, vehicle, k // WINDOW_EVERY)
            messages.append((REFERENCE_TOPIC, REFERENCE_TYPE, window_ns, window))
            offline.on_trajectory(window)
        stamp_ns = start_ns + k * ODOM_PERIOD_NS
        _, measured = plant.measured_state()
        odom = conv.state_to_odometry(stamp_ns * 1e-9, measured, WORLD_FRAME, BODY_FRAME)
        messages.append((ODOM_TOPIC, ODOM_TYPE, stamp_ns, odom))
        command, twist = offline.on_odometry(odom)
        setpoints.append(setpoint_record(odom, twist))
        plant.command_rates_thrust(command.body_rates_rad_s, command.thrust_n)
        plant.advance(ODOM_PERIOD_NS * 1e-9)
    return messages, setpoints


def replay_bag(bag_dir, params_file=None):
    """Expected setpoints of a bag: its messages, in bag order, through OfflineController.

    Returns :func:`setpoint_record` dicts, one per ``/odom`` message.
    """
    nmpc, vehicle = controller_parts(params_file)
    offline = OfflineController(nmpc, vehicle)
    setpoints = []
    for topic, _typename, _stamp, msg in read_bag(bag_dir, [ODOM_TOPIC, REFERENCE_TOPIC]):
        if topic == REFERENCE_TOPIC:
            offline.on_trajectory(msg)
        else:
            setpoints.append(setpoint_record(msg, offline.on_odometry(msg)[1]))
    return setpoints


def write_expectation(path, bag_dir, setpoints):
    """Write the expected setpoints (JSON) for ``bag_dir``; returns ``path``."""
    document = {
        'bag': Path(bag_dir).name,
        'topic': 'cmd/rates_thrust',
        'matched_by': 'header.stamp of the setpoint == header.stamp of its odometry',
        'controller_params': 'config/controller.yaml',
        'units': {'body_rates_rad_s': 'rad/s, body FLU (twist.angular)',
                  'collective_acceleration_m_s2': 'm/s^2 (twist.linear.z)'},
        'setpoints': setpoints,
    }
    Path(path).write_text(json.dumps(document, indent=1) + '\n')
    return path


def max_difference(a, b):
    """Largest absolute difference between two setpoint lists (ValueError if stamps differ)."""
    if [s['stamp_ns'] for s in a] != [s['stamp_ns'] for s in b]:
        raise ValueError('setpoint lists have different odometry stamps')
    values = [np.array([*s['body_rates_rad_s'], s['collective_acceleration_m_s2']])
              for s in (*a, *b)]
    half = len(a)
    return float(max((np.max(np.abs(values[i] - values[half + i])) for i in range(half)),
                     default=0.0))


def main(argv=None):
    """Command line; see the module docstring. Returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', type=Path, default=DEFAULT_BAG, help='bag folder to write')
    parser.add_argument('--expectation', type=Path, default=DEFAULT_EXPECTATION)
    parser.add_argument('--duration', type=float, default=3.0, help='seconds of flight')
    parser.add_argument('--seed', type=int, default=7, help='plant noise seed')
    parser.add_argument('--params', type=Path, default=None, help='controller parameter file')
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
        counts = write_bag(args.out, messages)
        print(f'wrote {args.out}: {counts}')
    setpoints = replay_bag(args.out, args.params)
    if not args.record_expectation:
        print(f'replayed bag vs flown commands: max |difference| = '
              f'{max_difference(setpoints, flown):.3g}')
    write_expectation(args.expectation, args.out, setpoints)
    print(f'wrote {args.expectation}: {len(setpoints)} setpoints')
    return 0


if __name__ == '__main__':
    sys.exit(main())
