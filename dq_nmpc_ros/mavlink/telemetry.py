"""Telemetry types of the MAVLink link, in ROS frames (world ENU, body FLU, scalar-first q).

Also the setpoint-stream tracker PX4's OFFBOARD entry needs, and the finiteness rules that keep
NaN/inf telemetry out of the vehicle state.
"""

import collections
import dataclasses
import math

import numpy as np

from dq_nmpc_ros.mavlink.commands import PX4_MAIN_MODE_OFFBOARD, px4_mode_name
from dq_nmpc_ros.mavlink.connection import mavlink2

#: A setpoint gap longer than this (s) means the stream fell below 2 Hz and restarts.
STREAM_MAX_GAP_S = 0.5
#: PX4 needs the offboard setpoint stream faster than this (Hz) before OFFBOARD.
STREAM_MIN_RATE_HZ = 2.0
#: MAV_LANDED_STATE -> the names ``vehicle/landed_state`` carries (docs/flight.md).
LANDED_STATE_NAMES = {
    mavlink2.MAV_LANDED_STATE_UNDEFINED: 'undefined',
    mavlink2.MAV_LANDED_STATE_ON_GROUND: 'on_ground',
    mavlink2.MAV_LANDED_STATE_IN_AIR: 'in_air',
    mavlink2.MAV_LANDED_STATE_TAKEOFF: 'takeoff',
    mavlink2.MAV_LANDED_STATE_LANDING: 'landing',
}


def landed_state_name(landed_state):
    """MAV_LANDED_STATE number (or None: not reported yet) -> name; unknown -> 'undefined'."""
    return LANDED_STATE_NAMES.get(landed_state, 'undefined')


@dataclasses.dataclass
class VehicleState:
    """The autopilot as its HEARTBEAT reports it.

    ``connected``: a heartbeat arrived within the link-loss timeout;
    ``link_lost``: heartbeats arrived before but stopped for longer than it;
    ``landed_state``: MAV_LANDED_STATE of the latest EXTENDED_SYS_STATE (None before one).
    """

    heartbeat_count: int = 0
    last_heartbeat_s: float | None = None
    armed: bool = False
    base_mode: int = 0
    custom_mode: int = 0
    main_mode: int = 0
    sub_mode: int = 0
    system_status: int = 0
    autopilot: int | None = None
    vehicle_type: int | None = None
    connected: bool = False
    link_lost: bool = False
    landed_state: int | None = None

    @property
    def offboard(self):
        """True if the main mode is OFFBOARD (6)."""
        return self.main_mode == PX4_MAIN_MODE_OFFBOARD

    @property
    def mode_name(self):
        """The PX4 mode's name: ``'POSCTL'``, ``'OFFBOARD'``, ``'AUTO.LAND'``, ..."""
        return px4_mode_name(self.main_mode, self.sub_mode)


@dataclasses.dataclass
class Attitude:
    """ATTITUDE_QUATERNION in ROS frames: body FLU -> world ENU, rates (3,) rad/s FLU."""

    q_enu_flu: np.ndarray
    body_rates_flu: np.ndarray
    time_boot_ms: int
    received_s: float


@dataclasses.dataclass
class LocalPosition:
    """LOCAL_POSITION_NED in ENU: position (3,) m, velocity (3,) m/s."""

    position_enu: np.ndarray
    velocity_enu: np.ndarray
    time_boot_ms: int
    received_s: float


@dataclasses.dataclass
class Odometry:
    """ODOMETRY in ROS frames.

    Position (3,) m world ENU, q body FLU -> world ENU, velocity (3,) m/s world
    ENU, body rates (3,) rad/s FLU.
    """

    position_enu: np.ndarray
    q_enu_flu: np.ndarray
    velocity_enu: np.ndarray
    body_rates_flu: np.ndarray
    time_usec: int
    estimator_type: int
    received_s: float


@dataclasses.dataclass
class Battery:
    """SYS_STATUS battery: voltage (V) and remaining (%), None where PX4 reports unknown."""

    voltage_v: float | None
    remaining_pct: float | None
    received_s: float


@dataclasses.dataclass
class StatusText:
    """A STATUSTEXT: MAV_SEVERITY (0 emergency .. 7 debug) and text."""

    severity: int
    text: str
    received_s: float


@dataclasses.dataclass
class LinkCounters:
    """Message counters: everything refused or ignored is counted, never raised."""

    received: int = 0
    malformed: int = 0
    bad_signature: int = 0
    unsigned_rejected: int = 0
    unexpected_system: int = 0
    io_errors: int = 0
    heartbeats_sent: int = 0
    setpoints_sent: int = 0
    odometry_sent: int = 0
    #: COMMAND_LONGs sent with confirmation 0 (new commands, retries after a rejection) ...
    commands_sent: int = 0
    #: ... and retransmissions (confirmation > 0) of unanswered ones.
    commands_retransmitted: int = 0
    timesync_answered: int = 0


class SetpointStream:
    """Tracks the setpoint stream: its rate over the last second and its age.

    A gap longer than ``STREAM_MAX_GAP_S`` (rate below 2 Hz) restarts the stream.
    Times in s from the link's clock.
    """

    def __init__(self):
        self._times = collections.deque()
        self.started_s = None
        self.last_s = None

    def record(self, now):
        """Note one setpoint sent at ``now``."""
        if self.last_s is None or now - self.last_s > STREAM_MAX_GAP_S:
            self.started_s = now
            self._times.clear()
        self.last_s = now
        self._times.append(now)
        self._trim(now)

    def _trim(self, now):
        while self._times and self._times[0] <= now - 1.0:
            self._times.popleft()

    def rate_hz(self, now):
        """Mean setpoint rate (Hz) over the last second (0 if stopped or < 2 samples)."""
        if self.last_s is None or now - self.last_s > STREAM_MAX_GAP_S:
            return 0.0
        self._trim(now)
        if len(self._times) < 2 or self._times[-1] <= self._times[0]:
            return 0.0
        return (len(self._times) - 1) / (self._times[-1] - self._times[0])

    def duration_s(self, now):
        """How long the current uninterrupted stream has run (0 if none)."""
        if self.last_s is None or now - self.last_s > STREAM_MAX_GAP_S:
            return 0.0
        return now - self.started_s

    def ready(self, now, min_duration_s):
        """True if the stream runs faster than 2 Hz and has lasted ``min_duration_s``."""
        return (self.duration_s(now) >= min_duration_s
                and self.rate_hz(now) > STREAM_MIN_RATE_HZ)


def unit_or_none(q):
    """Unit quaternion (4,) of ``q``; None if non-finite or norm < 0.5."""
    q = np.asarray(q, dtype=float)
    norm = float(np.linalg.norm(q))
    if not np.all(np.isfinite(q)) or norm < 0.5:
        return None
    return q / norm


#: The state fields of the telemetry that becomes vehicle state: a message with any of them
#: non-finite is refused (counted as malformed). Covariances may be NaN (MAVLink: unknown).
STATE_FIELDS = {
    'ATTITUDE_QUATERNION': ('q1', 'q2', 'q3', 'q4', 'rollspeed', 'pitchspeed', 'yawspeed'),
    'LOCAL_POSITION_NED': ('x', 'y', 'z', 'vx', 'vy', 'vz'),
    'ODOMETRY': ('x', 'y', 'z', 'q', 'vx', 'vy', 'vz', 'rollspeed', 'pitchspeed', 'yawspeed'),
}


def state_fields_finite(msg, fields):
    """True if every named field (scalar or array) of a MAVLink message is finite."""
    for name in fields:
        value = getattr(msg, name)
        values = value if isinstance(value, (list, tuple)) else [value]
        if not all(math.isfinite(float(item)) for item in values):
            return False
    return True
