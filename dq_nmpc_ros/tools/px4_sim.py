"""A PX4-like autopilot on MAVLink around the simulator's plant (a plain process, no ROS).

``python -m dq_nmpc_ros.tools.px4_sim --url udpout:127.0.0.1:14540 [--vehicle FILE]
[--sim-params FILE] [--duration S] [--telemetry-rate HZ]``

It speaks PX4's side of the offboard API well enough to test the bridge:

- HEARTBEAT at 1 Hz (and at once on a mode or arming change) as
  MAV_TYPE_QUADROTOR / MAV_AUTOPILOT_PX4, system 1 component 1, ``custom_mode``
  with the PX4 main mode in bits 16-23 (POSCTL until OFFBOARD is granted);
- COMMAND_LONG -> COMMAND_ACK: MAV_CMD_COMPONENT_ARM_DISARM (400) arms and
  disarms; MAV_CMD_DO_SET_MODE (176) grants POSCTL (3) always and OFFBOARD (6)
  only after a SET_ATTITUDE_TARGET stream faster than 2 Hz for >= 1 s
  (MAV_RESULT_DENIED otherwise); anything else is MAV_RESULT_UNSUPPORTED;
- SET_ATTITUDE_TARGET with ``type_mask`` 128 (body rates FRD, normalized
  thrust) drives the plant in OFFBOARD, through the inverse thrust map;
- ODOMETRY (LOCAL_NED / BODY_FRD, velocity in body FRD) and ATTITUDE_QUATERNION of
  the plant's true state at ``--telemetry-rate`` (50-100 Hz), LOCAL_POSITION_NED
  with them, SYS_STATUS at 1 Hz;
- the ``COM_OF_LOSS_T``-like failsafe: setpoints silent for ``--offboard-loss-timeout``
  (1 s) in OFFBOARD -> POSCTL with a position hold, and a STATUSTEXT;
- an RC override for tests (``--rc-override-after S``): S seconds after OFFBOARD is first
  granted, the pilot's mode switch takes the vehicle to POSCTL (position hold) once, with a
  STATUSTEXT, as PX4 does when RC overrides offboard.

Disarmed, the plant is frozen (resting where it is; there is no ground model).
Armed outside OFFBOARD, a small PD position/attitude hold keeps it where it was.
"""

import argparse
import select
import signal
import sys
import time

import numpy as np

from dq_nmpc_ros.algebra import quat_from_matrix, rotate, rotation_between, yaw_of
from dq_nmpc_ros.mavlink import frames
from dq_nmpc_ros.mavlink.config import BridgeConfig
from dq_nmpc_ros.mavlink.commands import (
    PX4_MAIN_MODE_OFFBOARD, PX4_MAIN_MODE_POSCTL, TYPE_MASK_RATES_THRUST, px4_custom_mode,
)
from dq_nmpc_ros.mavlink.connection import mavlink2, open_connection, read_messages
from dq_nmpc_ros.mavlink.telemetry import STREAM_MIN_RATE_HZ, SetpointStream
from dq_nmpc_ros.mavlink.thrust_map import ThrustMap
from dq_nmpc_ros.common.paths import config_file
from dq_nmpc_ros.vehicles import load_vehicle

#: Bits of SET_ATTITUDE_TARGET.type_mask that make a setpoint unusable here.
_IGNORED_RATES_OR_THRUST = (mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                            | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                            | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
                            | mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
#: Position-hold gains: position (1/s²), velocity (1/s), attitude (rad/s per rad).
HOLD_KP, HOLD_KD, HOLD_K_ATTITUDE = 4.0, 4.0, 6.0
#: Position hold tilt limit (rad).
HOLD_MAX_TILT_RAD = 0.5
#: Simulated-battery SYS_STATUS values.
BATTERY_MV, BATTERY_PCT = 16200, 95


def hold_command(state, hold_position, hold_yaw, mass_kg, gravity_m_s2, rate_limits):
    """Position + yaw hold: NE state (13,) ENU/FLU -> (body rates (3,) rad/s FLU, thrust N).

    A PD law on position gives the desired acceleration; the thrust direction
    follows it (tilt limited), the yaw is held, and the rate command is
    proportional to the attitude error (body rotation vector).
    """
    p, v, r = state[0:3], state[3:6], state[6:10]
    accel = HOLD_KP * (np.asarray(hold_position) - p) - HOLD_KD * v
    accel = accel + np.array([0.0, 0.0, gravity_m_s2])
    accel[2] = max(accel[2], 0.2 * gravity_m_s2)
    horizontal = np.linalg.norm(accel[:2])
    max_horizontal = accel[2] * np.tan(HOLD_MAX_TILT_RAD)
    if horizontal > max_horizontal:
        accel[:2] *= max_horizontal / horizontal
    z_axis = accel / np.linalg.norm(accel)
    heading = np.array([np.cos(hold_yaw), np.sin(hold_yaw), 0.0])
    y_axis = np.cross(z_axis, heading)
    y_axis /= np.linalg.norm(y_axis)
    x_axis = np.cross(y_axis, z_axis)
    q_desired = quat_from_matrix(np.column_stack([x_axis, y_axis, z_axis]))
    error = rotation_between(r, q_desired)
    rates = np.clip(HOLD_K_ATTITUDE * error, -np.asarray(rate_limits), np.asarray(rate_limits))
    thrust = mass_kg * float(np.dot(accel, rotate(r, [0.0, 0.0, 1.0])))
    return rates, max(thrust, 0.0)


class Px4Sim:
    """PX4's MAVLink behaviour around a :class:`dq_nmpc_ros.simulation.plant.Plant`.

    ``Px4Sim(url, vehicle, plant, thrust_map, telemetry_rate_hz, offboard_loss_timeout_s,
    system_id, component_id)``; :meth:`step` runs one loop iteration at
    wall-clock time ``now`` (s, monotonic).
    """

    def __init__(self, url, vehicle, plant, thrust_map, telemetry_rate_hz=50.0,
                 offboard_loss_timeout_s=1.0, system_id=1, component_id=1, stream_s=1.0,
                 rc_override_after_s=None):
        self.vehicle = vehicle
        self.plant = plant
        self.thrust_map = thrust_map
        self.telemetry_period_s = 1.0 / telemetry_rate_hz
        self.offboard_loss_timeout_s = offboard_loss_timeout_s
        self.stream_s = stream_s
        self.system_id = system_id
        self.conn = open_connection(url, system_id, component_id)
        self.mav = self.conn.mav
        self.armed = False
        self.main_mode = PX4_MAIN_MODE_POSCTL
        self.stream = SetpointStream()
        self.setpoint = None  # (rates FLU (3,), thrust N)
        self.hold_position = np.asarray(plant.state[0:3], dtype=float).copy()
        self.hold_yaw = yaw_of(plant.state[6:10])
        self.started_s = time.monotonic()
        self.last_advance_s = None
        self.next_heartbeat_s = 0.0
        self.next_telemetry_s = 0.0
        self.next_status_s = 0.0
        self.ignored = 0
        self.reported = None
        self.unsimulated_s = 0.0
        self.rc_override_after_s = rc_override_after_s
        self.rc_override_at_s = None  # monotonic time of the pending override

    def close(self):
        """Close the port."""
        self.conn.close()

    # -- MAVLink in --------------------------------------------------------------------------

    def handle_messages(self, now):
        """Read and handle every pending message."""
        try:
            messages = read_messages(self.conn)
        except OSError:
            return
        for msg in messages:
            kind = msg.get_type()
            if kind == 'COMMAND_LONG' and msg.target_system in (0, self.system_id):
                self.on_command(msg, now)
            elif kind == 'SET_ATTITUDE_TARGET' and msg.target_system in (0, self.system_id):
                self.on_setpoint(msg, now)
            elif kind == 'BAD_DATA':
                self.ignored += 1

    def on_setpoint(self, msg, now):
        """Rates + thrust setpoint (type_mask 128); other masks are ignored."""
        if not msg.type_mask & TYPE_MASK_RATES_THRUST or msg.type_mask & _IGNORED_RATES_OR_THRUST:
            self.ignored += 1
            return
        try:
            rates_flu = frames.frd_to_flu([msg.body_roll_rate, msg.body_pitch_rate,
                                           msg.body_yaw_rate])
            thrust_n = self.thrust_map.to_newtons(msg.thrust)
        except ValueError:
            self.ignored += 1
            return
        self.setpoint = (rates_flu, thrust_n)
        self.stream.record(now)

    def on_command(self, msg, now):
        """COMMAND_LONG -> state change and COMMAND_ACK."""
        result = mavlink2.MAV_RESULT_UNSUPPORTED
        if msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = msg.param1 > 0.5
            if arm and not self.armed:
                self.capture_hold()
                self.last_advance_s = now
            self.armed = arm
            result = mavlink2.MAV_RESULT_ACCEPTED
        elif msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
            custom = int(msg.param1) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            mode = int(msg.param2)
            if not custom:
                result = mavlink2.MAV_RESULT_UNSUPPORTED
            elif mode == PX4_MAIN_MODE_OFFBOARD:
                if self.stream.ready(now, self.stream_s):
                    self.main_mode = mode
                    result = mavlink2.MAV_RESULT_ACCEPTED
                    if self.rc_override_after_s is not None:
                        self.rc_override_at_s = now + self.rc_override_after_s
                        self.rc_override_after_s = None  # once
                else:
                    result = mavlink2.MAV_RESULT_DENIED
                    self.statustext(mavlink2.MAV_SEVERITY_CRITICAL,
                                    f'Switching to Offboard is currently not available '
                                    f'(stream {self.stream.rate_hz(now):.1f} Hz, need > '
                                    f'{STREAM_MIN_RATE_HZ} Hz)')
            elif mode == PX4_MAIN_MODE_POSCTL:
                if self.main_mode != mode:
                    self.capture_hold()
                self.main_mode = mode
                result = mavlink2.MAV_RESULT_ACCEPTED
        self.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(),
                                  msg.get_srcComponent())

    # -- behaviour ---------------------------------------------------------------------------

    def capture_hold(self):
        """Hold the current position and heading."""
        state = np.asarray(self.plant.state, dtype=float)
        self.hold_position = state[0:3].copy()
        self.hold_yaw = yaw_of(state[6:10])

    def statustext(self, severity, text):
        """Send a STATUSTEXT (at most 50 characters)."""
        self.mav.statustext_send(severity, text[:50].encode())

    def check_offboard_loss(self, now):
        """COM_OF_LOSS_T: no setpoint for the timeout in OFFBOARD -> POSCTL hold."""
        if self.main_mode != PX4_MAIN_MODE_OFFBOARD:
            return
        last = self.stream.last_s
        if last is None or now - last > self.offboard_loss_timeout_s:
            self.main_mode = PX4_MAIN_MODE_POSCTL
            self.capture_hold()
            self.setpoint = None
            self.statustext(mavlink2.MAV_SEVERITY_WARNING,
                            'Failsafe: offboard control lost, Position mode')

    def check_rc_override(self, now):
        """The simulated RC mode switch: OFFBOARD -> POSCTL hold when its time comes."""
        if self.rc_override_at_s is None or now < self.rc_override_at_s:
            return
        self.rc_override_at_s = None
        if self.main_mode == PX4_MAIN_MODE_OFFBOARD:
            self.main_mode = PX4_MAIN_MODE_POSCTL
            self.capture_hold()
            self.statustext(mavlink2.MAV_SEVERITY_WARNING, 'RC override: Position mode')

    def command_plant(self):
        """Feed the plant the setpoint (OFFBOARD) or the hold controller's command."""
        if self.main_mode == PX4_MAIN_MODE_OFFBOARD and self.setpoint is not None:
            rates, thrust = self.setpoint
        else:
            rates, thrust = hold_command(np.asarray(self.plant.state, dtype=float),
                                         self.hold_position, self.hold_yaw,
                                         self.vehicle.mass_kg, self.vehicle.gravity_m_s2,
                                         self.vehicle.body_rate_max_rad_s)
        self.plant.command_rates_thrust(np.asarray(rates, dtype=float), float(thrust))

    def advance(self, now):
        """Integrate the plant up to ``now`` (armed only; at most 50 ms per call)."""
        if not self.armed:
            self.last_advance_s = now
            return
        if self.last_advance_s is None:
            self.last_advance_s = now
        self.unsimulated_s += max(min(now - self.last_advance_s, 0.05), 0.0)
        self.last_advance_s = now
        steps = int(self.unsimulated_s / self.plant.dt)
        if steps > 0:
            self.command_plant()
            self.plant.advance(steps * self.plant.dt)
            self.unsimulated_s -= steps * self.plant.dt

    # -- MAVLink out -------------------------------------------------------------------------

    def base_mode(self):
        """HEARTBEAT base_mode flags for the current mode and arming state."""
        flags = (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                 | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED)
        if self.main_mode == PX4_MAIN_MODE_OFFBOARD:
            flags |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
        else:
            flags |= (mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                      | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED)
        if self.armed:
            flags |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def send_heartbeat(self):
        """PX4 HEARTBEAT: quadrotor, MAV_AUTOPILOT_PX4, main mode in custom_mode bits 16-23."""
        status = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
        self.mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                self.base_mode(), px4_custom_mode(self.main_mode), status)

    def send_telemetry(self, now):
        """ODOMETRY, ATTITUDE_QUATERNION and LOCAL_POSITION_NED of the true plant state."""
        state = np.asarray(self.plant.state, dtype=float)
        p, v, r, omega = state[0:3], state[3:6], state[6:10], state[10:13]
        position, q, velocity_body, rates = frames.odometry_to_ned_frd(
            p, r / np.linalg.norm(r), v, omega)
        time_boot_ms = int((now - self.started_s) * 1000.0) & 0xFFFFFFFF
        unknown = [float('nan')] + [0.0] * 20
        self.mav.odometry_send(int((now - self.started_s) * 1e6), mavlink2.MAV_FRAME_LOCAL_NED,
                               mavlink2.MAV_FRAME_BODY_FRD, *position.tolist(), q.tolist(),
                               *velocity_body.tolist(), *rates.tolist(), unknown, unknown)
        self.mav.attitude_quaternion_send(time_boot_ms, *q.tolist(), *rates.tolist())
        velocity_ned = frames.enu_to_ned(v)
        self.mav.local_position_ned_send(time_boot_ms, *position.tolist(),
                                         *velocity_ned.tolist())

    def send_status(self):
        """SYS_STATUS with a constant simulated battery."""
        self.mav.sys_status_send(0, 0, 0, 0, BATTERY_MV, -1, BATTERY_PCT, 0, 0, 0, 0, 0, 0)

    def step(self, now):
        """One loop iteration at monotonic time ``now`` (s)."""
        self.handle_messages(now)
        self.check_offboard_loss(now)
        self.check_rc_override(now)
        self.advance(now)
        reported = (self.armed, self.main_mode)
        if now >= self.next_heartbeat_s or reported != self.reported:
            self.send_heartbeat()  # 1 Hz, and at once on a mode or arming change
            self.reported = reported
            self.next_heartbeat_s = now + 1.0
        if now >= self.next_status_s:
            self.send_status()
            self.next_status_s = now + 1.0
        if now >= self.next_telemetry_s:
            self.send_telemetry(now)
            self.next_telemetry_s = max(self.next_telemetry_s + self.telemetry_period_s, now)

    def wait(self, timeout_s):
        """Sleep up to ``timeout_s``, waking early on incoming bytes."""
        try:
            select.select([self.conn.fd], [], [], max(timeout_s, 0.0))
        except (OSError, ValueError):
            time.sleep(max(timeout_s, 0.0))


def build_parser():
    """Command-line options of ``python -m dq_nmpc_ros.tools.px4_sim``."""
    parser = argparse.ArgumentParser(prog='python -m dq_nmpc_ros.tools.px4_sim',
                                     description='PX4-like MAVLink autopilot around the plant.')
    parser.add_argument('--url', default='udpout:127.0.0.1:14540',
                        help='MAVLink URL (udpout:H:P, udpin:H:P, tcp:H:P, serial:DEV:BAUD)')
    parser.add_argument('--vehicle', default='px4_1500g',
                        help='vehicle YAML file or shipped vehicle name')
    parser.add_argument('--sim-params', default='',
                        help='sim parameter file with a "sim: ros__parameters" block')
    parser.add_argument('--bridge-params', default='',
                        help='bridge parameter file (thrust map); default config/bridge.yaml')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='stop after this many seconds (0 = run until SIGINT/SIGTERM)')
    parser.add_argument('--telemetry-rate', type=float, default=50.0,
                        help='ODOMETRY/ATTITUDE_QUATERNION rate, 50-100 Hz')
    parser.add_argument('--offboard-loss-timeout', type=float, default=1.0,
                        help='COM_OF_LOSS_T: setpoint silence (s) that ends OFFBOARD')
    parser.add_argument('--rc-override-after', type=float, default=None, metavar='S',
                        help='simulate an RC override: S s after OFFBOARD is first granted, '
                             'switch to POSCTL (once)')
    parser.add_argument('--loop-rate', type=float, default=250.0,
                        help='simulation/IO loop rate (Hz)')
    parser.add_argument('--initial-position', type=float, nargs=3, default=(0.0, 0.0, 0.0),
                        metavar=('X', 'Y', 'Z'), help='start position, m world ENU')
    parser.add_argument('--system-id', type=int, default=1)
    parser.add_argument('--seed', type=int, default=0)
    return parser


def _check_args(args):
    if not 50.0 <= args.telemetry_rate <= 100.0:
        raise ValueError(f'--telemetry-rate must be in [50, 100] Hz, got {args.telemetry_rate}')
    if args.offboard_loss_timeout <= 0.0:
        raise ValueError(f'--offboard-loss-timeout must be positive, got '
                         f'{args.offboard_loss_timeout}')
    if args.loop_rate < args.telemetry_rate:
        raise ValueError(f'--loop-rate ({args.loop_rate}) must be >= --telemetry-rate')
    if args.rc_override_after is not None and not args.rc_override_after >= 0.0:
        raise ValueError(f'--rc-override-after must be >= 0, got {args.rc_override_after}')
    if args.duration < 0.0:
        raise ValueError(f'--duration must be >= 0, got {args.duration}')


def make_sim(args):
    """Build the :class:`Px4Sim` of parsed ``args``."""
    from dq_nmpc_ros.simulation import Plant, PlantConfig, hover_state

    _check_args(args)
    vehicle = load_vehicle(args.vehicle)
    plant_config = PlantConfig()
    if args.sim_params:
        plant_config = PlantConfig.from_yaml(args.sim_params, node='sim', section='plant')
    bridge_path = args.bridge_params or config_file('bridge.yaml')
    bridge = BridgeConfig.from_yaml(bridge_path, node='px4_bridge')
    plant = Plant(vehicle, plant_config, seed=args.seed)
    plant.reset(hover_state(args.initial_position))
    thrust_map = ThrustMap(bridge.thrust_map, vehicle.mass_kg, vehicle.gravity_m_s2)
    return Px4Sim(args.url, vehicle, plant, thrust_map, args.telemetry_rate,
                  args.offboard_loss_timeout, system_id=args.system_id,
                  stream_s=bridge.pre_offboard_stream_s,
                  rc_override_after_s=args.rc_override_after)


def main(argv=None):
    """Run the PX4-like simulator until ``--duration`` or SIGINT/SIGTERM; returns 0."""
    args = build_parser().parse_args(argv)
    try:
        sim = make_sim(args)
    except (ValueError, OSError) as error:
        print(f'px4_sim: {error}', file=sys.stderr)
        return 2
    stop = []

    def request_stop(signum, frame):
        stop.append(signum)

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    period = 1.0 / args.loop_rate
    start = time.monotonic()
    print(f'px4_sim: {args.url} system {args.system_id}, vehicle {sim.vehicle.name}',
          flush=True)
    try:
        while not stop:
            now = time.monotonic()
            if args.duration and now - start >= args.duration:
                break
            sim.step(now)
            sim.wait(now + period - time.monotonic())
    finally:
        sim.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


if __name__ == '__main__':
    sys.exit(main())
