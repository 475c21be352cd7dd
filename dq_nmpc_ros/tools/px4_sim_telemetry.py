"""px4_sim's MAVLink output: heartbeat, telemetry of the estimate, status, TIMESYNC requests.

A mixin of :class:`~dq_nmpc_ros.tools.px4_sim.Px4Sim` (it uses the sim's ``mav``, ``plant``,
``config``, ``vision``, ``timesync``, ``counts``, mode, arming and landed state).
EXTENDED_SYS_STATE goes out at ``extended_sys_state_rate_hz`` (PX4's onboard-link rate, 5 Hz).
"""

import math

from dq_nmpc_ros.mavlink import frames
from dq_nmpc_ros.mavlink.commands import (
    PX4_MAIN_MODE_AUTO, PX4_MAIN_MODE_OFFBOARD, px4_custom_mode, px4_mode_name,
)
from dq_nmpc_ros.mavlink.connection import mavlink2
from dq_nmpc_ros.mavlink.telemetry import landed_state_name

#: Simulated-battery SYS_STATUS values.
BATTERY_MV, BATTERY_PCT = 16200, 95
#: Status keys -> NAMED_VALUE names (at most 10 characters). Ints go out as NAMED_VALUE_INT,
#: floats (and None) as NAMED_VALUE_FLOAT (NaN for None). The TIMESYNC offset is not among
#: them: float32 cannot hold an epoch offset; it is in the exit status line.
NAMED_STATUS = {
    'ev_received': 'EV_RECV', 'ev_fused': 'EV_FUSED', 'ev_resets': 'EV_RESETS',
    'ev_frame': 'EV_R_FRAME', 'ev_estimator_type': 'EV_R_TYPE', 'ev_quality': 'EV_R_QUAL',
    'ev_invalid': 'EV_R_INVAL', 'ev_out_of_order': 'EV_R_ORDER', 'ev_too_old': 'EV_R_OLD',
    'ev_innovation': 'EV_R_INNOV', 'ev_velocity_frame': 'EV_R_VFRM',
    'ev_offset_x_m': 'EV_OFF_X', 'ev_offset_y_m': 'EV_OFF_Y', 'ev_offset_z_m': 'EV_OFF_Z',
    'ev_offset_yaw_rad': 'EV_OFF_YAW',
    'timesync_samples': 'TS_SAMPLES', 'timesync_converged': 'TS_CONV',
    'timesync_high_rtt': 'TS_HIGHRTT',
    'commands_received': 'CMD_RX', 'max_confirmation': 'CMD_CONF',
    'commands_unanswered': 'CMD_NOACK', 'setpoints_ignored': 'SP_IGNORED',
    'touchdowns': 'TOUCHDOWNS', 'hard_landings': 'HARD_LAND', 'max_penetration_m': 'MAX_PEN_M',
}


class Px4Telemetry:
    """What px4_sim sends; see the module docstring."""

    def init_output(self):
        """Schedule every periodic message from now."""
        self.next_heartbeat_s = self.next_telemetry_s = self.next_status_s = 0.0
        self.next_named_s = self.next_timesync_s = self.next_extended_s = 0.0
        self.reported = None

    def base_mode(self):
        """HEARTBEAT base_mode flags for the current mode and arming state."""
        flags = (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                 | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED)
        if self.main_mode in (PX4_MAIN_MODE_OFFBOARD, PX4_MAIN_MODE_AUTO):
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
                                self.base_mode(), px4_custom_mode(self.main_mode, self.sub_mode),
                                status)

    def send_telemetry(self, now):
        """ODOMETRY, ATTITUDE_QUATERNION and LOCAL_POSITION_NED of the estimate."""
        state = self.estimate()
        p, v, r, omega = state[0:3], state[3:6], state[6:10], state[10:13]
        position, q, velocity_body, rates = frames.odometry_to_ned_frd(p, r, v, omega)
        boot_ns = self.boot_ns(now)
        time_boot_ms = (boot_ns // 1_000_000) & 0xFFFFFFFF
        unknown = [float('nan')] + [0.0] * 20
        self.mav.odometry_send(boot_ns // 1000, mavlink2.MAV_FRAME_LOCAL_NED,
                               mavlink2.MAV_FRAME_BODY_FRD, *position.tolist(), q.tolist(),
                               *velocity_body.tolist(), *rates.tolist(), unknown, unknown)
        self.mav.attitude_quaternion_send(time_boot_ms, *q.tolist(), *rates.tolist())
        velocity_ned = frames.enu_to_ned(v)
        self.mav.local_position_ned_send(time_boot_ms, *position.tolist(),
                                         *velocity_ned.tolist())

    def send_status(self):
        """SYS_STATUS with a constant simulated battery."""
        self.mav.sys_status_send(0, 0, 0, 0, BATTERY_MV, -1, BATTERY_PCT, 0, 0, 0, 0, 0, 0)

    def send_extended_sys_state(self):
        """EXTENDED_SYS_STATE: no VTOL, the landed state."""
        self.mav.extended_sys_state_send(mavlink2.MAV_VTOL_STATE_UNDEFINED, self.landed_state())

    def status(self):
        """px4_sim's counters, EV, TIMESYNC and ground state as a flat dict (JSON-serializable).

        ``touchdown_speeds_m_s``: every touchdown's vertical speed, in order.
        """
        values = dict(self.counts)
        values.update(self.vision.status())
        values.update(self.timesync.status())
        plant = self.plant
        values.update({
            'armed': self.armed, 'main_mode': self.main_mode, 'sub_mode': self.sub_mode,
            'mode': px4_mode_name(self.main_mode, self.sub_mode),
            'landed_state': landed_state_name(self.landed_state()),
            'takeoff_state': self.takeoff_state, 'on_ground': bool(plant.on_ground),
            'touchdowns': len(plant.touchdowns), 'hard_landings': plant.hard_landings,
            'touchdown_speeds_m_s': [speed for _, speed in plant.touchdowns],
            'max_penetration_m': float(plant.max_penetration_m),
            'disarms': dict(self.disarms)})
        return values

    def send_named_values(self, now):
        """The :data:`NAMED_STATUS` values as NAMED_VALUE_INT / NAMED_VALUE_FLOAT."""
        time_boot_ms = (self.boot_ns(now) // 1_000_000) & 0xFFFFFFFF
        values = self.status()
        for key, name in NAMED_STATUS.items():
            value = values.get(key)
            if isinstance(value, (bool, int)):
                self.mav.named_value_int_send(time_boot_ms, name.encode(), int(value))
            else:
                number = math.nan if value is None else float(value)
                self.mav.named_value_float_send(time_boot_ms, name.encode(), number)

    def send_due(self, now):
        """Send what is due at ``now``: heartbeat, telemetry, status, TIMESYNC requests.

        The heartbeat also goes out at once on a mode or arming change.
        """
        reported = (self.armed, self.main_mode, self.sub_mode)
        if now >= self.next_heartbeat_s or reported != self.reported:
            self.send_heartbeat()
            self.reported = reported
            self.next_heartbeat_s = now + 1.0
        if now >= self.next_status_s:
            self.send_status()
            self.next_status_s = now + 1.0
        if now >= self.next_extended_s:
            self.send_extended_sys_state()
            self.next_extended_s = now + 1.0 / self.config.extended_sys_state_rate_hz
        if now >= self.next_named_s:
            self.send_named_values(now)
            self.next_named_s = now + 1.0 / self.config.status_rate_hz
        rate = self.config.timesync.rate_hz
        if rate > 0.0 and now >= self.next_timesync_s:
            self.mav.timesync_send(0, self.timesync.request(self.boot_ns()))
            self.next_timesync_s = now + 1.0 / rate
        if now >= self.next_telemetry_s:
            self.send_telemetry(now)
            period = 1.0 / self.config.telemetry_rate_hz
            self.next_telemetry_s = max(self.next_telemetry_s + period, now)
