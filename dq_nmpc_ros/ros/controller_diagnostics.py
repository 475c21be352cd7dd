"""The controller's diagnostics: one ``DiagnosticStatus`` per concern, each with its level.

Published on the absolute ``/diagnostics`` topic (what ``diagnostic_aggregator`` and
``rqt_robot_monitor`` read), one ``DiagnosticArray`` per diagnostics tick. Every status has
``hardware_id`` = the node's namespace (``/`` without one), so that namespaced vehicles stay
apart, and the name ``<fully qualified node name>: <concern>``:

=====================  ==================================================================
concern                level (first match)
=====================  ==================================================================
``solver``             STALE no command yet; ERROR a safe fallback command in this window;
                       WARN solver failures in this window; else OK. Keys: status, rates,
                       latency and solve-time percentiles, iterations, KKT, counters.
``odometry``           WARN waiting for odometry; ERROR odometry timeout (setpoints
                       stopped); WARN odometry refused in this window; else OK. Keys: age,
                       lag, timeouts, refusals per kind.
``reference``          STALE no odometry yet; WARN a reference or goal refused in this
                       window; WARN holding the first pose (no reference yet); else OK.
``disturbance estimate``  from :func:`disturbance_status` (OK "no estimator" when the
                       controller has none).
=====================  ==================================================================

The window is the time since the previous diagnostics tick; counters are cumulative.
"""

import math

import numpy as np

from dq_nmpc_ros.ros import conversions as conv

SOLVER_KEYS = (
    'status', 'safe', 'trigger', 'control_rate_hz', 'setpoints_published', 'target_rate_hz',
    'missed_ticks', 'missed_deadlines', 'nonfinite_commands', 'solve_ms_p50', 'solve_ms_p99',
    'latency_ms_p50', 'latency_ms_p99', 'sqp_iterations', 'qp_iterations', 'kkt_residual',
    'solver_failures', 'safe_commands', 'window_failures', 'skipped_rate_cap')
ODOMETRY_KEYS = (
    'odometry_age_s', 'odometry_lag_s', 'odometry_timed_out', 'odometry_timeouts',
    'refused_invalid_odometry', 'refused_wrong_frame', 'refused_duplicate_stamp',
    'refused_out_of_order_stamp', 'refused_clock_skew')
REFERENCE_KEYS = ('reference', 'references_received', 'references_filled',
                  'refused_invalid_reference', 'refused_invalid_goal')
CONCERNS = ('solver', 'odometry', 'reference', 'disturbance estimate')
#: Fields of a ControlCommand that hold a disturbance estimate (read when they exist):
#: force (3,) N in the world frame, torque (3,) N·m in the body frame.
DISTURBANCE_FORCE_FIELD = 'disturbance_force_n'
DISTURBANCE_TORQUE_FIELD = 'disturbance_torque_n_m'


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


def disturbance_status(command):
    """``(level, message, values)`` of the disturbance estimate carried by ``command``.

    OK with "no disturbance estimator" when the command has no estimate fields; ERROR when
    the estimate is not finite; OK with its magnitude otherwise.
    """
    estimate = disturbance_estimate(command)
    if estimate is None:
        return 'ok', 'no disturbance estimator', {'estimator': False}
    force, torque = estimate
    values = {'estimator': True}
    values.update({f'force_{a}_n': float(v) for a, v in zip('xyz', force)})
    values.update({f'torque_{a}_n_m': float(v) for a, v in zip('xyz', torque)})
    if not (np.all(np.isfinite(force)) and np.all(np.isfinite(torque))):
        return 'error', 'disturbance estimate not finite', values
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

    def levels(self, values, has_odometry, timed_out, window_safe, command):
        """``{concern: (level, message, keys-or-values)}`` for the flat ``values``."""
        refused_odometry = self._grew(values, ODOMETRY_KEYS[4:])
        refused_reference = self._grew(values, REFERENCE_KEYS[3:])
        out = {}
        if command is None:
            out['solver'] = ('stale', 'no command yet')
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
        self._previous = dict(values)
        return out

    def statuses(self, values, has_odometry, timed_out, window_safe, command):
        """The DiagnosticStatus list (order of :data:`CONCERNS`)."""
        levels = self.levels(values, has_odometry, timed_out, window_safe, command)
        keys = {'solver': SOLVER_KEYS, 'odometry': ODOMETRY_KEYS, 'reference': REFERENCE_KEYS}
        out = []
        for concern in CONCERNS[:3]:
            level, message = levels[concern]
            out.append(conv.diagnostic_status(
                f'{self.node_name}: {concern}', self.hardware_id, level, message,
                {k: values[k] for k in keys[concern]}))
        level, message, disturbance = disturbance_status(command)
        out.append(conv.diagnostic_status(f'{self.node_name}: {CONCERNS[3]}', self.hardware_id,
                                          level, message, disturbance))
        return out
