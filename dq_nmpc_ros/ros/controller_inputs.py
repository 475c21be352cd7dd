"""The controller node's input side: a mixin of ``ControllerCore``.

Odometry (``odom``) or mocap poses (``mocap/pose``, turned into a full state by
:class:`~dq_nmpc_ros.estimation.mocap.MocapStateEstimator`), references and goals in; the
checks, refusal counting, odometry timeout and the rate cap that decide when
``_control_step`` runs (the behaviour is in :mod:`dq_nmpc_ros.ros.controller_node`'s
docstring). The odometry callback calls ``_control_step`` directly: no queue, no extra hop.
Odometry and reference windows arrive as CDR bytes (raw subscriptions) and are read with
:mod:`dq_nmpc_ros.ros.cdr`; bytes in another layout go through rclpy's message.

Needs from the node: ``config`` (ControllerNodeConfig), ``vehicle``, ``controller``,
``counts`` (a Counter), ``_tick_pending``, ``_off_path`` (an OffPathQueue: reference windows
are read off the control path), ``_control_step()`` and rclpy's ``get_clock`` /
``get_logger``; the flight side's checks (:mod:`dq_nmpc_ros.ros.controller_flight`). State
(``_init_inputs``): ``_latest`` ``(stamp_s, x13, perf_counter at receipt)``, ``_reference``
``(kind, refs | ReferenceWindow, stamp_s)``: ``('hold', refs)`` or ``('trajectory' | 'goal',
ReferenceWindow)`` with the window's header stamp or the stamp of the odometry a hold or goal
was planned from,
``refused`` (count per :data:`REFUSAL_KINDS`), ``_timed_out``, ``odometry_lag_s`` (s).
"""

import collections
import math
import time

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from trajectory_msgs.msg import MultiDOFJointTrajectory

from dq_nmpc_ros.algebra import quat_from_axis_angle, yaw_of
from dq_nmpc_ros.controllers.ocp import ReferenceWindow, hover_reference
from dq_nmpc_ros.estimation.mocap import MocapStateEstimator
from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros.cdr import TrajectoryArrays, odometry_from_cdr, trajectory_arrays_from_cdr
from dq_nmpc_ros.trajectories.goal import plan_goal

#: The rate limiter's token bucket holds this many seconds of the cap (at least 2 tokens): the
#: average rate over any such span stays <= rate_cap_hz, while solves lost to a busy CPU or
#: jittery odometry can be made up right after.
TOKEN_BUCKET_SPAN_S = 0.05
REFUSAL_KINDS = ('invalid_odometry', 'wrong_frame', 'duplicate_stamp', 'out_of_order_stamp',
                 'clock_skew', 'invalid_reference', 'invalid_goal', 'outside_arena',
                 'invalid_flight_state')


class ControllerInputs:
    """Callbacks and checks of the controller's inputs (see the module docstring)."""

    def _init_inputs(self):
        self._latest = None            # (stamp_s, x13, perf_counter at receipt)
        self.odometry_lag_s = 0.0
        self._last_stamp = None
        self._last_valid_mono = None
        self._timed_out = False
        self._late_logged = False      # the late-odometry line of this outage was logged
        self._reference = None         # (kind, refs | ReferenceWindow, stamp_s)
        self._tokens = 2.0
        self._tokens_time = None
        self._mocap = MocapStateEstimator(self.config.mocap_filter_cutoff_hz)
        self.refused = dict.fromkeys(REFUSAL_KINDS, 0)
        self._logged = set()
        self._stamp_intervals = collections.deque(maxlen=200)

    def _now_s(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _refuse(self, kind, reason):
        self.refused[kind] += 1
        if kind not in self._logged:
            self._logged.add(kind)
            self.get_logger().warning(f'refused {kind.replace("_", " ")}: {reason} (further '
                                      f'refusals of this kind are only counted in diagnostics)')

    # --- messages ---------------------------------------------------------------------------
    def _frames_ok(self, what, frame_id, child_frame_id=None):
        """Refuse a message in another frame (no tf here); empty frame ids are accepted."""
        cfg = self.config
        if frame_id and frame_id != cfg.world_frame:
            self._refuse('wrong_frame', f'{what} frame_id {frame_id!r} is not world_frame '
                                        f'{cfg.world_frame!r}')
            return False
        if child_frame_id and child_frame_id != cfg.body_frame:
            self._refuse('wrong_frame', f'{what} child_frame_id {child_frame_id!r} is not '
                                        f'body_frame {cfg.body_frame!r}')
            return False
        return True

    def _on_odometry_bytes(self, data):
        """Odometry as CDR bytes: read directly (no message built on the control path)."""
        received = time.perf_counter()
        odometry = odometry_from_cdr(data)
        if odometry is None:  # another layout
            msg = self._deserialized(data, Odometry, 'invalid_odometry', 'odometry')
            if msg is not None:
                self._on_odometry(msg, received)
            return
        if self._frames_ok('odometry', odometry.frame_id, odometry.child_frame_id):
            self._take_odometry(odometry, received)

    def _deserialized(self, data, msg_type, kind, what):
        """The rclpy message of CDR ``data``, or None (refused as ``kind``)."""
        try:
            return deserialize_message(data, msg_type)
        except Exception as error:  # rclpy does not document what it raises here
            self._refuse(kind, f'{what} could not be deserialized: {error}')
            return None

    def _on_odometry(self, msg, received=None):
        """Odometry as a message (``received``: perf_counter at receipt, default now)."""
        received = time.perf_counter() if received is None else received
        if self._frames_ok('odometry', msg.header.frame_id, msg.child_frame_id):
            self._take_odometry(msg, received)

    def _take_odometry(self, msg, received):
        stamp_s, state, reason = conv.odometry_to_state(msg, self.config.quaternion_tolerance)
        if state is None:
            self._refuse('invalid_odometry', reason)
            return
        self._accept_state(stamp_s, state, received)

    def _pose(self, what, msg, kind):
        """``(stamp_s, position, rotation)`` of a PoseStamped, or None (refused as ``kind``)."""
        if not self._frames_ok(what, msg.header.frame_id):
            return None
        stamp_s, position, rotation, reason = conv.pose_stamped_to_pose(
            msg, self.config.quaternion_tolerance)
        if position is None:
            self._refuse(kind, reason)
            return None
        return stamp_s, position, rotation

    def _on_mocap_pose(self, msg):
        received = time.perf_counter()
        pose = self._pose('mocap pose', msg, 'invalid_odometry')
        if pose is None:
            return
        stamp_s, position, rotation = pose
        if not self._stamp_ok(stamp_s):
            return
        state = self._mocap.update(stamp_s, position, rotation)  # stamps checked: increasing
        self._accept_state(stamp_s, state, received, checked=True)

    def _stamp_ok(self, stamp_s):
        last = self._last_stamp
        if last is not None and stamp_s == last:
            self._refuse('duplicate_stamp', f'stamp {stamp_s:.9f} s repeats the last one')
            return False
        if last is not None and stamp_s < last:
            self._refuse('out_of_order_stamp',
                         f'stamp {stamp_s:.9f} s is older than the last one {last:.9f} s')
            return False
        limit = self.config.max_odom_age_s
        if limit > 0.0:
            skew = self._now_s() - stamp_s
            if abs(skew) > limit:
                self._refuse('clock_skew', f'stamp {stamp_s:.6f} s is {skew:+.3f} s from the '
                                           f'node clock (max_odom_age_s = {limit:g})')
                return False
        return True

    def _accept_state(self, stamp_s, state, received, checked=False):
        if not checked and not self._stamp_ok(stamp_s):
            return
        if self._last_stamp is not None:
            self._stamp_intervals.append(stamp_s - self._last_stamp)
        self._last_stamp = stamp_s
        # The measurement's age: receipt, minus how old its stamp already was (when stamps are
        # checked against the node clock at all).
        lag = max(0.0, self._now_s() - stamp_s) if self.config.max_odom_age_s > 0.0 else 0.0
        self.odometry_lag_s = lag
        gap = self._odometry_age()
        self._last_valid_mono = time.monotonic() - lag
        self._latest = (stamp_s, state, received)
        if self._reference is None:
            self._reference = self._hold(stamp_s, state)
            self.get_logger().info(
                f'first valid odometry: holding position {np.round(state[0:3], 3).tolist()} '
                f'until a reference arrives')
        if lag > self.config.odom_timeout_s:  # arrived, but already too old to act on
            self._declare_timeout()
            if not self._late_logged:  # once per outage: why it does not resume
                self._late_logged = True
                self.get_logger().warning(
                    f'odometry arrives {lag:.3f} s after its stamp (more than odom_timeout_s '
                    f'= {self.config.odom_timeout_s:g}): not acted on, setpoints stay stopped')
            return
        if self._timed_out:
            self._timed_out = False
            self._late_logged = False
            reset = gap > self.config.warm_start_reset_gap_s
            if reset:
                self.controller.reset()
            self.get_logger().info(f'odometry resumed after {gap:.3f} s: setpoints resume'
                                   f'{" (warm start reset)" if reset else ""}')
        if self.config.trigger == 'odometry' and self._rate_cap_allows():
            self._control_step()
        elif self._tick_pending:  # timer mode: a tick that waited for this odometry
            self._tick_pending = False
            self._control_step()

    def _hold(self, stamp_s, state):
        """A hold at ``state``'s position and yaw, planned from odometry stamped ``stamp_s``."""
        return ('hold', self._hold_references(state), stamp_s)

    def _hold_references(self, state):
        yaw = yaw_of(state[6:10])
        v = self.vehicle
        return hover_reference(state[0:3], quat_from_axis_angle([0.0, 0.0, 1.0], yaw),
                               v.mass_kg, v.gravity_m_s2, count=self.controller.N + 1)

    def _rate_cap_allows(self):
        now = time.monotonic()
        if self._tokens_time is not None:
            cap = self.config.rate_cap_hz
            self._tokens = min(max(2.0, cap * TOKEN_BUCKET_SPAN_S),
                               self._tokens + (now - self._tokens_time) * cap)
        self._tokens_time = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        self.counts['skipped_rate_cap'] += 1
        return False

    def _on_trajectory_bytes(self, data):
        """A reference window as CDR ``bytes``: read after the next setpoint (off_path)."""
        self._off_path.defer('reference', lambda: self._read_trajectory(data))

    def _read_trajectory(self, data):
        """Read the CDR bytes directly (ros.cdr), else through rclpy's message."""
        msg = trajectory_arrays_from_cdr(data)
        if msg is None:
            msg = self._deserialized(data, MultiDOFJointTrajectory, 'invalid_reference',
                                     'reference')
        if msg is not None:
            self._on_trajectory(msg)

    def _on_trajectory(self, msg):
        """A reference: the message or its :class:`TrajectoryArrays` (see conversions)."""
        frame_id = msg.frame_id if isinstance(msg, TrajectoryArrays) else msg.header.frame_id
        if not self._frames_ok('reference', frame_id):
            return
        samples, note = conv.trajectory_to_samples(msg, self.vehicle,
                                                   self.config.quaternion_tolerance,
                                                   joint_name=self.config.body_frame)
        if samples is None:
            self._refuse('invalid_reference', note)
            return
        if self._ignored_while_lost() or self._outside_arena('reference', samples.position,
                                                               airborne=False):
            return
        if note:
            self.counts['reference_filled'] += 1
            if 'reference_filled' not in self._logged:
                self._logged.add('reference_filled')
                self.get_logger().warning(f'reference accepted with {note}')
        if self._reference is None or self._reference[0] != 'trajectory':
            self.get_logger().info(f'tracking reference/trajectory ({len(samples)} points)')
        stamp_s = msg.stamp_s if isinstance(msg, TrajectoryArrays) else \
            conv.stamp_to_seconds(msg.header.stamp)
        self._reference = ('trajectory', ReferenceWindow(samples), stamp_s)
        self.counts['references'] += 1

    def _on_goal(self, msg):
        if self._goal_owned_by_manager():
            return
        pose = self._pose('goal', msg, 'invalid_goal')
        if pose is None:
            return
        _, position, rotation = pose
        if self._outside_arena('goal', [position], airborne=True):
            return
        if self._latest is None:
            self._refuse('invalid_goal', 'a goal needs odometry first (the move starts from '
                                         'the current pose)')
            return
        start_s, state, _ = self._latest
        cfg = self.config
        samples, duration = plan_goal(state, start_s, position, rotation, self.vehicle,
                                      cfg.goal_speed_m_s, cfg.goal_min_duration_s,
                                      hold_s=self.controller.stage_times_s[-1])
        self._reference = ('goal', ReferenceWindow(samples), start_s)
        self.get_logger().info(f'goal {np.round(position, 3).tolist()}: minimum-jerk move '
                               f'over {duration:.2f} s, then hover')

    def _references(self, stamp_s):
        kind = self._reference[0]
        if kind == 'hold':
            return self._reference[1]
        return self._reference[1].at(stamp_s + self.controller.stage_times_s)

    # --- odometry timeout -------------------------------------------------------------------
    def _odometry_age(self):
        if self._last_valid_mono is None:
            return math.inf
        return time.monotonic() - self._last_valid_mono

    def _on_watchdog(self):
        self._off_path.tick()
        if self._latest is not None and not self._timed_out and \
                self._odometry_age() > self.config.odom_timeout_s:
            self._declare_timeout()

    def _declare_timeout(self):
        if self._timed_out:
            return
        self._timed_out = True
        self.counts['odometry_timeouts'] += 1
        self.get_logger().warning(
            f'odometry timeout: no valid odometry for {self._odometry_age():.3f} s '
            f'(odom_timeout_s = {self.config.odom_timeout_s:g}); setpoints stopped')
