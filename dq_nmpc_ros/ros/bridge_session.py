"""The ``px4_bridge``'s MAVLink session, a mixin of :class:`~.bridge_node.BridgeNode`.

Link supervision, run from the poll timer: link up/down (autopilot HEARTBEAT), PX4 mode and
arming changes (an exit from OFFBOARD counted, never undone by the bridge), the setpoint
timeout, ignored MAVLink input (logged at most every :data:`IGNORED_LOG_PERIOD_S`); the link's
``/diagnostics`` status; ``vehicle/armed`` and ``vehicle/landed_state``; the ``~/arm``,
``~/offboard`` and ``~/kill`` services (refused without a link or, for arming and OFFBOARD, a
fresh setpoint stream; else they await the COMMAND_ACK without blocking the executor). The
behaviour is in :mod:`dq_nmpc_ros.ros.bridge_node`'s docstring.

Needs from the node: ``config`` (BridgeNodeConfig), ``link`` (MavlinkLink), ``thrust_map``,
``counts`` (dict), ``diagnostics_pub``, ``_now_s()`` (the link's clock, s), the setpoint
stream's ``_last_setpoint_s`` / ``_setpoints_stopped``, ``_last_statustext``,
``_diagnostics_dirty`` (publish at the next poll), ``vehicle_state`` (a
:class:`~dq_nmpc_ros.ros.vehicle_state.VehicleStatePublisher`) and rclpy's ``get_clock`` /
``get_logger``.
"""

import math

from dq_nmpc_ros.mavlink.commands import PX4_MAIN_MODES
from dq_nmpc_ros.mavlink.telemetry import landed_state_name
from dq_nmpc_ros.ros import diagnostic_messages as diag_msgs

#: Ignored MAVLink input (malformed, foreign system) is logged at most this often (s).
IGNORED_LOG_PERIOD_S = 10.0

class _Completion:
    """Awaitable that finishes when a :class:`~dq_nmpc_ros.mavlink.commands.PendingCommand` does.

    Inside an rclpy executor task a bare ``yield`` suspends the coroutine until the
    executor's next wake-up (at the latest the next poll-timer tick), so awaiting this
    never blocks the executor.
    """

    def __init__(self, pending):
        self.pending = pending

    def __await__(self):
        while not self.pending.done:
            yield
        return self.pending.result


class BridgeSession:
    """Link supervision, link diagnostics and the command services (see the module docstring)."""

    def _init_session(self):
        self._link_status = 'waiting'  # waiting | up | down
        self._mode = None
        self._armed = None
        self._landed_state = None
        self._ignored = {}  # link counter name -> (count seen, time of the last log line)

    # -- link supervision ------------------------------------------------------------------

    def _report_ignored(self, now):
        """Log ignored MAVLink input (malformed bytes, foreign system ids).

        Per kind at most every :data:`IGNORED_LOG_PERIOD_S`; the link counters count each.
        """
        counters = self.link.counters
        foreign = f'MAVLink messages from a system id other than {self.config.target_system}'
        for name, what in (('malformed', 'malformed MAVLink data'),
                           ('unexpected_system', foreign)):
            total = getattr(counters, name)
            seen, logged_s = self._ignored.get(name, (0, -math.inf))
            if total <= seen:
                continue
            if now - logged_s >= IGNORED_LOG_PERIOD_S:
                self.get_logger().warning(
                    f'ignored {what}: {total} so far (counted in diagnostics link_{name}; this '
                    f'line at most every {IGNORED_LOG_PERIOD_S:g} s)')
                logged_s = now
            self._ignored[name] = (total, logged_s)

    def _check_setpoint_timeout(self, now):
        last = self._last_setpoint_s
        if last is None or self._setpoints_stopped:
            return
        if now - last > self.config.setpoint_timeout_s:
            self._setpoints_stopped = True
            self.counts['setpoint_timeouts'] += 1
            self._diagnostics_dirty = True
            self.get_logger().warning(
                f'no setpoint for {now - last:.2f} s (> setpoint_timeout_s = '
                f'{self.config.setpoint_timeout_s} s): not forwarding; PX4\'s offboard-loss '
                f'failsafe (COM_OF_LOSS_T) takes over')

    def _check_vehicle_state(self):
        state = self.link.state
        status = 'up' if state.connected else ('down' if state.link_lost else 'waiting')
        if status != self._link_status:
            if status == 'up':
                self.get_logger().info(
                    f'link up: PX4 heartbeat from system {self.config.target_system}'
                    + (' (recovered)' if self._link_status == 'down' else ''))
            elif status == 'down':
                self.counts['link_losses'] += 1
                self.get_logger().error(
                    f'link down: no autopilot HEARTBEAT for > {self.config.link_loss_timeout_s}'
                    f' s; arm/offboard refused')
            self._link_status = status
            self._diagnostics_dirty = True
        if not state.connected:
            return
        if self._mode is not None and state.main_mode != self._mode:
            if self._mode == PX4_MAIN_MODES['OFFBOARD']:
                self.counts['offboard_exits'] += 1
                self.get_logger().warning(
                    f'autopilot left OFFBOARD on its own (now {state.mode_name}); '
                    f'the bridge will not re-enter OFFBOARD by itself (call ~/offboard)')
            else:
                self.get_logger().info(f'PX4 mode {state.mode_name}')
            self._diagnostics_dirty = True
        if self._armed is not None and state.armed != self._armed:
            self.get_logger().info('PX4 armed' if state.armed else 'PX4 disarmed')
            self._diagnostics_dirty = True
        if state.landed_state != self._landed_state:
            self._diagnostics_dirty = True
        self._mode = state.main_mode
        self._armed = state.armed
        self._landed_state = state.landed_state

    def _update_vehicle_state(self):
        """vehicle/armed from the HEARTBEAT, vehicle/landed_state from EXTENDED_SYS_STATE.

        Nothing before the first heartbeat; the landed state is ``undefined`` while the link
        is down (the armed state stays the last one PX4 reported).
        """
        state = self.link.state
        if not state.heartbeat_count:
            return
        landed = landed_state_name(state.landed_state if state.connected else None)
        self.vehicle_state.update(state.armed, landed)

    # -- link diagnostics ------------------------------------------------------------------

    def status(self):
        """The bridge's state as a flat dict (str -> bool/int/float/str), for diagnostics."""
        now = self._now_s()
        state = self.link.state
        last = self._last_setpoint_s
        values = {
            'link': self._link_status,
            'mode': state.mode_name if state.heartbeat_count else 'unknown',
            'armed': bool(state.armed),
            'landed_state': landed_state_name(state.landed_state),
            'offboard': bool(state.offboard),
            'forwarding': last is not None and not self._setpoints_stopped,
            'setpoint_rate_hz': self.link.stream.rate_hz(now),
            'setpoint_age_s': math.inf if last is None else now - last,
            'thrust_clamps': self.thrust_map.clamp_count,
            'thrust_clamps_low': self.thrust_map.clamp_low_count,
            'thrust_clamps_high': self.thrust_map.clamp_high_count,
            'last_statustext': self._last_statustext,
        }
        values.update(self.counts)
        values.update({f'link_{k}': v for k, v in vars(self.link.counters).items()})
        timesync = self.link.timesync.status()
        values.update({k: ('' if v is None else v) for k, v in timesync.items()})
        return values

    def _publish_diagnostics(self):
        self._diagnostics_dirty = False
        values = self.status()
        if values['link'] == 'down':
            level, message = 'error', 'link down'
        elif values['link'] == 'waiting':
            level, message = 'warn', 'waiting for the autopilot heartbeat'
        elif values['offboard'] and not values['forwarding']:
            level, message = 'warn', 'link up, OFFBOARD, setpoints stopped'
        else:
            level = 'ok'
            message = f'link up, {values["mode"]}, {"armed" if values["armed"] else "disarmed"}'
        values['url'] = self.config.url
        self.diagnostics_pub.publish(diag_msgs.diagnostic_array(
            self.get_clock().now().nanoseconds * 1e-9, f'{self.get_fully_qualified_name()}: link',
            self.get_namespace() or '/', level, message, values))

    # -- services ------------------------------------------------------------------------

    def _refusal(self, need_stream):
        """Why a command must not be sent now (str), or None."""
        state = self.link.state
        if not state.connected:
            what = 'lost' if state.link_lost else 'not up yet'
            return (f'refused: MAVLink link {what} (no autopilot HEARTBEAT within '
                    f'{self.config.link_loss_timeout_s} s)')
        if need_stream:
            last = self._last_setpoint_s
            if last is None or self._setpoints_stopped or \
                    self._now_s() - last > self.config.setpoint_timeout_s:
                return (f'refused: no fresh setpoint stream on cmd/rates_thrust (none within '
                        f'setpoint_timeout_s = {self.config.setpoint_timeout_s} s)')
        return None

    async def _on_arm(self, request, response):
        """``~/arm``: SetBool data true = arm, false = disarm; awaits the COMMAND_ACK."""
        arm = bool(request.data)
        verb = 'arm' if arm else 'disarm'
        refusal = self._refusal(need_stream=arm)
        if refusal is not None:
            self.get_logger().warning(f'{verb} {refusal}')
            response.success, response.message = False, refusal
            return response
        sent_s = self._now_s()
        result = await _Completion(self.link.arm(arm, wait=False))
        response.success = bool(result.accepted)
        response.message = f'{verb}: {result.message}{self._px4_said(sent_s)}'
        self._log_outcome(response.success, f'{verb} requested: {response.message}')
        return response

    async def _on_kill(self, request, response):
        """``~/kill``: forced disarm (param2 21196), anywhere; needs only the link."""
        refusal = self._refusal(need_stream=False)
        if refusal is not None:
            self.get_logger().error(f'kill {refusal}')
            response.success, response.message = False, refusal
            return response
        self.get_logger().error('kill requested: forced disarm (MAV_CMD_COMPONENT_ARM_DISARM, '
                                'param2 21196); in the air the vehicle falls')
        sent_s = self._now_s()
        result = await _Completion(self.link.arm(False, force=True, wait=False))
        response.success = bool(result.accepted)
        response.message = f'kill: {result.message}{self._px4_said(sent_s)}'
        self.get_logger().error(f'kill: {response.message}')
        return response

    def _px4_said(self, since_s):
        """`` (PX4: <text>)`` of the latest STATUSTEXT received since ``since_s``, or ''."""
        texts = [status.text for status in self.link.statustexts
                 if status.received_s >= since_s]
        return f' (PX4: {texts[-1]})' if texts else ''

    async def _on_offboard(self, request, response):
        """``~/offboard``: request OFFBOARD (needs a > 2 Hz stream); awaits the COMMAND_ACK."""
        refusal = self._refusal(need_stream=True)
        if refusal is None:
            result = await _Completion(self.link.request_offboard(wait=False))
            response.success = bool(result.accepted)
            response.message = f'offboard: {result.message}'
        else:
            response.success, response.message = False, refusal
        self._log_outcome(response.success, f'OFFBOARD requested: {response.message}')
        return response

    def _log_outcome(self, success, text):
        # rclpy ties a severity to each logging call site: one call per severity.
        if success:
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)
