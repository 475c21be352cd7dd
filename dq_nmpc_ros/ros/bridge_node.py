"""The ``px4_bridge`` ROS 2 node: controller commands -> MAVLink -> PX4, PX4 telemetry -> ROS.

Topics (relative names; ROS frames world ENU, body FLU, REP 103/105):

- subscribes ``cmd/rates_thrust`` (geometry_msgs/TwistStamped): ``twist.angular`` body rates
  (rad/s, FLU), ``twist.linear.z`` mass-normalized collective thrust (m/s²). Newtons =
  ``linear.z`` · vehicle mass (parameter ``vehicle``), mapped to PX4's [0, 1] by the
  :class:`~dq_nmpc_ros.mavlink.thrust_map.ThrustMap`, and sent as SET_ATTITUDE_TARGET (one
  MAVLink setpoint per message received, never an invented one);
- subscribes ``cmd/wrench`` (geometry_msgs/WrenchStamped, only if ``use_wrench``):
  ``wrench.force.z`` collective thrust (N) replaces ``linear.z`` · mass; the rates still
  come from ``cmd/rates_thrust``, and a wrench older than ``setpoint_timeout_s`` blocks
  forwarding;
- subscribes ``odom`` (nav_msgs/Odometry, only if ``forward_odometry``): mocap/vision
  odometry forwarded to EKF2 as ODOMETRY (VISION) decimated to ``odometry_rate_hz``, stamped
  with the message's ROS time: the link answers PX4's TIMESYNC requests with the ROS clock, so
  PX4's own (converged) estimate converts the stamps, as PX4 main does;
- publishes ``px4/odom`` (nav_msgs/Odometry, PX4's estimate in ENU/FLU, twist in the child
  frame: ``twist.linear`` body FLU velocity m/s, ``twist.angular`` body FLU rates rad/s),
  stamped with PX4's measurement time mapped to the node clock (the link's TIMESYNC estimate
  once converged, a one-way sync before);
- publishes ``px4/battery`` (sensor_msgs/BatteryState) from SYS_STATUS;
- publishes ``/diagnostics`` (diagnostic_msgs/DiagnosticArray; one status ``<node>: link``,
  ``hardware_id`` the namespace): link up/down, mode, armed, URL,
  setpoint rate, thrust clamps and the link counters, at ``diagnostics_rate_hz`` and at
  once on a change of link state, mode or arming.

- publishes ``vehicle/armed`` (std_msgs/Bool, the HEARTBEAT's armed flag) and
  ``vehicle/landed_state`` (std_msgs/String: ``undefined``, ``on_ground``, ``takeoff``,
  ``in_air``, ``landing`` from EXTENDED_SYS_STATE; ``undefined`` before one and while the
  link is down), reliable and transient local, on change and at 1 Hz, once a heartbeat came.

Services: ``~/arm`` (std_srvs/SetBool; ``data`` true arms, false disarms), ``~/offboard``
(std_srvs/Trigger) and ``~/kill`` (std_srvs/Trigger: a forced disarm, param2 21196, logged at
error level: in the air the vehicle falls). All fail at once with a clear message when the
link is down; arming and OFFBOARD also need a fresh setpoint stream (a setpoint within
``setpoint_timeout_s``; OFFBOARD: > 2 Hz for ``pre_offboard_stream_s``). Disarming and the
kill need only the link. A refusal by PX4 comes back in the response with PX4's last
STATUSTEXT since the request (e.g. ``disarm: MAV_RESULT_TEMPORARILY_REJECTED (after 2
retries) (PX4: Disarming denied: not landed)``). The callbacks are coroutines: they send
the COMMAND_LONG with the link's non-blocking API and ``await`` the COMMAND_ACK (or the
``command_ack_timeout_s`` expiry), which the poll timer completes, so the single-threaded
executor keeps forwarding setpoints while a command is in flight (the services have a
reentrant callback group of their own, so a pending one blocks neither the timers nor the
other services).

Failsafes: setpoints silent for ``setpoint_timeout_s`` -> nothing is forwarded (logged once
per gap), so PX4's own COM_OF_LOSS_T acts; link loss (no autopilot HEARTBEAT for
``link_loss_timeout_s``) -> reported, arm/offboard refused; the autopilot leaving OFFBOARD
on its own (RC override, failsafe) -> reported, and the bridge never requests OFFBOARD
again by itself (only a ``~/offboard`` call does); malformed MAVLink bytes and messages from
another system id than ``target_system`` -> ignored, counted (``link_malformed``,
``link_unexpected_system``) and logged at most every 10 s per kind.

Parameters: :class:`BridgeNodeConfig`: every :class:`~dq_nmpc_ros.mavlink.config.BridgeConfig`
field under its dotted name (``url``, ``thrust_map.model``, ...; ``config/bridge.yaml``) plus
the node's own (``vehicle``, ``use_wrench``, ...), declared through
:class:`~dq_nmpc_ros.ros.params.ConfigParameters`. All are read-only after start-up (the
link is opened once); bad values make the node refuse to start with the reason.

Here: the parameters, the setpoint and odometry forwarding, the poll timer and PX4's
telemetry on ROS. Link supervision, the link's diagnostics and the services are
:mod:`dq_nmpc_ros.ros.bridge_session`; the MAVLink logic itself is :mod:`dq_nmpc_ros.mavlink`.
"""

import dataclasses
import math
import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import BatteryState
from std_srvs.srv import SetBool, Trigger

from dq_nmpc_ros.algebra.validation import QUATERNION_NORM_TOLERANCE
from dq_nmpc_ros.common.config_io import require, require_ranges
from dq_nmpc_ros.mavlink.config import BridgeConfig
from dq_nmpc_ros.mavlink.link import MavlinkLink
from dq_nmpc_ros.mavlink.thrust_map import ThrustMap
from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.bridge_session import BridgeSession
from dq_nmpc_ros.ros.params import ConfigParameters, ParameterError, run_node
from dq_nmpc_ros.ros.throttle import LogThrottle
from dq_nmpc_ros.ros.vehicle_state import VehicleStatePublisher
from dq_nmpc_ros.vehicles import load_vehicle


@dataclasses.dataclass(frozen=True)
class BridgeNodeConfig(BridgeConfig):
    """The ``px4_bridge`` node's parameters: every :class:`BridgeConfig` field plus these.

    - ``vehicle``: vehicle file or shipped name: its mass (kg) turns ``linear.z`` (m/s²)
      into newtons, its ``body_rate_max_rad_s`` clips the forwarded rates (counted);
    - ``use_wrench``: thrust (N) from ``cmd/wrench`` ``force.z`` instead of ``linear.z`` · m;
    - ``forward_odometry``: forward ``odom`` (mocap) to EKF2 as ODOMETRY;
    - ``poll_rate_hz``: rate of the timer that polls the link (telemetry, heartbeat, ACKs);
    - ``diagnostics_rate_hz``: periodic diagnostics (changes are published at once too);
    - ``frame_id``, ``child_frame_id``: frames of ``px4/odom`` (world ENU, body FLU);
    - ``quaternion_tolerance``: ``odom`` quaternions within it of unit norm are normalized,
      others refused (counted).
    """

    vehicle: str = 'px4_1500g'
    use_wrench: bool = False
    forward_odometry: bool = True
    poll_rate_hz: float = 200.0
    diagnostics_rate_hz: float = 1.0
    frame_id: str = 'world'
    child_frame_id: str = 'base_link'
    quaternion_tolerance: float = QUATERNION_NORM_TOLERANCE

    def validate(self):
        """BridgeConfig's checks, then the node's own; ValueError naming the value."""
        super().validate()
        require(bool(self.vehicle), 'vehicle must name a vehicle file, got an empty string')
        require_ranges(self, (('poll_rate_hz', 10.0, 1000.0),
                              ('diagnostics_rate_hz', 0.1, 100.0),
                              ('quaternion_tolerance', 0.0, 0.5)))
        for name in ('frame_id', 'child_frame_id'):
            value = getattr(self, name)
            require(bool(value) and ' ' not in value,
                    f'{name} must be a non-empty frame id without spaces, got {value!r}')

    @property
    def link_config(self):
        """The :class:`BridgeConfig` part (for :class:`MavlinkLink`)."""
        names = {f.name for f in dataclasses.fields(BridgeConfig)}
        return BridgeConfig(**{k: v for k, v in vars(self).items() if k in names})


#: Time sync of PX4 telemetry stamps (see ``BridgeNode._stamp_from_px4``): clock drift
#: allowed (s/s) and the largest delay (s) assumed between a measurement and its receipt.
CLOCK_DRIFT = 1e-4
MAX_TELEMETRY_DELAY_S = 0.1

#: Topics of PX4's telemetry (relative names).
TOPIC_PX4_ODOM = 'px4/odom'
TOPIC_PX4_BATTERY = 'px4/battery'


class BridgeNode(BridgeSession, Node):
    """ROS 2 node ``px4_bridge`` around one :class:`~dq_nmpc_ros.mavlink.link.MavlinkLink`.

    ``BridgeNode(node_name='px4_bridge', **node_kwargs)`` reads its parameters, opens the
    link (raises :class:`~dq_nmpc_ros.ros.params.ParameterError`, a ValueError, for a bad
    parameter or a port that cannot be opened) and
    creates the topics, services and timers described in the module docstring. Not
    thread-safe: spin it with a single-threaded executor. :meth:`destroy_node` closes the
    link.
    """

    def __init__(self, node_name='px4_bridge', **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        read_only = BridgeNodeConfig().to_flat()  # no live changes: the link is built once
        self.params = ConfigParameters(self, BridgeNodeConfig, read_only=read_only)
        self.config = config = self.params.config
        try:
            self.vehicle = load_vehicle(config.vehicle)
            self.thrust_map = ThrustMap(config.thrust_map, self.vehicle.mass_kg,
                                        self.vehicle.gravity_m_s2)
        except ValueError as error:
            raise ParameterError(f'{node_name}: {error}') from error
        self.rate_limits = np.asarray(self.vehicle.body_rate_max_rad_s, dtype=float)
        # Refusals can arrive at the setpoint rate: one line per second per kind at most.
        self._log_throttles = {kind: LogThrottle(1.0) for kind in (
            'setpoint', 'wrench', 'stale', 'clamp', 'odometry')}
        self._log_throttles['telemetry'] = LogThrottle(10.0)
        try:
            # TIMESYNC is answered with the ROS clock: the ODOMETRY stamps' time base.
            self.link = MavlinkLink(config.link_config,
                                    time_base_ns=lambda: self.get_clock().now().nanoseconds)
        except (OSError, RuntimeError, ValueError) as error:
            raise ParameterError(f'{node_name}: cannot open {config.url!r}: {error}') \
                from error
        self.counts = {
            'setpoints_received': 0, 'setpoints_forwarded': 0, 'setpoints_rejected': 0,
            'setpoints_stale': 0, 'setpoints_without_wrench': 0, 'rate_clamps': 0,
            'setpoint_timeouts': 0, 'odometry_received': 0, 'odometry_forwarded': 0,
            'odometry_rejected': 0, 'offboard_exits': 0, 'link_losses': 0,
            'telemetry_rejected': 0,
        }
        self._last_setpoint_s = None
        self._setpoints_stopped = False
        self._last_wrench = None  # (thrust N, received s)
        self._next_odometry_s = 0.0
        self._init_session()
        self._last_clamps = 0
        self._last_statustext = ''
        self._diagnostics_dirty = True
        self._px4_sync = None  # (offset ROS - PX4 (s), last PX4 time (s), updated (s))

        self.create_subscription(TwistStamped, qos.TOPIC_CMD_RATES_THRUST,
                                 self._on_rates_thrust, qos.SENSOR_QOS)
        if config.use_wrench:
            self.create_subscription(WrenchStamped, qos.TOPIC_CMD_WRENCH, self._on_wrench,
                                     qos.SENSOR_QOS)
        if config.forward_odometry:
            self.create_subscription(Odometry, qos.TOPIC_ODOM, self._on_odom, qos.SENSOR_QOS)
        quiet = qos.QUIET_PUBLISHER_EVENTS  # the executor also serves the setpoints
        self.odom_pub = self.create_publisher(Odometry, TOPIC_PX4_ODOM, qos.SENSOR_QOS,
                                              event_callbacks=quiet)
        self.battery_pub = self.create_publisher(BatteryState, TOPIC_PX4_BATTERY,
                                                 qos.DEFAULT_QOS, event_callbacks=quiet)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, qos.TOPIC_DIAGNOSTICS,
                                                     qos.DEFAULT_QOS, event_callbacks=quiet)
        self.vehicle_state = VehicleStatePublisher(self)
        # The service coroutines stay pending while they await an ACK; a callback group of
        # their own keeps that from blocking the poll timer (default group) that completes it.
        services = ReentrantCallbackGroup()
        self.create_service(SetBool, '~/arm', self._on_arm, callback_group=services)
        self.create_service(Trigger, '~/offboard', self._on_offboard, callback_group=services)
        self.create_service(Trigger, '~/kill', self._on_kill, callback_group=services)
        self.create_timer(1.0 / config.poll_rate_hz, self._on_poll)
        self.create_timer(1.0 / config.diagnostics_rate_hz, self._publish_diagnostics)
        self.get_logger().info(
            f'px4_bridge ready: {config.url} (system {config.target_system}), vehicle '
            f'{self.vehicle.name} ({self.vehicle.mass_kg} kg), thrust map '
            f'{config.thrust_map.model}, setpoint timeout {config.setpoint_timeout_s} s')

    # -- commands in -----------------------------------------------------------------------

    def _now_s(self):
        return self.link.clock()

    def _ros_age_s(self, stamp):
        """Age (s) of a header stamp on the node's clock; None for an unset (zero) stamp."""
        if stamp.sec == 0 and stamp.nanosec == 0:
            return None
        return self.get_clock().now().nanoseconds * 1e-9 - conv.stamp_to_seconds(stamp)

    def _on_wrench(self, msg):
        thrust_n, _, reason = conv.wrench_to_thrust_torque(msg)
        if thrust_n is None:
            self.counts['setpoints_rejected'] += 1
            if self._log_throttles['wrench'].ready():
                self.get_logger().warning(f'refused: {reason}')
            return
        self._last_wrench = (thrust_n, self._now_s())

    def _on_rates_thrust(self, msg):
        """One controller command -> one SET_ATTITUDE_TARGET (or nothing if it is unusable)."""
        now = self._now_s()
        self.counts['setpoints_received'] += 1
        rates, thrust_n, reason = conv.twist_to_rates_thrust(msg, self.vehicle.mass_kg)
        if rates is None:
            self.counts['setpoints_rejected'] += 1
            if self._log_throttles['setpoint'].ready():
                self.get_logger().warning(f'refused: {reason}')
            return
        age = self._ros_age_s(msg.header.stamp)
        if age is not None and age > self.config.setpoint_timeout_s:
            self.counts['setpoints_stale'] += 1
            if self._log_throttles['stale'].ready():
                self.get_logger().warning(f'stale setpoint refused ({age:.3f} s old)')
            return
        if self.config.use_wrench:
            wrench = self._last_wrench
            if wrench is None or now - wrench[1] > self.config.setpoint_timeout_s:
                self.counts['setpoints_without_wrench'] += 1
                return
            thrust_n = wrench[0]
        clipped = np.clip(rates, -self.rate_limits, self.rate_limits)
        if np.any(clipped != rates):
            self.counts['rate_clamps'] += 1
        normalized = self.thrust_map.to_normalized(thrust_n)
        clamps = self.thrust_map.clamp_count
        if clamps != self._last_clamps:
            self._last_clamps = clamps
            low, high = self.thrust_map.range_n
            if self._log_throttles['clamp'].ready():
                self.get_logger().warning(
                    f'thrust {thrust_n:.3f} N clamped to {normalized:.3f} (range {low:.2f}-'
                    f'{high:.2f} N); {clamps} clamps so far')
        self.link.send_rates_thrust(clipped, normalized, now)
        self.counts['setpoints_forwarded'] += 1
        self._last_setpoint_s = now
        if self._setpoints_stopped:
            self._setpoints_stopped = False
            self.get_logger().info('setpoint stream resumed: forwarding again')
            self._diagnostics_dirty = True

    def _on_odom(self, msg):
        """Mocap odometry -> ODOMETRY to EKF2 (VISION), decimated to odometry_rate_hz."""
        self.counts['odometry_received'] += 1
        now = self._now_s()
        if now < self._next_odometry_s:
            return
        time_s, state, reason = conv.odometry_to_state(msg, self.config.quaternion_tolerance)
        if state is None:
            self.counts['odometry_rejected'] += 1
            if self._log_throttles['odometry'].ready():
                self.get_logger().warning(f'refused: {reason}')
            return
        if time_s <= 0.0:
            time_s = self.get_clock().now().nanoseconds * 1e-9
        self.link.send_odometry(state[0:3], state[6:10], state[3:6], state[10:13],
                                int(round(time_s * 1e6)))
        self.counts['odometry_forwarded'] += 1
        period = 1.0 / self.config.odometry_rate_hz
        self._next_odometry_s = max(self._next_odometry_s + period, now)

    # -- link polling ----------------------------------------------------------------------

    def _on_poll(self):
        now = self._now_s()
        for kind, value in self.link.poll(now):
            if kind == 'ODOMETRY':
                self._publish_odometry(value)
            elif kind == 'SYS_STATUS':
                self._publish_battery(value)
            elif kind == 'STATUSTEXT':
                self._last_statustext = value.text
                self.get_logger().info(f'PX4: {value.text}')
        self._report_ignored(now)
        self._check_setpoint_timeout(now)
        self._check_vehicle_state()
        self._update_vehicle_state()
        if self._diagnostics_dirty:
            self._publish_diagnostics()

    # -- telemetry out ---------------------------------------------------------------------

    def _publish_odometry(self, odometry):
        """The link's Odometry (ENU/FLU) as nav_msgs/Odometry; twist in the child frame."""
        state = np.concatenate([odometry.position_enu, odometry.velocity_enu,
                                odometry.q_enu_flu, odometry.body_rates_flu])
        if not np.all(np.isfinite(state)):
            self.counts['telemetry_rejected'] += 1
            if self._log_throttles['telemetry'].ready():
                self.get_logger().warning(f'refused PX4 ODOMETRY with non-finite values: '
                                          f'{state.tolist()}')
            return
        stamp_s = self._stamp_from_px4(odometry.time_usec * 1e-6)
        self.odom_pub.publish(conv.state_to_odometry(
            stamp_s, state, self.config.frame_id, self.config.child_frame_id))

    def _stamp_from_px4(self, px4_time_s):
        """PX4's ODOMETRY ``time_usec`` (its boot clock, s) -> a ROS stamp (s, node clock).

        With a converged TIMESYNC estimate: PX4 time + offset (never later than the receipt).
        Before it, a one-way time sync: the offset ROS - PX4 is the smallest ``receipt - px4_time``
        seen (the least-delayed message), allowed to grow by :data:`CLOCK_DRIFT` (100 ppm)
        and never more than :data:`MAX_TELEMETRY_DELAY_S` below the receipt; a PX4 clock
        that runs backwards (reboot) resets it. So messages that arrive in a burst keep
        their own measurement times instead of all getting the burst's receipt time, and
        no stamp is later than its receipt.
        """
        now = self.get_clock().now().nanoseconds * 1e-9
        if self.link.timesync.converged:  # two-way: ROS clock - PX4 boot clock
            return min(px4_time_s + self.link.timesync.offset_s, now)
        candidate = now - px4_time_s
        last = self._px4_sync
        if last is None or px4_time_s < last[1] - 0.5:
            offset = candidate
        else:
            offset, _, updated = last
            offset = min(candidate, offset + CLOCK_DRIFT * max(now - updated, 0.0))
            offset = max(offset, candidate - MAX_TELEMETRY_DELAY_S)
        self._px4_sync = (offset, px4_time_s, now)
        return min(px4_time_s + offset, now)

    def _publish_battery(self, battery):
        msg = BatteryState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.voltage = math.nan if battery.voltage_v is None else float(battery.voltage_v)
        msg.percentage = math.nan if battery.remaining_pct is None else \
            float(battery.remaining_pct) / 100.0
        for name in ('temperature', 'current', 'charge', 'capacity', 'design_capacity'):
            setattr(msg, name, math.nan)
        msg.power_supply_status = BatteryState.POWER_SUPPLY_STATUS_UNKNOWN
        msg.power_supply_health = BatteryState.POWER_SUPPLY_HEALTH_UNKNOWN
        msg.power_supply_technology = BatteryState.POWER_SUPPLY_TECHNOLOGY_UNKNOWN
        msg.present = True
        self.battery_pub.publish(msg)

    def destroy_node(self):
        """Close the MAVLink link, then destroy the node."""
        self.link.close()
        return super().destroy_node()


def main(args=None):
    """Executable ``px4_bridge``: spin until SIGINT/SIGTERM; exit code 0 (1: bad parameters)."""
    return run_node(BridgeNode, args, 'px4_bridge')


if __name__ == '__main__':
    sys.exit(main())
