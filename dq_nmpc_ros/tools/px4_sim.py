"""A PX4-like autopilot on MAVLink around the simulator's plant (a plain process, no ROS).

``python -m dq_nmpc_ros.tools.px4_sim --url udpout:127.0.0.1:14540 [--vehicle FILE]
[--params config/px4_sim.yaml] [--sim-params FILE] [--duration S] [--telemetry-rate HZ]``

It follows PX4's rules (PX4 main) where the offboard API meets them:

- HEARTBEAT at 1 Hz (and at once on a mode or arming change) as MAV_TYPE_QUADROTOR /
  MAV_AUTOPILOT_PX4, system 1 component 1, the PX4 main mode in ``custom_mode`` bits 16-23;
- COMMAND_LONG -> COMMAND_ACK (every copy, so retransmissions are answered):
  MAV_CMD_COMPONENT_ARM_DISARM (400) and MAV_CMD_DO_SET_MODE (176): POSCTL always, OFFBOARD
  when it is *available* as in PX4's ``offboardCheck.cpp``: an offboard setpoint arrived within
  ``COM_OF_LOSS_T`` (body rates need no estimate). There is no "stream first" rule: one
  setpoint, then OFFBOARD, then arm works, as PX4's offboard examples do. A refused mode or
  arming is MAV_RESULT_TEMPORARILY_REJECTED (PX4's commander), anything else UNSUPPORTED.
  ``command_script`` makes it answer IN_PROGRESS / TEMPORARILY_REJECTED / nothing for tests;
- SET_ATTITUDE_TARGET with ``type_mask`` 128 (body rates FRD, normalized thrust) drives the
  plant in OFFBOARD through px4_sim's own motors (:mod:`~dq_nmpc_ros.simulation.px4_thrust`,
  PX4's THR_MDL_FAC curve), not through the bridge's thrust map;
- ODOMETRY from the companion goes through EKF2's external-vision checks and fusion
  (:mod:`~dq_nmpc_ros.simulation.px4_vision`); the telemetry (ODOMETRY LOCAL_NED/BODY_FRD,
  ATTITUDE_QUATERNION, LOCAL_POSITION_NED at the telemetry rate, SYS_STATUS at 1 Hz) reports
  the *estimate*, and the position hold flies on it;
- TIMESYNC: every request is answered with px4_sim's boot clock, and px4_sim sends its own
  requests; its converged estimate turns ODOMETRY ``time_usec`` (the companion's clock) into
  its own, else the receipt time is used (PX4's ``sync_stamp``);
- NAMED_VALUE_INT / NAMED_VALUE_FLOAT at ``status_rate_hz``: EV rejections, TIMESYNC and
  command counters (:data:`~dq_nmpc_ros.tools.px4_sim_telemetry.NAMED_STATUS`); the same
  status is printed as one JSON line at exit;
- COM_OF_LOSS_T failsafe: no setpoint for ``com_of_loss_t`` in OFFBOARD -> POSCTL hold and a
  STATUSTEXT; ``--rc-override-after S`` simulates the pilot's mode switch once.

Disarmed, the plant is frozen (there is no ground model). Armed outside OFFBOARD, a small PD
position/attitude hold keeps it where it was.
"""

import json
import select
import signal
import sys
import time

import numpy as np

from dq_nmpc_ros.algebra import quat_from_matrix, rotate, rotation_between, yaw_of
from dq_nmpc_ros.mavlink import frames
from dq_nmpc_ros.mavlink.commands import PX4_MAIN_MODE_OFFBOARD, PX4_MAIN_MODE_POSCTL
from dq_nmpc_ros.mavlink.connection import mavlink2, open_connection, read_messages
from dq_nmpc_ros.mavlink.timesync import TimesyncEstimator, timesync_answer
from dq_nmpc_ros.simulation.px4_thrust import Px4Thrust
from dq_nmpc_ros.simulation.px4_vision import VisionFusion, VisionSample
from dq_nmpc_ros.tools.px4_sim_config import (
    Px4SimConfig, build_parser, config_from_args, parse_command_script,
)
from dq_nmpc_ros.tools.px4_sim_telemetry import Px4Telemetry
from dq_nmpc_ros.vehicles import load_vehicle

#: Bits of SET_ATTITUDE_TARGET.type_mask that make a setpoint unusable here.
_IGNORED_RATES_OR_THRUST = (mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                            | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                            | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
                            | mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
_TYPE_MASK_ATTITUDE_IGNORE = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
#: Position-hold gains: position (1/s²), velocity (1/s), attitude (rad/s per rad).
HOLD_KP, HOLD_KD, HOLD_K_ATTITUDE = 4.0, 4.0, 6.0
#: Position hold tilt limit (rad).
HOLD_MAX_TILT_RAD = 0.5
#: A scripted IN_PROGRESS command completes this long after its first ACK (s).
IN_PROGRESS_DELAY_S = 0.3


def hold_command(state, hold_position, hold_yaw, mass_kg, gravity_m_s2, rate_limits):
    """Position + yaw hold: state (13,) ENU/FLU -> (body rates (3,) rad/s FLU, thrust N).

    A PD law on position gives the desired acceleration; the thrust direction follows it
    (tilt limited), the yaw is held, and the rate command is proportional to the attitude
    error (body rotation vector).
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


class Px4Sim(Px4Telemetry):
    """PX4's MAVLink behaviour around a :class:`dq_nmpc_ros.simulation.plant.Plant`.

    ``Px4Sim(url, vehicle, plant, config=Px4SimConfig(), system_id=1, component_id=1,
    rc_override_after_s=None, clock=time.monotonic)``; :meth:`step` runs one loop iteration
    at ``now`` (s of ``clock``). px4_sim's boot clock starts at construction.
    """

    def __init__(self, url, vehicle, plant, config=None, system_id=1, component_id=1,
                 rc_override_after_s=None, clock=time.monotonic):
        self.config = config = config if config is not None else Px4SimConfig()
        self.vehicle = vehicle
        self.plant = plant
        self.clock = clock
        self.thrust = Px4Thrust(config.thrust, vehicle.mass_kg, vehicle.gravity_m_s2)
        self.vision = VisionFusion(config.ev)
        self.timesync = TimesyncEstimator(config.timesync)
        self.script = parse_command_script(config.command_script)
        self.system_id = system_id
        self.conn = open_connection(url, system_id, component_id)
        self.mav = self.conn.mav
        self.armed = False
        self.main_mode = PX4_MAIN_MODE_POSCTL
        self.last_setpoint_s = None
        self.setpoint = None  # (rates FLU (3,), thrust N)
        self.started_s = self.clock()
        self.hold_position = np.zeros(3)
        self.hold_yaw = 0.0
        self.capture_hold()
        self.last_advance_s = None
        self.unsimulated_s = 0.0
        self.counts = {'setpoints_ignored': 0, 'commands_received': 0, 'max_confirmation': 0,
                       'commands_unanswered': 0, 'malformed': 0}
        self.delayed = []  # (due s, COMMAND_LONG) of scripted IN_PROGRESS commands
        self.rc_override_after_s = rc_override_after_s
        self.rc_override_at_s = None  # time of the pending override
        self.init_output()

    def close(self):
        """Close the port."""
        self.conn.close()

    def boot_ns(self, now=None):
        """px4_sim's boot clock (int ns since start) at ``now`` (default: the clock now)."""
        now = self.clock() if now is None else now
        return int((now - self.started_s) * 1e9)

    # -- MAVLink in --------------------------------------------------------------------------

    def handle_messages(self, now):
        """Read and handle every pending message."""
        try:
            messages = read_messages(self.conn)
        except OSError:
            return
        for msg in messages:
            try:
                self.handle(msg, now)
            except (TypeError, ValueError, OverflowError):  # a bad field never stops px4_sim
                self.counts['malformed'] += 1

    def handle(self, msg, now):
        """Dispatch one parsed message."""
        kind = msg.get_type()
        targeted = getattr(msg, 'target_system', 0) in (0, self.system_id)
        if kind == 'COMMAND_LONG' and targeted:
            self.on_command(msg, now)
        elif kind == 'SET_ATTITUDE_TARGET' and targeted:
            self.on_setpoint(msg, now)
        elif kind == 'TIMESYNC':
            self.on_timesync(msg)
        elif kind == 'ODOMETRY':
            self.on_odometry(msg)
        elif kind == 'BAD_DATA':
            self.counts['malformed'] += 1

    def on_setpoint(self, msg, now):
        """Rates + thrust setpoint (type_mask 128): the offboard signal; others ignored.

        As PX4's receiver, a message with any non-finite field (q included) is dropped. px4_sim
        flies body rates only: attitude setpoints (which PX4 would fly) are ignored and counted.
        """
        values = list(msg.q) + [msg.thrust, msg.body_roll_rate, msg.body_pitch_rate,
                                msg.body_yaw_rate]
        if not msg.type_mask & _TYPE_MASK_ATTITUDE_IGNORE or \
                msg.type_mask & _IGNORED_RATES_OR_THRUST or \
                not all(np.isfinite(values)):
            self.counts['setpoints_ignored'] += 1
            return
        try:
            rates_flu = frames.frd_to_flu(np.array(
                [msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], dtype=float))
            thrust_n = self.thrust.to_newtons(msg.thrust)
        except ValueError:
            self.counts['setpoints_ignored'] += 1
            return
        self.setpoint = (rates_flu, thrust_n)
        self.last_setpoint_s = now

    def on_timesync(self, msg):
        """Answer a request with the boot clock; use an answer to our own request."""
        now_ns = self.boot_ns()
        answer = timesync_answer(msg.tc1, msg.ts1, now_ns)
        if answer is not None:
            self.mav.timesync_send(*answer)
        else:
            self.timesync.on_answer(msg.tc1, msg.ts1, now_ns)

    def on_odometry(self, msg):
        """Companion ODOMETRY -> EKF2's EV checks (stamp through PX4's sync_stamp)."""
        local_ns = self.timesync.sync_stamp(int(msg.time_usec) * 1000, self.boot_ns())
        self.vision.submit(VisionSample(
            local_ns * 1e-9, msg.frame_id, msg.child_frame_id, msg.estimator_type,
            msg.quality, (msg.x, msg.y, msg.z), tuple(msg.q), (msg.vx, msg.vy, msg.vz),
            tuple(msg.pose_covariance), tuple(msg.velocity_covariance)))

    def on_command(self, msg, now):
        """COMMAND_LONG -> (scripted answer or) state change and COMMAND_ACK."""
        self.counts['commands_received'] += 1
        self.counts['max_confirmation'] = max(self.counts['max_confirmation'],
                                              int(msg.confirmation))
        answers = self.script.get(msg.command)
        if answers:
            answer = answers.pop(0)
            if answer == 'DROP':
                self.counts['commands_unanswered'] += 1
                return
            if answer == 'IN_PROGRESS':
                self.ack(msg, mavlink2.MAV_RESULT_IN_PROGRESS, progress=50)
                self.delayed.append((now + IN_PROGRESS_DELAY_S, msg))
                return
            if answer != 'ACCEPTED':
                self.ack(msg, getattr(mavlink2, f'MAV_RESULT_{answer}'))
                return
        self.ack(msg, self.execute(msg, now))

    def ack(self, msg, result, progress=0):
        """COMMAND_ACK of ``msg`` to its sender."""
        self.mav.command_ack_send(msg.command, result, progress, 0, msg.get_srcSystem(),
                                  msg.get_srcComponent())

    def run_delayed(self, now):
        """Finish scripted IN_PROGRESS commands that are due."""
        due = [item for item in self.delayed if item[0] <= now]
        self.delayed = [item for item in self.delayed if item[0] > now]
        for _, msg in due:
            self.ack(msg, self.execute(msg, now))

    def offboard_available(self, now):
        """PX4's offboardCheck: a (body-rate) setpoint within COM_OF_LOSS_T."""
        last = self.last_setpoint_s
        return last is not None and now - last < self.config.com_of_loss_t

    def execute(self, msg, now):
        """Carry out a COMMAND_LONG -> MAV_RESULT."""
        if msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = int(round(msg.param1))
            if arm not in (0, 1):
                return mavlink2.MAV_RESULT_UNSUPPORTED
            if arm and self.main_mode == PX4_MAIN_MODE_OFFBOARD and \
                    not self.offboard_available(now):
                self.statustext(mavlink2.MAV_SEVERITY_CRITICAL,
                                'Arming denied: offboard signal lost')
                return mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
            if arm and not self.armed:
                self.capture_hold()
                self.last_advance_s = now
            self.armed = bool(arm)
            return mavlink2.MAV_RESULT_ACCEPTED
        if msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
            if not int(msg.param1) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return mavlink2.MAV_RESULT_UNSUPPORTED
            mode = int(msg.param2)
            if mode == PX4_MAIN_MODE_OFFBOARD:
                if not self.offboard_available(now):
                    self.statustext(mavlink2.MAV_SEVERITY_CRITICAL,
                                    'Switching to Offboard is currently not available')
                    return mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
                if self.main_mode != mode and self.rc_override_after_s is not None:
                    self.rc_override_at_s = now + self.rc_override_after_s
                    self.rc_override_after_s = None  # once
                self.main_mode = mode
                return mavlink2.MAV_RESULT_ACCEPTED
            if mode == PX4_MAIN_MODE_POSCTL:
                if self.main_mode != mode:
                    self.capture_hold()
                self.main_mode = mode
                return mavlink2.MAV_RESULT_ACCEPTED
        return mavlink2.MAV_RESULT_UNSUPPORTED

    # -- behaviour ---------------------------------------------------------------------------

    def estimate(self):
        """EKF2's estimate (13,) ENU/FLU: the true state through the EV offsets."""
        state = np.array(self.plant.state, dtype=float)
        state[6:10] = state[6:10] / np.linalg.norm(state[6:10])
        return self.vision.estimate(state)

    def capture_hold(self):
        """Hold the estimated position and heading."""
        estimate = self.estimate()
        self.hold_position = estimate[0:3].copy()
        self.hold_yaw = yaw_of(estimate[6:10])

    def statustext(self, severity, text):
        """Send a STATUSTEXT (at most 50 characters)."""
        self.mav.statustext_send(severity, text[:50].encode())

    def check_offboard_loss(self, now):
        """COM_OF_LOSS_T: no setpoint for the timeout in OFFBOARD -> POSCTL hold."""
        if self.main_mode != PX4_MAIN_MODE_OFFBOARD or self.offboard_available(now):
            return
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
            rates, thrust = hold_command(self.estimate(), self.hold_position, self.hold_yaw,
                                         self.vehicle.mass_kg, self.vehicle.gravity_m_s2,
                                         self.vehicle.body_rate_max_rad_s)
        self.plant.command_rates_thrust(np.asarray(rates, dtype=float), float(thrust))

    def advance(self, now):
        """Integrate the plant up to ``now`` (armed only; at most 50 ms per call); fuse EV."""
        boot_s = self.boot_ns(now) * 1e-9
        self.vision.record_truth(boot_s, self.plant.state)
        self.vision.update(boot_s)
        if not self.armed or self.last_advance_s is None:
            self.last_advance_s = now
            return
        self.unsimulated_s += max(min(now - self.last_advance_s, 0.05), 0.0)
        self.last_advance_s = now
        steps = int(self.unsimulated_s / self.plant.dt)
        if steps > 0:
            self.command_plant()
            self.plant.advance(steps * self.plant.dt)
            self.unsimulated_s -= steps * self.plant.dt

    def step(self, now):
        """One loop iteration at ``now`` (s of the clock)."""
        self.handle_messages(now)
        self.run_delayed(now)
        self.check_offboard_loss(now)
        self.check_rc_override(now)
        self.advance(now)
        self.send_due(now)

    def wait(self, timeout_s):
        """Sleep up to ``timeout_s``, waking early on incoming bytes."""
        try:
            select.select([self.conn.fd], [], [], max(timeout_s, 0.0))
        except (OSError, ValueError):
            time.sleep(max(timeout_s, 0.0))


def make_sim(args):
    """Build the :class:`Px4Sim` of parsed ``args`` (ValueError for bad values)."""
    from dq_nmpc_ros.simulation import Plant, PlantConfig, hover_state

    config = config_from_args(args)
    vehicle = load_vehicle(args.vehicle)
    plant_config = PlantConfig()
    if args.sim_params:
        plant_config = PlantConfig.from_yaml(args.sim_params, node='sim', section='plant')
    plant = Plant(vehicle, plant_config, seed=args.seed)
    plant.reset(hover_state(args.initial_position))
    return Px4Sim(args.url, vehicle, plant, config, system_id=args.system_id,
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
        print(f'px4_sim status: {json.dumps(sim.status())}', flush=True)
        sim.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


if __name__ == '__main__':
    sys.exit(main())
