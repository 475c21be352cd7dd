"""The controller node: odometry and reference in, DQ-NMPC (or baseline) setpoints out.

Topics (relative names; QoS from :mod:`dq_nmpc_ros.ros.qos`):

- in ``odom`` (nav_msgs/Odometry, sensor data): pose in the world frame, twist in the body
  frame (REP 105); or ``mocap/pose`` (geometry_msgs/PoseStamped) with ``use_mocap_pose``;
- in ``reference/trajectory`` (trajectory_msgs/MultiDOFJointTrajectory, reliable): a window of
  full-state points; a new message replaces the old one; sampled (slerp for the attitude) at
  the odometry stamp plus the NMPC's stage times; past its end the last point is held;
- in ``reference/pose`` (geometry_msgs/PoseStamped, reliable): a goal: minimum-jerk move from
  the current position and yaw to the goal's position and yaw (roll/pitch level), then hover
  (refused with ``wait_for_flight_manager``); in ``flight/state`` (std_msgs/String, reliable,
  transient local; only with ``wait_for_flight_manager``): the flight manager's phase;
- out ``cmd/rates_thrust`` (TwistStamped, sensor data), ``cmd/wrench`` (WrenchStamped),
  ``predicted_path`` (nav_msgs/Path); setpoints are stamped with the stamp of the odometry
  they were computed from; after each, its record on ``controller/step``
  (:mod:`dq_nmpc_ros.ros.step_record`). Off the control path: ``/diagnostics``
  (DiagnosticArray, ~2 Hz, one status per concern:
  :mod:`dq_nmpc_ros.ros.controller_diagnostics`), ``reference/path`` and
  ``visualization/markers`` for RViz (:mod:`dq_nmpc_ros.ros.visualization`).
- The managed (lifecycle) variant is :mod:`dq_nmpc_ros.ros.controller_lifecycle_node`.

Behaviour:

- **Trigger**: by default a solve runs in the odometry callback (the setpoint is as fresh as
  the measurement). The single-threaded executor never runs two callbacks at once, and the
  odometry subscription keeps only the newest message, so a message that arrives during a
  solve is replaced by the next one. A token bucket keeps the solve rate, averaged over
  50 ms, at most ``rate_cap_hz``. With ``trigger: timer`` a timer at ``timer_rate_hz``
  solves with the latest odometry if it is new since the last solve (else the tick waits for
  the next odometry until the next tick, then counts as a ``stale_tick``: no setpoint repeats
  a stamp); a tick delayed past the next one by the scheduler is counted in
  ``missed_timer_ticks`` and never replayed.
- **Publishing**: the setpoint (``cmd/rates_thrust``) first, into a reused message; then the
  wrench, the step record, the disturbance estimate and the bookkeeping. Then one job off
  the control path (:mod:`dq_nmpc_ros.ros.off_path`): reading a new reference window (it
  arrives as CDR bytes), or, when due at its rate, the diagnostics, ``predicted_path`` (the
  newest prediction) or the RViz topics. These have no timers of their own: with no setpoint for
  ``max(0.02 s, 3 periods)`` the 20 Hz watchdog timer runs them (at most at 20 Hz).
- **Flight phases** (``wait_for_flight_manager``, default): the idle stream (thrust at its
  lower bound, zero rates, no solve) until ``flight/state`` names a phase in the air; the
  manager lost while flying -> hold in place; the arena's refusals
  (:mod:`dq_nmpc_ros.ros.controller_flight`, docs/flight.md).
- **Before the first valid odometry** nothing is published. Until a reference arrives the
  node holds the first valid odometry's position and yaw, level and at rest.
- **Odometry timeout**: no valid odometry for ``odom_timeout_s`` -> no setpoints (logged
  once per outage); fresh odometry resumes them, with the warm start reset if the gap was
  longer than ``warm_start_reset_gap_s``. The age of odometry counts from its receipt minus
  the lag of its stamp behind the node clock (when ``max_odom_age_s > 0``), so a message that
  arrives already older than ``odom_timeout_s`` neither resumes nor continues setpoints.
- **Refused input** (counted in diagnostics, each kind logged once): odometry with NaN/inf or
  a bad quaternion, messages in another frame than ``world_frame``/``body_frame`` (empty
  frame ids are accepted; there is no tf here), duplicate or out-of-order stamps, stamps
  further than ``max_odom_age_s`` from the node clock; invalid references and goals (see
  :mod:`dq_nmpc_ros.ros.conversions`). A refused reference keeps the previous one.
- **Timing**: latency from odometry receipt (``time.perf_counter`` at callback entry) to the
  setpoint publish; the same from the odometry's stamp (``stamp_latency_ms``: adds the
  sender, DDS and the executor; wall clock, not with ``use_sim_time``); the achieved control
  rate, and the solve time, in the diagnostics (with each step's times per window).
  ``missed_deadlines`` counts steps whose trigger-to-publish time exceeded one period of the
  target rate (the next odometry or timer tick was already due: a starved CPU or a long
  solve), logged at most every 10 s; ``missed_ticks`` counts solves that did not happen.
- **Solver failures** (the core's policy, :mod:`dq_nmpc_ros.controllers.nmpc`): logged once
  per episode (first failure; the safe command once; the recovery once), counted in
  ``solver_failures`` and ``safe_commands``; the status is in ``status``.
- **Parameters**: :class:`~dq_nmpc_ros.ros.node_config.ControllerNodeConfig`; weights and
  bounds retune live (``NmpcController.update_config``, next solve, no rebuild).

The log line ``controller ready`` appears once the solver is built and has solved once.

Here: the interfaces, the control step (solve, publish) and the node classes. The input side
(callbacks, checks, refusals, timeout, rate cap) is :mod:`dq_nmpc_ros.ros.controller_inputs`,
the diagnostics and RViz outputs :mod:`dq_nmpc_ros.ros.controller_diagnostics`; the pure logic
is in the core (estimation.mocap, trajectories.goal, controllers.ocp, controllers.nmpc).
"""

import collections
import functools
import math
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry, Path
from std_msgs.msg import Float64MultiArray, String
from rclpy.lifecycle import LifecyclePublisher
from rclpy.node import Node
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import MarkerArray

from dq_nmpc_ros.controllers.nmpc import NmpcController
from dq_nmpc_ros.controllers.ocp import hover_reference
from dq_nmpc_ros.controllers.sqp import USABLE_STATUSES
from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.controller_diagnostics import ControllerDiagnostics, ControllerOutputs
from dq_nmpc_ros.ros.controller_flight import ControllerFlight, step_record_message
from dq_nmpc_ros.ros.controller_inputs import ControllerInputs
from dq_nmpc_ros.ros.flight_gate import IDLE
from dq_nmpc_ros.ros.disturbance_topic import DisturbancePublisher
from dq_nmpc_ros.ros.node_config import (
    CONTROLLER_RANGES, CONTROLLER_READ_ONLY, ControllerNodeConfig,
)
from dq_nmpc_ros.ros.off_path import OffPathQueue
from dq_nmpc_ros.ros.params import ConfigParameters, ParameterError, run_node
from dq_nmpc_ros.ros.step_record import FLAG_ESTIMATOR_FROZEN, FLAG_SAFE, TOPIC_CONTROLLER_STEP
from dq_nmpc_ros.ros.throttle import LogThrottle
from dq_nmpc_ros.vehicles import load_vehicle

#: Rate (Hz) of the odometry watchdog that logs timeouts and, while no setpoints flow, runs
#: the off-path jobs (so then no periodic output runs faster than this).
WATCHDOG_RATE_HZ = 20.0
#: Off-path jobs (:mod:`dq_nmpc_ros.ros.off_path`) run at once when no setpoint was published
#: for this many periods of the target rate, and at least this long (s).
OFF_PATH_IDLE_PERIODS = 3.0
OFF_PATH_IDLE_MIN_S = 0.02


class ControllerCore(ControllerInputs, ControllerFlight, ControllerOutputs):
    """The controller's behaviour, shared by :class:`ControllerNode` and the lifecycle node.

    A mixin for an rclpy ``Node`` (or ``LifecycleNode``): :meth:`_declare` declares and
    validates the parameters, :meth:`_build` loads the vehicle and builds, compiles and warms
    up the solver, :meth:`_create_interfaces` creates the topics and timers (setpoint and RViz
    publishers from ``make_publisher``), :meth:`_destroy_interfaces` removes them. No solve
    runs while ``_active`` is False. Inputs: :class:`ControllerInputs`; flight phases, arena
    and the per-step record: :class:`ControllerFlight`; off-path outputs:
    :class:`ControllerOutputs`.
    """

    _active = True
    controller = None

    def _declare(self):
        self.params = ConfigParameters(self, ControllerNodeConfig, CONTROLLER_READ_ONLY,
                                       CONTROLLER_RANGES, apply=self._apply_config)
        self.config = self.params.config

    def _build(self):
        """Vehicle, arena, solver (built, compiled), warm-up solve, state (ParameterError)."""
        cfg = self.config
        try:
            self.vehicle = load_vehicle(cfg.vehicle)
        except ValueError as error:
            raise ParameterError(f'vehicle: {error}') from error
        self._load_arena()
        self.get_logger().info(f'building the {cfg.nmpc.controller_type} NMPC '
                               f'(N = {cfg.nmpc.horizon_steps}, {cfg.nmpc.qp_solver}) for '
                               f'{self.vehicle.name}')
        arena_text = 'no arena' if self.arena is None else f'arena {cfg.arena_file}'
        self.get_logger().info(f'the OCP keeps the prediction in: {arena_text}')
        try:
            self.controller = NmpcController(cfg.nmpc, self.vehicle, arena=self.arena)
        except ValueError as error:  # e.g. an arena with a QP back end that cannot take it
            raise ParameterError(f'arena_file: {error}') from error
        self._warm_up()
        self._init_state()
        self._diagnostics = ControllerDiagnostics(self.get_fully_qualified_name(),
                                                  self.get_namespace())

    def _create_interfaces(self, make_publisher):
        """Publishers, subscriptions and timers.

        ``make_publisher(type, topic, qos, **options)`` makes the setpoint and RViz publishers
        (``/diagnostics`` is always a plain publisher). None has rclpy's default QoS-event
        handlers (:data:`~dq_nmpc_ros.ros.qos.QUIET_PUBLISHER_EVENTS`).
        """
        cfg = self.config
        make_publisher = functools.partial(make_publisher,
                                           event_callbacks=qos.QUIET_PUBLISHER_EVENTS)
        self.pub_rates = make_publisher(TwistStamped, qos.TOPIC_CMD_RATES_THRUST, qos.SENSOR_QOS)
        self.pub_wrench = make_publisher(WrenchStamped, qos.TOPIC_CMD_WRENCH, qos.SENSOR_QOS)
        self.pub_path = make_publisher(Path, qos.TOPIC_PREDICTED_PATH, qos.DEFAULT_QOS)
        self.pub_reference_path = make_publisher(Path, qos.TOPIC_REFERENCE_PATH,
                                                 qos.DEFAULT_QOS)
        self.pub_markers = make_publisher(MarkerArray, qos.TOPIC_MARKERS, qos.DEFAULT_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, qos.TOPIC_DIAGNOSTICS,
                                              qos.DEFAULT_QOS,
                                              event_callbacks=qos.QUIET_PUBLISHER_EVENTS)
        self.pub_disturbance = DisturbancePublisher(make_publisher, qos.SENSOR_QOS,
                                                    cfg.predicted_path_rate_hz, cfg.body_frame)
        self.pub_step = make_publisher(Float64MultiArray, TOPIC_CONTROLLER_STEP,
                                       qos.STEP_RECORD_QOS)
        self._publishers = [self.pub_rates, self.pub_wrench, self.pub_path,
                            self.pub_reference_path, self.pub_markers, self.pub_diag,
                            self.pub_disturbance.publisher, self.pub_step]
        if cfg.use_mocap_pose:
            odometry = self.create_subscription(PoseStamped, qos.TOPIC_MOCAP_POSE,
                                                self._on_mocap_pose, qos.LATEST_SENSOR_QOS)
        else:
            # Raw: the odometry is read from its CDR bytes (dq_nmpc_ros.ros.cdr).
            odometry = self.create_subscription(Odometry, qos.TOPIC_ODOM,
                                                self._on_odometry_bytes,
                                                qos.sensor_qos(cfg.odom_queue_depth), raw=True)
        self._subscriptions_made = [
            odometry,
            # Raw: the take copies CDR bytes; the message is built off the control path.
            self.create_subscription(MultiDOFJointTrajectory, qos.TOPIC_REFERENCE_TRAJECTORY,
                                     self._on_trajectory_bytes, qos.REFERENCE_SUBSCRIPTION_QOS,
                                     raw=True),
            self.create_subscription(PoseStamped, qos.TOPIC_REFERENCE_POSE, self._on_goal,
                                     qos.REFERENCE_SUBSCRIPTION_QOS)]
        if cfg.wait_for_flight_manager:
            self._subscriptions_made.append(self.create_subscription(
                String, qos.TOPIC_FLIGHT_STATE, self._on_flight_state, qos.FLIGHT_STATE_QOS))
        self._timers_made = []
        if cfg.trigger == 'timer':
            # A plain timer: rcl moves a late timer's next call to the next future period, so a
            # tick the scheduler delayed past its successor is missed (counted), never replayed.
            self._control_period_s = 1.0 / cfg.timer_rate_hz
            self._last_tick = None
            self._timers_made.append(self.create_timer(self._control_period_s,
                                                       self._on_control_timer))
        # Odometry stamps compare with time.time() unless the node runs on simulated time.
        self._stamps_on_wall_clock = not self.get_parameter('use_sim_time').value
        # Messages reused by the control path (filled in place: no allocation per step).
        self._twist_msg = TwistStamped()
        self._wrench_msg = WrenchStamped()
        self._path_msg = Path()
        self._step_msg = step_record_message()
        # Periodic outputs run after setpoints (off_path), not from timers of their own; the
        # watchdog's timer serves them while no setpoints flow.
        self._off_path.every('predicted_path', 1.0 / cfg.predicted_path_rate_hz,
                             self._publish_path)
        self._off_path.every('diagnostics', 1.0 / cfg.diagnostics_rate_hz,
                             self._publish_diagnostics)
        if cfg.publish_visualization:
            self._off_path.every('visualization', 1.0 / cfg.visualization_rate_hz,
                                 self._publish_visualization)
        self._timers_made.append(self.create_timer(1.0 / WATCHDOG_RATE_HZ, self._on_watchdog))
        self.get_logger().info(
            f'controller ready: {cfg.nmpc.controller_type} NMPC, trigger {cfg.trigger} '
            f'({cfg.timer_rate_hz if cfg.trigger == "timer" else cfg.rate_cap_hz:g} Hz'
            f'{"" if cfg.trigger == "timer" else " cap"}), frames {cfg.world_frame}/'
            f'{cfg.body_frame}')

    def _destroy_interfaces(self):
        """Remove what :meth:`_create_interfaces` made (idempotent)."""
        for timer in getattr(self, '_timers_made', ()):
            self.destroy_timer(timer)
        for subscription in getattr(self, '_subscriptions_made', ()):
            self.destroy_subscription(subscription)
        for publisher in getattr(self, '_publishers', ()):
            if isinstance(publisher, LifecyclePublisher):
                self.destroy_lifecycle_publisher(publisher)
            else:
                self.destroy_publisher(publisher)
        self._timers_made, self._subscriptions_made, self._publishers = [], [], []
        if getattr(self, '_off_path', None) is not None:
            self._off_path.clear()

    # --- set-up -----------------------------------------------------------------------------
    def _warm_up(self):
        """One solve at hover so that the first real step does not pay for lazy set-up."""
        v = self.vehicle
        x = np.concatenate([[0.0, 0.0, 1.0], np.zeros(3), [1.0, 0.0, 0.0, 0.0], np.zeros(3)])
        refs = hover_reference([0.0, 0.0, 1.0], mass_kg=v.mass_kg, gravity=v.gravity_m_s2,
                               count=self.controller.N + 1)
        self.controller.step(x, refs, 0.0)
        self.controller.reset()

    def _init_state(self):
        self._init_inputs()
        self.counts = collections.Counter()
        # (step_ms, latency_ms, safe, failed, stamp_latency_ms) since the last diagnostics
        self._window = []
        self._diag_time = time.monotonic()
        self._diag_published = 0
        self._diag_timeouts = 0
        self._diag_had_odometry = False
        self.missed_ticks = 0
        self._failure_steps = 0        # failed solves in the current failure episode
        self._deadline_log = LogThrottle(10.0)
        self._deadline_ms = 1e3 / (self.config.timer_rate_hz if self.config.trigger == 'timer'
                                   else self.config.rate_cap_hz)
        self._safe_logged = False
        self._last_command = None
        self._path_pending = None      # stamp (s) of a prediction not yet published
        self._last_solved_stamp = None
        self._tick_pending = False     # timer mode: a tick waiting for new odometry
        self._off_path = OffPathQueue(max(OFF_PATH_IDLE_MIN_S, OFF_PATH_IDLE_PERIODS
                                          * self._deadline_ms * 1e-3))
        self._init_flight()

    def _apply_config(self, config):
        """Take a validated new config live (ValueError if it needs a rebuild)."""
        if self.controller is not None:  # built (a lifecycle node may not be configured)
            if config.nmpc != self.config.nmpc:
                self.controller.update_config(config.nmpc)
            self._mocap.cutoff_hz = config.mocap_filter_cutoff_hz
            self._apply_flight_config(config)
        rate_changed = config.predicted_path_rate_hz != self.config.predicted_path_rate_hz
        self.config = config
        if rate_changed and getattr(self, '_timers_made', None):  # interfaces exist
            self._off_path.every('predicted_path', 1.0 / config.predicted_path_rate_hz,
                                 self._publish_path)

    # --- control ----------------------------------------------------------------------------
    def _on_control_timer(self):
        """One tick: solve with the latest odometry, if it is new since the last solve.

        A tick without new odometry waits for it until the next tick (the odometry callback
        serves it), else it is counted in ``stale_ticks``: a setpoint never repeats a stamp.
        Ticks the scheduler delayed past the next one are counted in ``missed_timer_ticks``
        (rcl skips them; they are not replayed).
        """
        started = time.perf_counter()
        if self._last_tick is not None:
            skipped = int((started - self._last_tick) / self._control_period_s + 0.5) - 1
            if skipped > 0:
                self.counts['missed_timer_ticks'] += skipped
        self._last_tick = started
        if self._tick_pending:
            self.counts['stale_ticks'] += 1
            self._tick_pending = False
        if self._latest is None:
            return
        if self._odometry_age() > self.config.odom_timeout_s:
            self._declare_timeout()
            return
        if self._latest[0] == self._last_solved_stamp:
            self._tick_pending = True
            return
        self._control_step(started)

    def _control_step(self, started=None):
        """One solve (or idle setpoint) and publish; ``started``: the trigger's perf_counter."""
        if not self._active:  # an inactive lifecycle node: no solve, no setpoint
            return
        stamp_s, state, received = self._latest
        started = received if started is None else started
        self._last_solved_stamp = stamp_s
        mode = self._flight_mode(stamp_s, state)
        if mode == IDLE:  # no solve: the idle stream (controller_flight)
            command = self._idle_command
            flags = self._step_flags(mode, reset=True)
        else:
            flags = self._step_flags(mode, reset=self.controller.solver.w is None)
            # The prediction is converted only when the path timer publishes it.
            command = self.controller.step(
                state, self._references(stamp_s), stamp_s, predict=False,
                estimate_disturbance=not flags & FLAG_ESTIMATOR_FROZEN)
            rates, torque = command.body_rates_rad_s, command.torque_n_m
            if not all(map(math.isfinite, (command.thrust_n,
                                           command.collective_acceleration_m_s2, rates[0],
                                           rates[1], rates[2], torque[0], torque[1],
                                           torque[2]))):
                self.counts['nonfinite_commands'] += 1  # guaranteed by the controller
                return
            if command.safe:
                flags |= FLAG_SAFE
        # The setpoint first (the critical path ends at its publish); the rest after.
        # Setpoints carry the stamp of the odometry they were computed from (not now()): a
        # consumer can pair each command with its measurement (bag playback, latency) and
        # judge its age by the measurement's age.
        cfg = self.config
        self.pub_rates.publish(conv.command_to_twist(command, stamp_s, cfg.body_frame,
                                                     self._twist_msg))
        published = time.perf_counter()
        published_wall_s = time.time()  # against the stamp (this host's clock; not sim time)
        if cfg.publish_wrench:
            self.pub_wrench.publish(conv.command_to_wrench(command, stamp_s, cfg.body_frame,
                                                           self._wrench_msg))
        latency_ms = (published - received) * 1e3
        self._publish_step_record(stamp_s, mode, command.stats.status, command.stats.step_ms,
                                  latency_ms, flags)
        self.pub_disturbance.maybe_publish(self.controller, state, stamp_s)
        if mode == IDLE:
            self.counts['setpoints'] += 1
            self.counts['idle_setpoints'] += 1
            self._last_command = command
        else:
            self._record(command, latency_ms, (published_wall_s - stamp_s) * 1e3
                         if self._stamps_on_wall_clock else math.nan)
        self._check_deadline((published - started) * 1e3)
        # The safe command and the idle stream have no prediction; else the iterate stays
        # until the next step.
        self._path_pending = None if command.safe or mode == IDLE else stamp_s
        self._off_path.after_publish()

    def _publish_path(self):
        """The newest prediction on ``predicted_path`` (an off-path job at its rate).

        The controller's iterate is the last step's solution: callbacks never overlap.
        """
        stamp_s, self._path_pending = self._path_pending, None
        if stamp_s is not None and self.config.publish_predicted_path and \
                self.controller.solver.w is not None:  # (None after a warm-start reset)
            self.pub_path.publish(conv.predicted_path(
                self.controller.predicted_states(), stamp_s, self.controller.config.step_s,
                self.config.world_frame, self._path_msg))

    def _check_deadline(self, step_ms):
        """Count a missed deadline (``step_ms``: trigger to publish, ms).

        Missed: longer than one period of the target rate (as of the last diagnostics), so the
        next odometry or timer tick was already due. Logged at most every 10 s.
        """
        period_ms = self._deadline_ms  # refreshed with the diagnostics (no median per step)
        if step_ms <= period_ms:
            return
        self.counts['missed_deadlines'] += 1
        if self._deadline_log.ready():
            self.get_logger().warning(
                f'missed deadline: control step took {step_ms:.1f} ms > {period_ms:.1f} ms '
                f'(one period at {1e3 / period_ms:.0f} Hz); {self.counts["missed_deadlines"]} '
                f'so far (counted in diagnostics missed_deadlines; this line at most every '
                f'10 s)')

    def _record(self, command, latency_ms, stamp_latency_ms=math.nan):
        self.counts['setpoints'] += 1
        status = command.stats.status
        failed = status not in USABLE_STATUSES  # max_iter / line_search_failed: a usable iterate
        if failed:
            self.counts['solver_failures'] += 1
            if self._failure_steps == 0:
                self.get_logger().warning(
                    f'solver failure ({status}): commanding from the shifted previous solution; '
                    f'after {self.controller.config.max_consecutive_failures} in a row the safe '
                    f'hover/level command (further failures counted in diagnostics)')
            self._failure_steps += 1
        if command.safe:
            self.counts['safe_commands'] += 1
            if not self._safe_logged:
                self._safe_logged = True
                self.get_logger().error(
                    f'safe fallback command (levelling; minimum thrust beyond 90° tilt) after '
                    f'{self._failure_steps} failed solves')
        if not failed and self._failure_steps:
            self.get_logger().info(f'solver recovered after {self._failure_steps} failed '
                                   f'solve(s): NMPC commands resume')
            self._failure_steps = 0
            self._safe_logged = False
        self._last_command = command
        self._window.append((command.stats.step_ms, latency_ms, command.safe,
                             failed, stamp_latency_ms))


class ControllerNode(ControllerCore, Node):
    """See the module docstring. Raises ValueError (ParameterError) for bad parameters."""

    def __init__(self, node_name='controller', **kwargs):
        super().__init__(node_name, **kwargs)
        self._declare()
        self._build()
        self._create_interfaces(self.create_publisher)


def main(args=None):
    """Executable ``controller``: spin until SIGINT/SIGTERM; exit code 0 (1: bad parameters)."""
    return run_node(ControllerNode, args, 'controller')


if __name__ == '__main__':
    sys.exit(main())
