"""The controller's diagnostics: one ``DiagnosticStatus`` per concern, each with its level.

Published on the absolute ``/diagnostics`` topic (what ``diagnostic_aggregator`` and
``rqt_robot_monitor`` read), one ``DiagnosticArray`` per diagnostics tick. Every status has
``hardware_id`` = the node's namespace (``/`` without one), so that namespaced vehicles stay
apart, and the name ``<fully qualified node name>: <concern>``:

Concerns and their levels (first match):

- ``solver``: OK "inactive" (an inactive lifecycle node); STALE no command yet; OK "idle
  stream" (the last setpoint was the idle stream: status ``idle``); ERROR a safe
  fallback command in this window; WARN solver failures in this window; else OK. Keys:
  status, rates, latency and solve-time percentiles, iterations, KKT, counters; and each
  step's times of the window (``solve_ms_window``, ``latency_ms_window``,
  ``stamp_latency_ms_window``: space-separated ms, in step order) so that a reader can pool
  windows into exact percentiles. ``latency_ms``: odometry callback entry to the setpoint's
  publish; ``stamp_latency_ms``: the odometry's ``header.stamp`` to the publish (wall clock;
  nan with ``use_sim_time``; meaningful when the odometry is stamped by this host's clock,
  as the sim node does: it adds the sender's and DDS's delivery and the executor's wait).
- ``odometry``: WARN waiting for odometry; ERROR odometry timeout (setpoints stopped); WARN
  odometry refused in this window; else OK. Keys: age, lag, timeouts, refusals per kind.
- ``reference``: STALE no odometry yet; WARN a reference or goal refused in this window;
  WARN holding the first pose (no reference yet); else OK "tracking trajectory|goal".
- ``disturbance estimate``: :func:`disturbance_status` (OK "no disturbance estimator" when
  the controller's commands carry no estimate).
- ``flight`` (the flight phases, :mod:`dq_nmpc_ros.ros.controller_flight`): OK "no flight
  manager" without ``wait_for_flight_manager``; ERROR the manager is lost (holding); WARN a
  ``flight/state`` refused in this window; WARN no ``flight/state`` yet (idle stream); else OK
  with the phase and what the controller does in it. Keys: :data:`FLIGHT_KEYS`.

The window is the time since the previous diagnostics tick; counters are cumulative.
"""

import math
import time

import numpy as np

from dq_nmpc_ros.ros import diagnostic_messages as diag_msgs
from dq_nmpc_ros.ros import visualization as viz
from dq_nmpc_ros.ros.disturbance_topic import disturbance_diagnostics

SOLVER_KEYS = (
    'status', 'safe', 'trigger', 'control_rate_hz', 'setpoints_published', 'target_rate_hz',
    'missed_ticks', 'missed_timer_ticks', 'stale_ticks', 'missed_deadlines',
    'nonfinite_commands', 'solve_ms_p50', 'solve_ms_p99',
    'latency_ms_p50', 'latency_ms_p99', 'stamp_latency_ms_p50', 'stamp_latency_ms_p99',
    'solve_ms_window', 'latency_ms_window', 'stamp_latency_ms_window', 'sqp_iterations',
    'qp_iterations', 'kkt_residual', 'solver_failures', 'safe_commands', 'window_failures',
    'skipped_rate_cap')
#: Decimals of the per-step times (ms) in the ``*_window`` keys: 10 µs, finer than the clocks'
#: jitter here; a reader pools the windows into exact percentiles (:func:`window_samples`).
WINDOW_DECIMALS = 2
ODOMETRY_KEYS = (
    'odometry_age_s', 'odometry_lag_s', 'odometry_timed_out', 'odometry_timeouts',
    'refused_invalid_odometry', 'refused_wrong_frame', 'refused_duplicate_stamp',
    'refused_out_of_order_stamp', 'refused_clock_skew')
REFERENCE_KEYS = ('reference', 'references_received', 'references_filled',
                  'refused_invalid_reference', 'refused_invalid_goal', 'refused_outside_arena')
#: ``mode``: idle, track or lost (flight_gate); ``flight_state_age_s``: since the last valid
#: ``flight/state`` (inf: none yet); ``arena``: ``arena_file`` or ``none``.
FLIGHT_KEYS = ('wait_for_flight_manager', 'phase', 'mode', 'flight_manager_seen',
               'flight_state_age_s', 'manager_lost', 'manager_losses', 'idle_setpoints',
               'estimator_frozen', 'references_while_manager_lost', 'arena',
               'refused_invalid_flight_state')
CONCERNS = ('solver', 'odometry', 'reference', 'disturbance estimate', 'flight')
#: Fields of a ControlCommand that hold a disturbance estimate (read when they exist):
#: force (3,) N in the world frame, torque (3,) N·m in the body frame.
DISTURBANCE_FORCE_FIELD = 'disturbance_force_n'
DISTURBANCE_TORQUE_FIELD = 'disturbance_torque_n_m'
#: The estimator's clamp counter among its diagnostics keys (ros/disturbance_topic.py).
CLAMPS_KEY = 'disturbance_clamps'


def hardware_id(namespace):
    """The ``hardware_id`` of a node in ``namespace`` (its namespace, ``/`` for none)."""
    return namespace or '/'


def _vector(command, field):
    value = getattr(command, field, None) if command is not None else None
    if value is None:
        return None
    value = np.asarray(value, dtype=float).reshape(-1)
    return value if value.size == 3 else None


def disturbance_estimate(command):
    """``(force (3,) N world, torque (3,) N·m body)`` of ``command``, or None.

    None when the command has no such fields (no estimator) or they are None.
    """
    force = _vector(command, DISTURBANCE_FORCE_FIELD)
    if force is None:
        return None
    torque = _vector(command, DISTURBANCE_TORQUE_FIELD)
    return force, np.zeros(3) if torque is None else torque


def disturbance_status(command, estimator_values=None, clamps_grew=0):
    """``(level, message, values)`` of the disturbance estimate carried by ``command``.

    ``estimator_values``: the controller's flat estimator keys
    (:func:`dq_nmpc_ros.ros.disturbance_topic.disturbance_diagnostics`), the values when given
    (else the command's force and torque as ``force_<axis>_n``, ``torque_<axis>_n_m``);
    ``clamps_grew``: estimates clamped in this window. OK "no disturbance estimator" when the
    command has no estimate fields; ERROR when the estimate is not finite; WARN when estimates
    were clamped in this window; OK with the force's magnitude otherwise.
    """
    estimate = disturbance_estimate(command)
    if estimate is None:
        return 'ok', 'no disturbance estimator', {'estimator': False}
    force, torque = estimate
    values = {'estimator': True}
    if estimator_values:  # the same estimate, with drag, thrust error and counters
        values.update(estimator_values)
    else:
        values.update({f'force_{a}_n': float(v) for a, v in zip('xyz', force)})
        values.update({f'torque_{a}_n_m': float(v) for a, v in zip('xyz', torque)})
    if not (np.all(np.isfinite(force)) and np.all(np.isfinite(torque))):
        return 'error', 'disturbance estimate not finite', values
    if clamps_grew:
        return 'warn', f'{clamps_grew} estimate(s) clamped', values
    return 'ok', f'|force| {float(np.linalg.norm(force)):.3f} N', values


class ControllerDiagnostics:
    """Splits the controller's flat diagnostics values into the concerns' statuses.

    ``node_name``: the fully qualified node name; ``namespace``: the node's namespace.
    :meth:`statuses` remembers the refusal counters between calls (for "in this window").
    """

    def __init__(self, node_name, namespace):
        self.node_name = node_name
        self.hardware_id = hardware_id(namespace)
        self._previous = {}

    def _grew(self, values, keys):
        """Sum of the increases of counters ``keys`` since the previous call."""
        return sum(int(values[k]) - int(self._previous.get(k, 0)) for k in keys)

    def levels(self, values, has_odometry, timed_out, window_safe, command, active=True):
        """``{concern: (level, message)}`` for the flat ``values`` (see the module docstring).

        ``has_odometry``: a valid odometry was received; ``timed_out``: odometry timed out;
        ``window_safe``: a safe command was published in this window; ``command``: the last
        ControlCommand or None; ``active``: False for an inactive lifecycle node.
        """
        refused_odometry = self._grew(values, ODOMETRY_KEYS[4:])
        refused_reference = self._grew(values, REFERENCE_KEYS[3:])
        out = {}
        if not active:
            out['solver'] = ('ok', 'inactive (lifecycle): no setpoints')
        elif command is None:
            out['solver'] = ('stale', 'no command yet')
        elif values['status'] == 'idle':
            out['solver'] = ('ok', f'idle stream at {values["control_rate_hz"]:.0f} Hz (no '
                                   f'solve)')
        elif window_safe:
            out['solver'] = ('error', 'safe fallback command (solver failures)')
        elif values['window_failures']:
            out['solver'] = ('warn', f'solver failures ({values["status"]})')
        else:
            out['solver'] = ('ok', f'NMPC at {values["control_rate_hz"]:.0f} Hz')
        if not has_odometry:
            out['odometry'] = ('warn', 'waiting for odometry')
        elif timed_out:
            out['odometry'] = ('error', 'odometry timeout: setpoints stopped')
        elif refused_odometry:
            out['odometry'] = ('warn', f'{refused_odometry} odometry message(s) refused')
        else:
            age = values['odometry_age_s']
            age_text = f'{age * 1e3:.0f} ms' if math.isfinite(age) else 'n/a'
            out['odometry'] = ('ok', f'fresh (age {age_text})')
        reference = values['reference']
        if reference == 'none':
            out['reference'] = ('stale', 'no odometry yet')
        elif refused_reference:
            out['reference'] = ('warn', f'{refused_reference} reference(s) or goal(s) refused')
        elif reference == 'hold':
            out['reference'] = ('warn', 'no reference yet: holding the first odometry pose')
        else:
            out['reference'] = ('ok', f'tracking {reference}')
        out['flight'] = self._flight_level(values)
        self._previous = dict(values)
        return out

    def _flight_level(self, values):
        """``(level, message)`` of the flight concern (see the module docstring)."""
        if not values['wait_for_flight_manager']:
            return 'ok', 'no flight manager: tracking from the first odometry'
        phase = values['phase']
        if values['manager_lost']:
            return 'error', f'flight manager lost in phase {phase}: holding position'
        refused = self._grew(values, ('refused_invalid_flight_state',))
        if refused:
            return 'warn', f'{refused} flight/state message(s) refused'
        if phase == 'none':
            return 'warn', 'no flight/state yet: idle stream'
        if values['mode'] == 'idle':
            return 'ok', f'phase {phase}: idle stream'
        frozen = values['estimator_frozen']
        return 'ok', f'phase {phase}: NMPC' + (
            ' (disturbance estimate frozen until airborne)' if frozen else '')

    def statuses(self, values, has_odometry, timed_out, window_safe, command, active=True,
                 estimator_values=None):
        """The DiagnosticStatus list (order of :data:`CONCERNS`); arguments of :meth:`levels`.

        ``estimator_values``: the estimator's flat keys for the disturbance status (or None).
        """
        clamps = int((estimator_values or {}).get(CLAMPS_KEY, 0))
        clamps_grew = clamps - int(self._previous.get(CLAMPS_KEY, 0))
        levels = self.levels(values, has_odometry, timed_out, window_safe, command, active)
        self._previous[CLAMPS_KEY] = clamps
        keys = {'solver': SOLVER_KEYS, 'odometry': ODOMETRY_KEYS, 'reference': REFERENCE_KEYS,
                'flight': FLIGHT_KEYS}
        out = []
        for concern in CONCERNS:
            if concern == 'disturbance estimate':
                level, message, concern_values = disturbance_status(command, estimator_values,
                                                                    clamps_grew)
            else:
                level, message = levels[concern]
                concern_values = {k: values[k] for k in keys[concern]}
            out.append(diag_msgs.diagnostic_status(f'{self.node_name}: {concern}',
                                                   self.hardware_id, level, message,
                                                   concern_values))
        return out


def _percentile(values, q):
    values = [v for v in values if math.isfinite(v)]
    return float(np.percentile(values, q)) if values else float('nan')


def format_window(values):
    """Per-step times (ms) as a ``*_window`` value: space-separated, finite ones only."""
    return ' '.join(f'{v:.{WINDOW_DECIMALS}f}' for v in values if math.isfinite(v))


def window_samples(text):
    """The times (ms, ``list`` of float) of a ``*_window`` value; [] if empty or malformed."""
    try:
        return [float(v) for v in str(text).split()]
    except ValueError:
        return []


class ControllerOutputs:
    """The controller node's off-path outputs, a mixin of ``ControllerCore``.

    The diagnostics values and the RViz topics (see :mod:`dq_nmpc_ros.ros.visualization`):
    both are off-path jobs (:mod:`dq_nmpc_ros.ros.off_path`), run after a setpoint's publish
    or, with no setpoints, from the watchdog timer.
    """

    def target_rate_hz(self):
        """The rate the controller should achieve (Hz).

        Timer mode: ``timer_rate_hz``. Odometry mode: ``min(rate_cap_hz, odometry rate)``, the
        odometry rate from the median interval of consecutive accepted stamps.
        """
        if self.config.trigger == 'timer':
            return self.config.timer_rate_hz
        if not self._stamp_intervals:
            return self.config.rate_cap_hz
        interval = float(np.median(self._stamp_intervals))
        return min(self.config.rate_cap_hz, 1.0 / interval) if interval > 0 else \
            self.config.rate_cap_hz

    def diagnostics_values(self):
        """The current diagnostics as one flat dict (split by concern on ``/diagnostics``)."""
        now = time.monotonic()
        elapsed = max(now - self._diag_time, 1e-9)
        window = self._window
        rate = (self.counts['setpoints'] - self._diag_published) / elapsed
        step_ms = [w[0] for w in window]
        latency_ms = [w[1] for w in window]
        stamp_latency_ms = [w[4] for w in window]
        command = self._last_command
        stats = command.stats if command is not None else None
        values = {
            'status': stats.status if stats else 'no_command',
            'safe': bool(command.safe) if command else False,
            'trigger': self.config.trigger,
            'reference': self._reference[0] if self._reference else 'none',
            'control_rate_hz': rate,
            'setpoints_published': self.counts['setpoints'],
            'target_rate_hz': self.target_rate_hz(),
            'missed_ticks': self.missed_ticks,
            'missed_timer_ticks': self.counts['missed_timer_ticks'],
            'stale_ticks': self.counts['stale_ticks'],
            'missed_deadlines': self.counts['missed_deadlines'],
            'nonfinite_commands': self.counts['nonfinite_commands'],
            'solve_ms_p50': _percentile(step_ms, 50),
            'solve_ms_p99': _percentile(step_ms, 99),
            'latency_ms_p50': _percentile(latency_ms, 50),
            'latency_ms_p99': _percentile(latency_ms, 99),
            'stamp_latency_ms_p50': _percentile(stamp_latency_ms, 50),
            'stamp_latency_ms_p99': _percentile(stamp_latency_ms, 99),
            'solve_ms_window': format_window(step_ms),
            'latency_ms_window': format_window(latency_ms),
            'stamp_latency_ms_window': format_window(stamp_latency_ms),
            'sqp_iterations': stats.sqp_iterations if stats else 0,
            'qp_iterations': stats.qp_iterations if stats else 0,
            'kkt_residual': float(stats.kkt_max) if stats else float('nan'),
            'solver_failures': self.counts['solver_failures'],
            'safe_commands': self.counts['safe_commands'],
            'window_failures': sum(1 for w in window if w[3]),
            'odometry_age_s': self._odometry_age(),
            'odometry_lag_s': self.odometry_lag_s,
            'odometry_timed_out': self._timed_out,
            'odometry_timeouts': self.counts['odometry_timeouts'],
            'skipped_rate_cap': self.counts['skipped_rate_cap'],
            'references_received': self.counts['references'],
            'references_filled': self.counts['reference_filled'],
        }
        values.update({f'refused_{kind}': count for kind, count in self.refused.items()})
        values.update(self.flight_values())
        return values

    def _count_missed_ticks(self):
        """Add this window's shortfall (target rate x duration - setpoints) to missed_ticks.

        Only windows with odometry throughout and no timeout count: a missed tick is a solve
        the controller should have done but did not (busy CPU, long solves).
        """
        elapsed = time.monotonic() - self._diag_time
        published = self.counts['setpoints'] - self._diag_published
        if self._diag_had_odometry and not self._timed_out and \
                self.counts['odometry_timeouts'] == self._diag_timeouts:
            self.missed_ticks += max(0, int(round(self.target_rate_hz() * elapsed)) - published)
        self._diag_had_odometry = self._latest is not None
        self._diag_timeouts = self.counts['odometry_timeouts']
        self._deadline_ms = 1e3 / self.target_rate_hz()

    def _publish_diagnostics(self):
        self._count_missed_ticks()
        values = self.diagnostics_values()
        if not self._active:
            values['status'] = 'inactive'
        statuses = self._diagnostics.statuses(
            values, self._latest is not None, self._timed_out,
            any(w[2] for w in self._window), self._last_command, self._active,
            disturbance_diagnostics(self.controller) if self.controller is not None else None)
        self.pub_diag.publish(diag_msgs.diagnostic_statuses(self._now_s(), statuses))
        self._window = []
        self._diag_time = time.monotonic()
        self._diag_published = self.counts['setpoints']

    # --- RViz (an off-path job at visualization_rate_hz, only with subscribers) -----------
    def _publish_visualization(self):
        if self._latest is None or self._last_command is None or not self._active:
            return
        stamp_s, state, _ = self._latest
        cfg = self.config
        if self.pub_reference_path.get_subscription_count():
            self.pub_reference_path.publish(viz.reference_path(
                self._references(stamp_s), stamp_s + self.controller.stage_times_s,
                cfg.world_frame))
        if self.pub_markers.get_subscription_count():
            command = self._last_command
            estimate = disturbance_estimate(command)
            weight = self.vehicle.mass_kg * self.vehicle.gravity_m_s2
            self.pub_markers.publish(viz.command_markers(
                state, command.thrust_n, None if estimate is None else estimate[0], weight,
                stamp_s, cfg.world_frame))
