"""A PX4-like autopilot on MAVLink around the simulator's plant (a plain process, no ROS).

``python -m dq_nmpc_ros.tools.px4_sim --url udpout:127.0.0.1:14540 [--vehicle FILE]
[--params config/px4_sim.yaml] [--sim-params FILE] [--duration S] [--telemetry-rate HZ]``

It follows PX4's rules (PX4 main) where the offboard API meets them:

- HEARTBEAT at 1 Hz (and at once on a mode or arming change) as MAV_TYPE_QUADROTOR /
  MAV_AUTOPILOT_PX4, system 1 component 1, the PX4 main mode in ``custom_mode`` bits 16-23;
- COMMAND_LONG -> COMMAND_ACK (every copy, so retransmissions are answered):
  MAV_CMD_COMPONENT_ARM_DISARM (400), MAV_CMD_DO_SET_MODE (176: POSCTL, OFFBOARD when it is
  *available* as in PX4's ``offboardCheck.cpp``, AUTO.LOITER / TAKEOFF / LAND),
  MAV_CMD_NAV_TAKEOFF (22) and MAV_CMD_NAV_LAND (21), with PX4's commander rules
  (:mod:`~dq_nmpc_ros.tools.px4_sim_commander`: a disarm in the air is refused unless forced,
  auto-disarm COM_DISARM_LAND / COM_DISARM_PRFLT). There is no "stream first" rule: one
  setpoint, then OFFBOARD, then arm works, as PX4's offboard examples do. A refused mode or
  arming is MAV_RESULT_TEMPORARILY_REJECTED (PX4's commander), anything else UNSUPPORTED.
  ``command_script`` makes it answer IN_PROGRESS / TEMPORARILY_REJECTED / nothing for tests;
- the modes fly as PX4's navigator and position controller would
  (:mod:`~dq_nmpc_ros.tools.px4_sim_navigator`); EXTENDED_SYS_STATE carries the land
  detector's landed state (:class:`~dq_nmpc_ros.mission.land_detector.LandDetector` on the
  normalized thrust);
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

The plant always has a floor (``ground`` of the sim parameters, forced on). It runs also
while disarmed (motors stopped: a vehicle on the floor rests, one in the air falls), except
that a start above the floor is held there until the first arm (as by a hand: today's tests
and flight tool start in the air) and released in flight then, as PX4 after an in-air
restart.
"""

import json
import select
import signal
import sys
import time

import numpy as np

from dq_nmpc_ros.mavlink import frames
from dq_nmpc_ros.mavlink.commands import PX4_MAIN_MODE_POSCTL
from dq_nmpc_ros.mavlink.connection import mavlink2, open_connection, read_messages
from dq_nmpc_ros.mavlink.timesync import TimesyncEstimator, timesync_answer
from dq_nmpc_ros.simulation.px4_thrust import Px4Thrust
from dq_nmpc_ros.simulation.px4_vision import VisionFusion, VisionSample
from dq_nmpc_ros.tools.px4_sim_commander import Px4Commander
from dq_nmpc_ros.tools.px4_sim_config import (
    Px4SimConfig, build_parser, config_from_args, parse_command_script,
)
from dq_nmpc_ros.tools.px4_sim_navigator import Px4Navigator
from dq_nmpc_ros.tools.px4_sim_telemetry import Px4Telemetry
from dq_nmpc_ros.vehicles import load_vehicle

#: Bits of SET_ATTITUDE_TARGET.type_mask that make a setpoint unusable here.
_IGNORED_RATES_OR_THRUST = (mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                            | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                            | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
                            | mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
_TYPE_MASK_ATTITUDE_IGNORE = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
#: A scripted IN_PROGRESS command completes this long after its first ACK (s).
IN_PROGRESS_DELAY_S = 0.3


class Px4Sim(Px4Commander, Px4Navigator, Px4Telemetry):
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
        self.main_mode, self.sub_mode = PX4_MAIN_MODE_POSCTL, 0
        self.last_setpoint_s = None
        self.setpoint = None  # (rates FLU (3,), thrust N, normalized thrust)
        self.started_s = self.clock()
        self.held = not plant.on_ground  # a start in the air: held until the first arm
        self.init_commander()
        self.init_navigator()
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
        self.setpoint = (rates_flu, thrust_n, float(msg.thrust))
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

    # -- behaviour ---------------------------------------------------------------------------

    def estimate(self):
        """EKF2's estimate (13,) ENU/FLU: the true state through the EV offsets."""
        state = np.array(self.plant.state, dtype=float)
        state[6:10] = state[6:10] / np.linalg.norm(state[6:10])
        return self.vision.estimate(state)

    def statustext(self, severity, text):
        """Send a STATUSTEXT (at most 50 characters)."""
        self.mav.statustext_send(severity, text[:50].encode())

    def advance(self, now):
        """Integrate the plant up to ``now`` (at most 50 ms per call; held: not); fuse EV.

        Motors run while armed; disarmed they are stopped.
        """
        boot_s = self.boot_ns(now) * 1e-9
        self.vision.record_truth(boot_s, self.plant.state)
        self.vision.update(boot_s)
        if self.held or self.last_advance_s is None:
            self.last_advance_s = now
            return
        self.unsimulated_s += max(min(now - self.last_advance_s, 0.05), 0.0)
        self.last_advance_s = now
        steps = int(self.unsimulated_s / self.plant.dt)
        if steps > 0:
            self.plant.set_motors(self.armed)
            if self.armed:
                self.command_plant(now, steps * self.plant.dt)
            self.plant.advance(steps * self.plant.dt)
            self.unsimulated_s -= steps * self.plant.dt

    def step(self, now):
        """One loop iteration at ``now`` (s of the clock)."""
        self.handle_messages(now)
        self.run_delayed(now)
        self.check_offboard_loss(now)
        self.check_rc_override(now)
        self.advance(now)
        self.update_commander(now)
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
    # px4_sim always has a floor (the sim file's ground block gives its height).
    plant_config = plant_config.replace(**{'ground.enabled': True})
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
