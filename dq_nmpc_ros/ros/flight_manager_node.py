"""The flight manager node: the flight's phases, its reference, and the vehicle's arming.

It wraps the core :class:`~dq_nmpc_ros.mission.manager.FlightManager` (every rule is
there; docs/flight.md is the contract). Relative names, in the node's namespace:

- services (std_srvs): ``~/arm`` (SetBool), ``~/takeoff``, ``~/land``, ``~/hold``,
  ``~/start_mission``, ``~/kill`` (Trigger). A refusal is answered at once with its reason;
  ``~/arm`` and ``~/kill`` answer when the vehicle has (or after ``vehicle_call_timeout_s``);
- publishes ``flight/state`` and ``flight/step`` (std_msgs/String, reliable, transient
  local, keep last 1) on every change and at ``state_rate_hz``, nothing before the vehicle's
  phase is known; ``reference/trajectory`` windows while flying (the reference node's QoS
  and format, at ``publish_rate_hz``); ``/diagnostics`` status ``<node>: flight``;
- subscribes the odometry (``odom_topic``), ``cmd/rates_thrust`` (the commanded thrust for
  the land detector: ``linear.z`` x the vehicle's mass), ``vehicle/armed``,
  ``vehicle/landed_state`` and ``flight/goal`` (geometry_msgs/PoseStamped, in ``hold``);
- calls the vehicle's ``arm_service`` (SetBool), ``kill_service`` and ``offboard_service``
  (Trigger) from coroutines of a reentrant callback group: the single-threaded executor
  keeps publishing while a call is in flight; a missing service or a call without an
  answer within ``vehicle_call_timeout_s`` fails with a message naming it.

Parameters: :class:`~dq_nmpc_ros.ros.flight_manager_config.FlightManagerNodeConfig`, all
read-only. The node refuses to start (exit 1, the reason) for a bad value, a vehicle, arena
or mission file that does not load, a takeoff height outside an arena, or a mission that
leaves the arena when flown from its start hint. Logs ``flight_manager ready``.
"""

import math
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from std_msgs.msg import Bool, String
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from dq_nmpc_ros.algebra import yaw_of
from dq_nmpc_ros.mission.arena import load_arena
from dq_nmpc_ros.mission.manager import FlightManager
from dq_nmpc_ros.mission.mission import load_mission, start_position_hint
from dq_nmpc_ros.mission.phases import FLYING_PHASES
from dq_nmpc_ros.mission.plan import check_mission
from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import diagnostic_messages as diag_msgs
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.flight_manager_config import RANGES, FlightManagerNodeConfig
from dq_nmpc_ros.ros.params import ConfigParameters, ParameterError, run_node
from dq_nmpc_ros.ros.reference_node import reference_window
from dq_nmpc_ros.ros.throttle import LogThrottle
from dq_nmpc_ros.trajectories.config import window_times
from dq_nmpc_ros.vehicles import load_vehicle

TRIGGER_REQUESTS = ('takeoff', 'land', 'hold', 'start_mission', 'kill')


class _Answered:
    """Awaitable: a service ``future``'s result, or None once ``deadline`` (monotonic s) passed.

    A bare ``yield`` suspends the coroutine until the executor's next wake-up (at the latest
    the next update tick), so awaiting it never blocks the executor.
    """

    def __init__(self, future, deadline):
        self.future, self.deadline = future, deadline

    def __await__(self):
        while not self.future.done():
            if time.monotonic() > self.deadline:
                return None
            yield
        return self.future.result()


def load_flight_files(config):
    """``(vehicle, arena or None, mission or None)`` of ``config``; ParameterError naming why.

    With an arena: the hold after a takeoff from its floor must be inside it, and the
    mission, flown from :func:`~dq_nmpc_ros.mission.mission.start_position_hint`, too.
    """
    try:
        vehicle = load_vehicle(config.vehicle)
        arena = load_arena(config.arena_file) if config.arena_file else None
        mission = load_mission(config.mission_file) if config.mission_file else None
    except ValueError as error:
        raise ParameterError(str(error)) from error
    if arena is not None:
        hold = [0.0, 0.0, arena.floor_z_m + config.takeoff_height_m]
        low, high = arena.flight_box()
        if not low[2] <= hold[2] <= high[2]:
            raise ParameterError(f'takeoff_height_m = {config.takeoff_height_m}'
                                 f' m puts the hold outside the arena\'s heights '
                                 f'[{low[2]:g}, {high[2]:g}] m (floor + margin to ceiling - '
                                 f'margin)')
        if mission is not None:
            start, yaw = start_position_hint(mission, arena.floor_z_m)
            start[0:2] = arena.nearest_inside(start)[0:2]  # a start outside: the step's fault
            try:
                check_mission(mission, arena, start, yaw, config.core())
            except ValueError as error:
                raise ParameterError(f'mission {config.mission_file!r} from '
                                     f'its start {start.tolist()}: {error}') from error
    return vehicle, arena, mission


class FlightManagerNode(Node):
    """See the module docstring. Raises ParameterError (a ValueError) for bad parameters."""

    def __init__(self, node_name='flight_manager', **kwargs):
        super().__init__(node_name, **kwargs)
        read_only = FlightManagerNodeConfig().to_flat()
        self.params = ConfigParameters(self, FlightManagerNodeConfig, read_only, RANGES)
        self.config = c = self.params.config
        self.vehicle, self.arena, mission = load_flight_files(c)
        self.manager = FlightManager(c.core(), self.vehicle, self.arena, mission,
                                     offboard=bool(c.offboard_service), start_s=self._now_s())
        self.windows_published = 0
        self.refused_odometry = 0
        self._published = None  # (phase, step) last published
        self._throttles = {kind: LogThrottle(5.0) for kind in ('odometry', 'thrust')}
        latched = qos.FLIGHT_STATE_QOS
        self.state_pub = self.create_publisher(String, qos.TOPIC_FLIGHT_STATE, latched)
        self.step_pub = self.create_publisher(String, qos.TOPIC_FLIGHT_STEP, latched)
        self.window_pub = self.create_publisher(
            MultiDOFJointTrajectory, qos.TOPIC_REFERENCE_TRAJECTORY, qos.REFERENCE_PUBLISHER_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, qos.TOPIC_DIAGNOSTICS,
                                                     qos.DEFAULT_QOS)
        self.create_subscription(Odometry, c.odom_topic, self._on_odom, qos.LATEST_SENSOR_QOS)
        self.create_subscription(TwistStamped, qos.TOPIC_CMD_RATES_THRUST, self._on_command,
                                 qos.LATEST_SENSOR_QOS)
        self.create_subscription(Bool, qos.TOPIC_VEHICLE_ARMED, self._on_armed,
                                 qos.VEHICLE_STATE_QOS)
        self.create_subscription(String, qos.TOPIC_VEHICLE_LANDED_STATE, self._on_landed_state,
                                 latched)
        self.create_subscription(PoseStamped, qos.TOPIC_FLIGHT_GOAL, self._on_goal,
                                 qos.REFERENCE_SUBSCRIPTION_QOS)
        # The services and the vehicle calls are coroutines that stay pending while a call
        # is in flight: a group of their own keeps them from blocking the timers.
        calls = ReentrantCallbackGroup()
        self.vehicle_clients = {
            'arm': self.create_client(SetBool, c.arm_service, callback_group=calls),
            'kill': self.create_client(Trigger, c.kill_service, callback_group=calls),
            'offboard': self.create_client(Trigger, c.offboard_service, callback_group=calls)
            if c.offboard_service else None}
        self.vehicle_clients['disarm'] = self.vehicle_clients['arm']
        self.create_service(SetBool, '~/arm', self._on_arm, callback_group=calls)
        for name in TRIGGER_REQUESTS:
            request = getattr(self.manager, f'request_{name}')
            self.create_service(Trigger, f'~/{name}', self._trigger(request),
                                callback_group=calls)
        self.create_timer(1.0 / c.publish_rate_hz, self._on_update)
        self.create_timer(1.0 / c.state_rate_hz, self._on_heartbeat)
        self.get_logger().info(
            f'flight_manager ready: vehicle {self.vehicle.name}, mission '
            f'{mission.name if mission else "none"}, arena {c.arena_file or "none"}, services '
            f'{c.arm_service}, {c.kill_service}'
            + (f', {c.offboard_service}' if c.offboard_service else ''))

    def _now_s(self):
        return self.get_clock().now().nanoseconds * 1e-9

    # -- inputs ------------------------------------------------------------------------------
    def _on_odom(self, msg):
        _, state, reason = conv.odometry_to_state(msg, self.config.quaternion_tolerance)
        if state is None:
            self.refused_odometry += 1
            if self._throttles['odometry'].ready():
                self.get_logger().warning(f'refused odometry: {reason} ({self.refused_odometry}'
                                          f' so far; this line at most every 5 s)')
            return
        self.manager.on_odometry(self._now_s(), state)

    def _on_command(self, msg):
        _, thrust_n, reason = conv.twist_to_rates_thrust(msg, self.vehicle.mass_kg)
        if thrust_n is None:
            if self._throttles['thrust'].ready():
                self.get_logger().warning(f'refused command: {reason}')
            return
        self.manager.on_thrust(self._now_s(), thrust_n)

    def _on_armed(self, msg):
        self.manager.on_armed(self._now_s(), bool(msg.data))
        self._after_change()

    def _on_landed_state(self, msg):
        self.manager.on_landed_state(self._now_s(), msg.data)

    def _on_goal(self, msg):
        _, position, rotation, reason = conv.pose_stamped_to_pose(
            msg, self.config.quaternion_tolerance)
        if position is None or msg.header.frame_id not in ('', self.config.world_frame):
            reason = reason or (f'frame_id {msg.header.frame_id!r} is not world_frame '
                                f'{self.config.world_frame!r}')
            self.manager.refuse('goal', reason)
            self._after_change()
            return
        self.manager.request_goal(self._now_s(), position, yaw_of(rotation))
        self._after_change()

    # -- services ----------------------------------------------------------------------------
    async def _on_arm(self, request, response):
        answer = self.manager.request_arm(self._now_s(), bool(request.data))
        return await self._respond(answer, response)

    def _trigger(self, request_fn):
        async def serve(request, response):
            return await self._respond(request_fn(self._now_s()), response)
        return serve

    async def _respond(self, answer, response):
        """Send the answer's commands (follow-ups included), then fill ``response``."""
        self._after_change()
        while answer.command is not None:
            command = answer.command
            success, message = await self._call_vehicle(command)
            answer = self.manager.on_command_result(self._now_s(), command, success, message)
            self._after_change()
        response.success, response.message = bool(answer.success), answer.message
        return response

    async def _call_vehicle(self, command):
        """``(success, message)`` of the vehicle service for ``command`` (never raises)."""
        client = self.vehicle_clients.get(command.kind)
        name = {'kill': self.config.kill_service, 'offboard': self.config.offboard_service}.get(
            command.kind, self.config.arm_service)
        if client is None or not client.service_is_ready():
            return False, f'service {client.service_name if client else name} is not available'
        if command.kind in ('arm', 'disarm'):
            request = SetBool.Request(data=command.kind == 'arm')
        else:
            request = Trigger.Request()
        future = client.call_async(request)
        timeout = self.config.vehicle_call_timeout_s
        result = await _Answered(future, time.monotonic() + timeout)
        if result is None:
            client.remove_pending_request(future)
            return False, f'no answer from {client.service_name} within {timeout:g} s'
        return bool(result.success), result.message or ('ok' if result.success else 'refused')

    async def _send(self, command):
        """An internal command (after a landing, an abort): sent, and its result taken in."""
        success, message = await self._call_vehicle(command)
        self.manager.on_command_result(self._now_s(), command, success, message)
        self._after_change()

    # -- outputs -----------------------------------------------------------------------------
    def _on_update(self):
        now = self._now_s()
        for command in self.manager.update(now):
            self.executor.create_task(self._send, command)
        self._after_change()
        motion = self.manager.motion
        if self.manager.phase in FLYING_PHASES and motion is not None:
            local = motion.local_s(now)
            times = window_times(local, self.config.window_points, self.config.window_dt_s)
            self.window_pub.publish(reference_window(
                motion.source, local, times, self.vehicle, now, self.config.world_frame,
                self.config.body_frame))
            self.windows_published += 1

    def _after_change(self):
        """Log the manager's events; publish flight/state and flight/step if they changed."""
        events, self.manager.events = self.manager.events, []
        logger = self.get_logger()
        for level, text in events:
            # rclpy ties a severity to each logging call site: one call per severity.
            if level == 'error':
                logger.error(text)
            elif level == 'warn':
                logger.warning(text)
            else:
                logger.info(text)
        current = (self.manager.phase, self.manager.step_text)
        if current[0] is not None and current != self._published:
            self._publish_state()
            self._publish_diagnostics()

    def _publish_state(self):
        self._published = (self.manager.phase, self.manager.step_text)
        self.state_pub.publish(String(data=self._published[0]))
        self.step_pub.publish(String(data=self._published[1]))

    def _on_heartbeat(self):
        if self.manager.phase is not None:
            self._publish_state()
        self._publish_diagnostics()

    def status(self):
        """The manager's state as a flat dict (str -> bool/int/float/str), for diagnostics."""
        m = self.manager
        odometry_s = m.odometry_time_s
        values = {
            'phase': m.phase or 'unknown', 'step': m.step_text,
            'mission': m.mission.name if m.mission else '',
            'mission_file': self.config.mission_file, 'arena_file': self.config.arena_file,
            'vehicle_armed': 'unknown' if m.vehicle_armed is None else m.vehicle_armed,
            'vehicle_landed_state': m.landed_state or 'unknown',
            'pending_command': m.pending.kind if m.pending else '',
            'ground_contact': m.land_state.ground_contact,
            'maybe_landed': m.land_state.maybe_landed, 'landed': m.land_state.landed,
            'odometry_age_s': math.inf if odometry_s is None else self._now_s() - odometry_s,
            'last_refusal': m.last_refusal, 'windows_published': self.windows_published,
            'refused_odometry': self.refused_odometry,
        }
        values.update(m.counters)
        return values

    def _publish_diagnostics(self):
        values = self.status()
        phase = values['phase']
        if phase == 'unknown':
            level, message = 'warn', "waiting for the vehicle's state"
        elif phase != 'disarmed' and values['odometry_age_s'] > self.config.odom_timeout_s:
            level, message = 'error', f'{phase}: odometry lost'
        else:
            level = 'ok'
            message = phase + (f' {values["step"]}' if values['step'] else '')
        self.diagnostics_pub.publish(diag_msgs.diagnostic_array(
            self._now_s(), f'{self.get_fully_qualified_name()}: flight',
            self.get_namespace() or '/', level, message,
            {k: (round(v, 3) if isinstance(v, float) and np.isfinite(v) else v)
             for k, v in values.items()}))


def main(args=None):
    """Executable ``flight_manager``: spin until SIGINT/SIGTERM; exit 0 (1: bad parameters)."""
    return run_node(FlightManagerNode, args, 'flight_manager')


if __name__ == '__main__':
    sys.exit(main())
