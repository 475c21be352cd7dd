"""The flight manager node's parameters (``flight_manager: ros__parameters``), no rclpy.

:class:`FlightManagerNodeConfig` is :class:`~dq_nmpc_ros.mission.flight_config.FlightConfig`
(the core's rules, by the same names) plus what the node needs to reach the vehicle and
publish its reference. Read by ``config/flight_manager.yaml``, the ROS parameters and Python.
"""

import dataclasses

from dq_nmpc_ros.algebra.validation import QUATERNION_NORM_TOLERANCE
from dq_nmpc_ros.common.config_io import require, require_ranges
from dq_nmpc_ros.mission.flight_config import FLIGHT_RANGES, FlightConfig
from dq_nmpc_ros.trajectories.config import check_window

#: Every field of the node's config is fixed for its lifetime (topics, services, files).
NODE_RANGES = (('state_rate_hz', 0.1, 100.0), ('vehicle_call_timeout_s', 0.1, 60.0),
               ('quaternion_tolerance', 0.0, 0.5))


def _require_name(name, value, empty_ok=False):
    require(isinstance(value, str) and ' ' not in value and (empty_ok or value),
            f'{name} must be a ROS name without spaces{" or empty" if empty_ok else ""}, got '
            f'{value!r}')


@dataclasses.dataclass(frozen=True)
class FlightManagerNodeConfig(FlightConfig):
    """The ``flight_manager`` node's parameters: every :class:`FlightConfig` field plus these.

    - ``vehicle``: vehicle name or file (the land detector's thrusts, the flatness);
    - ``world_frame``, ``body_frame``: frame ids of the reference windows (ENU, FLU);
    - ``odom_topic``: the odometry it reads (relative names resolve in its namespace);
    - ``arm_service`` (std_srvs/SetBool: arm true, disarm false), ``kill_service``
      (std_srvs/Trigger: forced disarm), ``offboard_service`` (std_srvs/Trigger, asked
      before arming; '' for none): the vehicle's services (the sim's, or px4_bridge's);
    - ``mission_file``: a mission file or shipped name (''): checked when the node starts;
    - ``arena_file``: an arena file or shipped name ('': none);
    - ``window_points``, ``window_dt_s`` (s), ``publish_rate_hz`` (Hz): the reference
      windows, as the reference node's (also the rate of the manager's own update);
    - ``state_rate_hz`` (Hz): the ``flight/state`` and ``flight/step`` heartbeat and the
      diagnostics (both are also published on every change);
    - ``vehicle_call_timeout_s`` (s): how long a vehicle service call may take;
    - ``quaternion_tolerance``: odometry and goal quaternions within it of unit norm are
      normalized, others refused.
    """

    vehicle: str = 'paper_quad'
    world_frame: str = 'world'
    body_frame: str = 'base_link'
    odom_topic: str = 'odom'
    arm_service: str = 'sim/arm'
    kill_service: str = 'sim/kill'
    offboard_service: str = ''
    mission_file: str = ''
    arena_file: str = ''
    window_points: int = 31
    window_dt_s: float = 0.06
    publish_rate_hz: float = 25.0
    state_rate_hz: float = 2.0
    vehicle_call_timeout_s: float = 5.0
    quaternion_tolerance: float = QUATERNION_NORM_TOLERANCE

    def validate(self):
        """FlightConfig's checks, then the node's own; ValueError naming the value."""
        super().validate()
        require(bool(self.vehicle), 'vehicle must name a vehicle file, got an empty string')
        for name in ('world_frame', 'body_frame', 'odom_topic', 'arm_service', 'kill_service'):
            _require_name(name, getattr(self, name))
        _require_name('offboard_service', self.offboard_service, empty_ok=True)
        check_window(self.window_points, self.window_dt_s, self.publish_rate_hz)
        require_ranges(self, NODE_RANGES)

    def core(self):
        """The :class:`FlightConfig` part (the core manager's rules)."""
        names = {f.name for f in dataclasses.fields(FlightConfig)}
        return FlightConfig(**{k: v for k, v in vars(self).items() if k in names})


#: Descriptor ranges of the node's simple numeric parameters.
RANGES = {name: (low, high) for name, low, high in FLIGHT_RANGES + NODE_RANGES}
RANGES.update({'publish_rate_hz': (20.0, 1000.0), 'window_points': (2, 100000)})
