"""FlightConfig: the flight manager's rules (takeoff, landing, moves, timeouts, arena breach).

One validated config type (:class:`~dq_nmpc_ros.common.config_io.ConfigBase`) read by the
core :class:`~dq_nmpc_ros.mission.manager.FlightManager`; the node's parameters
(:class:`~dq_nmpc_ros.ros.flight_manager_config.FlightManagerNodeConfig`) extend it. The
values and their reasons: docs/flight.md and ``config/flight_manager.yaml``.
"""

import dataclasses

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_ranges
from dq_nmpc_ros.mission.land_detector import LandDetectorConfig

#: ``(field, low, high)``, inclusive: the numeric fields of :class:`FlightConfig`.
FLIGHT_RANGES = (
    ('takeoff_height_m', 0.05, 100.0), ('takeoff_speed_m_s', 0.01, 10.0),
    ('takeoff_timeout_s', 0.1, 600.0), ('takeoff_min_climb_m', 0.0, 10.0),
    ('takeoff_tolerance_m', 0.001, 10.0), ('land_speed_m_s', 0.01, 5.0),
    ('land_depth_m', 0.0, 100.0), ('goto_speed_m_s', 0.01, 20.0),
    ('yaw_rate_rad_s', 0.01, 10.0),
    ('stop_acceleration_m_s2', 0.1, 100.0), ('transition_min_s', 0.1, 60.0),
    ('breach_tolerance_m', 0.0, 10.0), ('breach_hold_s', 0.0, 600.0),
    ('odom_timeout_s', 0.01, 10.0), ('vehicle_state_timeout_s', 0.1, 600.0),
    ('disarm_retry_s', 0.1, 600.0),
)


@dataclasses.dataclass(frozen=True)
class FlightConfig(ConfigBase):
    """The flight manager's rules (world ENU, SI units).

    - ``takeoff_height_m`` (m): the climb above where the vehicle rests;
      ``takeoff_speed_m_s`` (m/s): the climb's peak speed (a minimum-jerk climb);
    - ``takeoff_timeout_s`` (s), ``takeoff_min_climb_m`` (m): a vehicle that has not climbed
      ``takeoff_min_climb_m`` this long after the takeoff started is disarmed (the takeoff is
      aborted); ``takeoff_tolerance_m`` (m): the takeoff is complete once its reference is
      and the measured height is this close to the target;
    - ``land_speed_m_s`` (m/s): the descent's speed; ``land_depth_m`` (m): the descent
      reference goes on this far below the floor (the rest height), so the controller
      keeps pushing down and the thrust falls for the land detector;
    - ``goto_speed_m_s`` (m/s), ``yaw_rate_rad_s`` (rad/s): peak speed and yaw rate of a
      goto, a ``flight/goal`` and a trajectory's approach; ``stop_acceleration_m_s2``
      (m/s²): the peak deceleration of a stop (and of the descent's speed ramps);
      ``transition_min_s`` (s): the shortest stop, goto or approach;
    - ``breach_tolerance_m`` (m): a measured position this far beyond the arena's margin is a
      breach; ``breach_hold_s`` (s): after a breach the vehicle holds this long at the
      nearest inside point, then lands;
    - ``odom_timeout_s`` (s): no valid odometry for this long counts as odometry lost;
    - ``vehicle_state_timeout_s`` (s): at start-up, how long to wait for ``vehicle/armed``
      before taking the vehicle as disarmed; ``disarm_retry_s`` (s): after a landing, a
      refused disarm is asked again at this period;
    - ``land_detector``: :class:`~dq_nmpc_ros.mission.land_detector.LandDetectorConfig`.
    """

    takeoff_height_m: float = 1.5
    takeoff_speed_m_s: float = 0.5
    takeoff_timeout_s: float = 3.0
    takeoff_min_climb_m: float = 0.1
    takeoff_tolerance_m: float = 0.1
    land_speed_m_s: float = 0.3
    land_depth_m: float = 1.0
    goto_speed_m_s: float = 1.0
    yaw_rate_rad_s: float = 0.5
    stop_acceleration_m_s2: float = 3.0
    transition_min_s: float = 1.0
    breach_tolerance_m: float = 0.1
    breach_hold_s: float = 2.0
    odom_timeout_s: float = 0.5
    vehicle_state_timeout_s: float = 3.0
    disarm_retry_s: float = 1.0
    land_detector: LandDetectorConfig = dataclasses.field(default_factory=LandDetectorConfig)

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        require_ranges(self, FLIGHT_RANGES)
        require(self.takeoff_min_climb_m < self.takeoff_height_m,
                f'takeoff_min_climb_m ({self.takeoff_min_climb_m}) must be below '
                f'takeoff_height_m ({self.takeoff_height_m})')
