"""MAVLink 2 link to a PX4 autopilot, on pymavlink, with no ROS and no threads.

:class:`MavlinkLink` is the companion-computer end of the link. Everything is
driven by the caller: :meth:`MavlinkLink.poll` reads every pending byte,
updates the vehicle state and telemetry and sends the 1 Hz companion heartbeat
when due (:meth:`MavlinkLink.tick`). Frames: the public API speaks ROS frames
(world ENU, body FLU, scalar-first quaternions body -> world); the conversion
to PX4's NED/FRD happens in :mod:`dq_nmpc_ros.mavlink.frames` only. Transport, signing,
telemetry types and the command protocol live in their own modules next to this one.
"""

import collections
import math
import select
import time

from dq_nmpc_ros.algebra import as_finite_vector
from dq_nmpc_ros.mavlink import frames
from dq_nmpc_ros.mavlink.commands import (
    ARM_FORCE_MAGIC, PX4_MAIN_MODE_OFFBOARD, TYPE_MASK_RATES_THRUST, CommandResult,
    CommandSender, PendingCommand, px4_main_mode, px4_sub_mode,
)
from dq_nmpc_ros.mavlink.config import BridgeConfig
from dq_nmpc_ros.mavlink.connection import mavlink2, open_connection, read_messages
from dq_nmpc_ros.mavlink.signing import load_signing_key, refuse_unsigned
from dq_nmpc_ros.mavlink.timesync import TimesyncEstimator, timesync_answer
from dq_nmpc_ros.mavlink.telemetry import (
    LANDED_STATE_NAMES, STATE_FIELDS, STREAM_MIN_RATE_HZ, Attitude, Battery, LinkCounters,
    LocalPosition, Odometry, SetpointStream, StatusText, VehicleState, state_fields_finite,
    unit_or_none,
)

_UINT16_MAX = 65535


class MavlinkLink:
    """Companion-computer end of a MAVLink 2 link to a PX4 autopilot.

    ``MavlinkLink(config: BridgeConfig, clock=time.monotonic, time_base_ns=time.time_ns)``.
    Not thread-safe: call every method from one thread. ``clock`` returns seconds (timeouts,
    rates); tests may pass their own. ``time_base_ns`` (int ns) is the clock the link answers
    TIMESYNC requests with, so it is the time base the autopilot converts ODOMETRY
    ``time_usec`` from: stamp ODOMETRY in it (the bridge passes its ROS clock). Use as a
    context manager or call :meth:`close`.

    TIMESYNC runs both ways (:mod:`~dq_nmpc_ros.mavlink.timesync`): requests from the
    autopilot are answered at once; our own requests at ``timesync.rate_hz`` feed
    :attr:`timesync`, whose offset is ``time_base - autopilot boot clock``.
    NAMED_VALUE_INT / NAMED_VALUE_FLOAT from the autopilot land in :attr:`named_values`
    (name -> value).
    """

    def __init__(self, config=None, clock=time.monotonic, time_base_ns=time.time_ns):
        self.config = config if config is not None else BridgeConfig()
        self.clock = clock
        self.time_base_ns = time_base_ns
        self.timesync = TimesyncEstimator(self.config.timesync)
        self.named_values = {}
        self.commands = CommandSender(self.config, self._transmit_command)
        self.connection = open_connection(self.config.url, self.config.source_system,
                                          self.config.source_component)
        self.mav = self.connection.mav
        self.state = VehicleState()
        self.counters = LinkCounters()
        self.attitude = None
        self.local_position = None
        self.odometry = None
        self.battery = None
        self.statustexts = collections.deque(maxlen=self.config.statustext_history)
        self.stream = SetpointStream()
        self._started_s = self.clock()
        self._next_heartbeat_s = self._started_s
        self._next_timesync_s = self._started_s
        self._closed = False
        if self.config.signing_key_file:
            self.setup_signing(load_signing_key(self.config.signing_key_file))

    # -- lifecycle -------------------------------------------------------------------------

    def close(self):
        """Close the port (idempotent)."""
        if not self._closed:
            self._closed = True
            self.connection.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def fileno(self):
        """The port's file descriptor (for select), or None."""
        return self.connection.fd

    # -- signing -----------------------------------------------------------------------------

    def setup_signing(self, key, sign_outgoing=True, allow_unsigned_callback=refuse_unsigned,
                      link_id=0):
        """Turn on MAVLink 2 signing with a 32-byte ``key``.

        By default outgoing messages are signed and every unsigned or wrongly
        signed incoming message is refused and counted.
        """
        key = bytes(key)
        if len(key) != 32:
            raise ValueError(f'signing key must be 32 bytes, got {len(key)}')
        self.connection.setup_signing(key, sign_outgoing=sign_outgoing,
                                      allow_unsigned_callback=allow_unsigned_callback,
                                      link_id=link_id)

    # -- receiving ---------------------------------------------------------------------------

    def poll(self, now=None):
        """Read and handle every pending message, then :meth:`tick`; never raises on bad input.

        Returns the list of ``(message type, parsed value)`` handled, e.g.
        ``('ATTITUDE_QUATERNION', Attitude)``, ``('HEARTBEAT', VehicleState)``.
        """
        events = []
        try:
            messages = read_messages(self.connection)
        except Exception:  # noqa: BLE001 - a port error must not escape poll()
            self.counters.io_errors += 1
            messages = []
        now = self.clock() if now is None else now
        for msg in messages:
            try:
                event = self._handle(msg, now)
            except Exception:  # noqa: BLE001 - a malformed field must not escape poll()
                self.counters.malformed += 1
                continue
            if event is not None:
                events.append(event)
        self._update_signing_counters()
        self.tick(now)
        return events

    def _update_signing_counters(self):
        signing = self.mav.signing
        self.counters.bad_signature = signing.badsig_count
        self.counters.unsigned_rejected = signing.reject_count

    def _handle(self, msg, now):
        msg_type = msg.get_type()
        if msg_type == 'BAD_DATA':
            if 'signature' not in str(getattr(msg, 'reason', '')).lower():
                self.counters.malformed += 1
            return None
        if msg.get_srcSystem() != self.config.target_system:
            self.counters.unexpected_system += 1
            return None
        self.counters.received += 1
        handler = self._HANDLERS.get(msg_type)
        if handler is None:
            return None
        fields = STATE_FIELDS.get(msg_type)
        if fields and not state_fields_finite(msg, fields):
            self.counters.malformed += 1  # NaN/inf telemetry must never become a ROS state
            return None
        value = handler(self, msg, now)
        return None if value is None else (msg_type, value)

    def _on_heartbeat(self, msg, now):
        if msg.get_srcComponent() != self.config.target_component:
            return None
        if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
            return None
        state = self.state
        state.heartbeat_count += 1
        state.last_heartbeat_s = now
        state.base_mode = msg.base_mode
        state.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        state.custom_mode = msg.custom_mode
        state.main_mode = px4_main_mode(msg.custom_mode)
        state.sub_mode = px4_sub_mode(msg.custom_mode)
        state.system_status = msg.system_status
        state.autopilot = msg.autopilot
        state.vehicle_type = msg.type
        state.connected = True
        state.link_lost = False
        return state

    def _on_extended_sys_state(self, msg, now):
        """EXTENDED_SYS_STATE -> ``state.landed_state`` (an out-of-range value is malformed)."""
        if msg.landed_state not in LANDED_STATE_NAMES:
            self.counters.malformed += 1
            return None
        self.state.landed_state = int(msg.landed_state)
        return self.state

    def _on_command_ack(self, msg, now):
        return self.commands.on_ack(msg.command, msg.result, msg.progress, now)

    def _on_timesync(self, msg, now):
        """Answer the autopilot's request; feed an answer to ours to the estimator."""
        now_ns = self.time_base_ns()
        answer = timesync_answer(msg.tc1, msg.ts1, now_ns)
        if answer is not None:
            self.mav.timesync_send(*answer)
            self.counters.timesync_answered += 1
            return None
        return self.timesync if self.timesync.on_answer(msg.tc1, msg.ts1, now_ns) else None

    def _on_named_value(self, msg, now):
        name = msg.name
        if isinstance(name, (bytes, bytearray)):
            name = name.decode('ascii', errors='replace')
        self.named_values[name.rstrip('\x00')] = msg.value
        return None

    def _on_attitude_quaternion(self, msg, now):
        q = unit_or_none([msg.q1, msg.q2, msg.q3, msg.q4])
        if q is None:
            self.counters.malformed += 1
            return None
        self.attitude = Attitude(
            frames.quat_ned_frd_to_enu_flu(q),
            frames.frd_to_flu([msg.rollspeed, msg.pitchspeed, msg.yawspeed]),
            msg.time_boot_ms, now)
        return self.attitude

    def _on_local_position_ned(self, msg, now):
        self.local_position = LocalPosition(frames.ned_to_enu([msg.x, msg.y, msg.z]),
                                            frames.ned_to_enu([msg.vx, msg.vy, msg.vz]),
                                            msg.time_boot_ms, now)
        return self.local_position

    def _on_odometry(self, msg, now):
        q_ned_frd = unit_or_none(msg.q)
        if q_ned_frd is None:
            self.counters.malformed += 1
            return None
        in_body = msg.child_frame_id in (mavlink2.MAV_FRAME_BODY_FRD, mavlink2.MAV_FRAME_BODY_NED)
        position, q, velocity, rates = frames.odometry_to_enu_flu(
            [msg.x, msg.y, msg.z], q_ned_frd, [msg.vx, msg.vy, msg.vz],
            [msg.rollspeed, msg.pitchspeed, msg.yawspeed], velocity_in_body=in_body)
        self.odometry = Odometry(position, q, velocity, rates, msg.time_usec,
                                 msg.estimator_type, now)
        return self.odometry

    def _on_sys_status(self, msg, now):
        voltage = None if msg.voltage_battery == _UINT16_MAX else msg.voltage_battery / 1000.0
        remaining = None if msg.battery_remaining < 0 else float(msg.battery_remaining)
        self.battery = Battery(voltage, remaining, now)
        return self.battery

    def _on_statustext(self, msg, now):
        text = msg.text
        if isinstance(text, (bytes, bytearray)):
            text = text.decode('utf-8', errors='replace')
        status = StatusText(msg.severity, text.rstrip('\x00'), now)
        self.statustexts.append(status)
        return status

    _HANDLERS = {
        'HEARTBEAT': _on_heartbeat,
        'EXTENDED_SYS_STATE': _on_extended_sys_state,
        'COMMAND_ACK': _on_command_ack,
        'ATTITUDE_QUATERNION': _on_attitude_quaternion,
        'LOCAL_POSITION_NED': _on_local_position_ned,
        'ODOMETRY': _on_odometry,
        'SYS_STATUS': _on_sys_status,
        'STATUSTEXT': _on_statustext,
        'TIMESYNC': _on_timesync,
        'NAMED_VALUE_INT': _on_named_value,
        'NAMED_VALUE_FLOAT': _on_named_value,
    }

    # -- periodic work -----------------------------------------------------------------------

    def tick(self, now=None):
        """Heartbeat and TIMESYNC requests when due, link loss, the command protocol."""
        now = self.clock() if now is None else now
        if now >= self._next_heartbeat_s:
            self.send_heartbeat()
            period = 1.0 / self.config.heartbeat_rate_hz
            self._next_heartbeat_s = max(self._next_heartbeat_s + period, now)
        last = self.state.last_heartbeat_s
        if last is not None:
            alive = now - last <= self.config.link_loss_timeout_s
            self.state.connected = alive
            self.state.link_lost = not alive
        rate = self.config.timesync.rate_hz
        if rate > 0.0 and now >= self._next_timesync_s:
            self.mav.timesync_send(0, self.timesync.request(self.time_base_ns()))
            self._next_timesync_s = max(self._next_timesync_s + 1.0 / rate, now)
        self.commands.tick(now)

    # -- sending -----------------------------------------------------------------------------

    def _time_boot_ms(self):
        return int((self.clock() - self._started_s) * 1000.0) & 0xFFFFFFFF

    def send_heartbeat(self):
        """Send our HEARTBEAT: MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, ACTIVE."""
        self.mav.heartbeat_send(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                                mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                mavlink2.MAV_STATE_ACTIVE)
        self.counters.heartbeats_sent += 1

    def send_rates_thrust(self, body_rates_flu, thrust_normalized, now=None):
        """Send SET_ATTITUDE_TARGET with body rates (3,) rad/s FLU and thrust in [0, 1].

        ``type_mask`` 128 (attitude ignored, ``q = [1, 0, 0, 0]``); rates are
        converted to FRD. Counts towards the OFFBOARD setpoint stream. Raises
        ValueError for non-finite rates or thrust outside [0, 1].
        """
        rates_frd = frames.flu_to_frd(as_finite_vector(body_rates_flu, 3, 'body_rates_flu'))
        thrust = float(thrust_normalized)
        if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            raise ValueError(f'thrust_normalized must be in [0, 1], got {thrust_normalized!r}')
        self.mav.set_attitude_target_send(
            self._time_boot_ms(), self.config.target_system, self.config.target_component,
            TYPE_MASK_RATES_THRUST, [1.0, 0.0, 0.0, 0.0],
            float(rates_frd[0]), float(rates_frd[1]), float(rates_frd[2]), thrust)
        self.counters.setpoints_sent += 1
        self.stream.record(self.clock() if now is None else now)

    def send_odometry(self, position_enu, quaternion_enu_flu, velocity_world_enu,
                      body_rates_flu, time_usec, pose_covariance=None,
                      velocity_covariance=None, reset_counter=0, quality=0):
        """Send ODOMETRY (331) for EKF2 vision fusion, converted to NED/FRD.

        Position (3,) m world ENU, quaternion (4,) body FLU -> world ENU,
        velocity (3,) m/s world ENU, body rates (3,) rad/s FLU, ``time_usec``
        int µs in :attr:`time_base_ns`'s clock (the autopilot converts it with its own
        TIMESYNC estimate). Sent with ``frame_id`` MAV_FRAME_LOCAL_NED, ``child_frame_id``
        MAV_FRAME_BODY_FRD and ``estimator_type`` VISION: per the MAVLink spec the
        twist is in the child frame, so the velocity is sent in **body FRD**.
        Covariances (21,) upper-triangular; default unknown (first element NaN).
        """
        position_ned, q_ned_frd, velocity_body_frd, rates_frd = frames.odometry_to_ned_frd(
            position_enu, quaternion_enu_flu, velocity_world_enu, body_rates_flu)
        unknown = [math.nan] + [0.0] * 20
        pose_cov = unknown if pose_covariance is None else \
            as_finite_vector(pose_covariance, 21, 'pose_covariance').tolist()
        vel_cov = unknown if velocity_covariance is None else \
            as_finite_vector(velocity_covariance, 21, 'velocity_covariance').tolist()
        time_usec = int(time_usec)
        if time_usec < 0:
            raise ValueError(f'time_usec must be >= 0, got {time_usec}')
        self.mav.odometry_send(
            time_usec, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD,
            *[float(v) for v in position_ned], [float(v) for v in q_ned_frd],
            *[float(v) for v in velocity_body_frd], *[float(v) for v in rates_frd],
            pose_cov, vel_cov, int(reset_counter) & 0xFF, mavlink2.MAV_ESTIMATOR_TYPE_VISION,
            int(quality))
        self.counters.odometry_sent += 1

    # -- commands ----------------------------------------------------------------------------

    def send_command(self, command, params=(), wait=True, timeout_s=None):
        """Send COMMAND_LONG ``command`` with up to 7 ``params`` by the command protocol.

        Retransmitted (confirmation + 1) every ``timeout_s`` (default
        ``command_ack_timeout_s``) without an ACK, IN_PROGRESS and TEMPORARILY_REJECTED
        handled as :class:`~dq_nmpc_ros.mavlink.commands.CommandSender` describes.
        ``wait=True``: block (polling the link) until done, return a :class:`CommandResult`.
        ``wait=False``: return a :class:`PendingCommand` that later :meth:`poll` calls
        complete. A new command with the same id supersedes a pending one.
        """
        params = [float(p) for p in params] + [0.0] * (7 - len(params))
        if len(params) != 7 or not all(math.isfinite(p) for p in params):
            raise ValueError(f'COMMAND_LONG needs up to 7 finite params, got {params}')
        pending = self.commands.start(command, params, self.clock(), timeout_s)
        if not wait:
            return pending
        return self.wait_for(pending)

    def _transmit_command(self, command, confirmation, params):
        self.mav.command_long_send(self.config.target_system, self.config.target_component,
                                   command, confirmation, *params)
        if confirmation:
            self.counters.commands_retransmitted += 1
        else:
            self.counters.commands_sent += 1

    def wait_for(self, pending):
        """Poll until ``pending`` completes (ACK or timeout) -> its CommandResult."""
        while not pending.done:
            self.poll()
            if pending.done:
                break
            fd = self.fileno()
            remaining = max(0.0, min(0.02, pending.deadline_s - self.clock()))
            if fd is not None:
                try:
                    select.select([fd], [], [], remaining)
                except (OSError, ValueError):
                    time.sleep(remaining)
            else:
                time.sleep(remaining)
        return pending.result

    def offboard_ready(self, now=None):
        """True if setpoints have streamed > 2 Hz for ``pre_offboard_stream_s``."""
        now = self.clock() if now is None else now
        return self.stream.ready(now, self.config.pre_offboard_stream_s)

    def request_offboard(self, wait=True):
        """Ask PX4 for OFFBOARD (MAV_CMD_DO_SET_MODE, param1 = 1, param2 = 6).

        Refused locally (not sent; ``result`` None) unless :meth:`offboard_ready`.
        """
        now = self.clock()
        if not self.offboard_ready(now):
            message = (f'refused: setpoint stream {self.stream.rate_hz(now):.1f} Hz for '
                       f'{self.stream.duration_s(now):.2f} s; need > {STREAM_MIN_RATE_HZ} Hz '
                       f'for {self.config.pre_offboard_stream_s} s')
            result = CommandResult(mavlink2.MAV_CMD_DO_SET_MODE, False, None, message)
            if wait:
                return result
            return PendingCommand(mavlink2.MAV_CMD_DO_SET_MODE, now, now, result)
        return self.send_command(mavlink2.MAV_CMD_DO_SET_MODE,
                                 (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                  PX4_MAIN_MODE_OFFBOARD), wait=wait)

    def arm(self, arm=True, force=False, wait=True):
        """Arm (or disarm) with MAV_CMD_COMPONENT_ARM_DISARM; ``force`` sends param2 21196."""
        return self.send_command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                                 (1.0 if arm else 0.0, ARM_FORCE_MAGIC if force else 0.0),
                                 wait=wait)

    def disarm(self, force=False, wait=True):
        """Disarm; see :meth:`arm`."""
        return self.arm(False, force=force, wait=wait)
