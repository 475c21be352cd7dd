"""A flight's bag -> tracking errors, rates and the nodes' diagnostics (:class:`FlightData`).

Times in s (wall clock); positions m world ENU; orientation errors rad.
"""

import math

import numpy as np

from dq_nmpc_ros.simulation.metrics import orientation_errors, position_errors
from dq_nmpc_ros.tools.flight.plan import BRIDGE_NODE

# Keys of the controller's ``<node>: solver`` status on /diagnostics
# (dq_nmpc_ros/ros/controller_diagnostics.py): percentiles and the rate are per diagnostics
# window (~0.5 s); the counters are cumulative.
CONTROLLER_STATUS = 'controller: solver'
DISTURBANCE_STATUS = 'controller: disturbance estimate'
D_RATE = 'control_rate_hz'
D_LATENCY_P50, D_LATENCY_P99 = 'latency_ms_p50', 'latency_ms_p99'
D_STEP_P50, D_STEP_P99 = 'solve_ms_p50', 'solve_ms_p99'
D_STAMP_LATENCY_P50, D_STAMP_LATENCY_P99 = 'stamp_latency_ms_p50', 'stamp_latency_ms_p99'
# Each step's times (ms) of a window, for exact percentiles over the flight.
D_LATENCY_WINDOW, D_STEP_WINDOW = 'latency_ms_window', 'solve_ms_window'
D_STAMP_LATENCY_WINDOW = 'stamp_latency_ms_window'
D_TICKS = 'setpoints_published'
D_MISSED = 'missed_ticks'
# Keys of the bridge's ``<node>: link`` status (dq_nmpc_ros/ros/bridge_node.py).
D_LINK_RATE, D_LINK_CLAMPS = 'setpoint_rate_hz', 'thrust_clamps'
D_LINK_OFFBOARD, D_LINK_ARMED = 'offboard', 'armed'


def status_float(values, key):
    """A diagnostics value as a float; NaN when missing or not a number."""
    try:
        return float(values[key])
    except (KeyError, TypeError, ValueError):
        return float('nan')


class FlightData:
    """What a flight's bag holds, for the metrics (all times in s, wall clock).

    ``truth``: ``(times (K,), states (K, 13))`` of ``truth_topic`` (header stamps);
    ``references``: list of :class:`ReferenceSamples` (absolute times) in stamp order;
    ``setpoint_times`` (M,): receive times of ``cmd/rates_thrust``; ``diagnostics``: list of
    ``(receive time, status name, {key: value string})``.
    """

    def __init__(self, bag, truth_topic, vehicle, input_topic='odom'):
        from rclpy.serialization import deserialize_message

        from dq_nmpc_ros.ros.conversions import (
            odometry_to_state, stamp_to_seconds, trajectory_to_samples,
        )
        from dq_nmpc_ros.tools.bag_files import full_topic, message_class, read_raw
        from dq_nmpc_ros.vehicles import load_vehicle

        vehicle_config = load_vehicle(vehicle)
        truth_name, input_name = full_topic(truth_topic), full_topic(input_topic)
        reference_name, setpoint_name = '/reference/trajectory', '/cmd/rates_thrust'
        times, states, references, setpoints, inputs, diagnostics = [], [], [], [], [], []
        classes = {}
        topics = {truth_name, input_name, reference_name, setpoint_name, '/diagnostics'}
        for topic, typename, stamp_ns, data in read_raw(bag, sorted(topics)):
            if topic == input_name:
                inputs.append(stamp_ns * 1e-9)
            if topic == setpoint_name:
                setpoints.append(stamp_ns * 1e-9)
                continue
            if topic not in (truth_name, reference_name, '/diagnostics'):
                continue
            if typename not in classes:
                classes[typename] = message_class(typename)
            msg = deserialize_message(data, classes[typename])
            if topic == truth_name:
                t, state, _ = odometry_to_state(msg)
                if state is not None:
                    times.append(t)
                    states.append(state)
            elif topic == reference_name:
                samples, _ = trajectory_to_samples(msg, vehicle_config)
                if samples is not None:
                    references.append((stamp_to_seconds(msg.header.stamp), samples))
            else:
                for status in msg.status:
                    diagnostics.append((stamp_ns * 1e-9, status.name,
                                        {kv.key: kv.value for kv in status.values}))
        order = np.argsort(times, kind='stable')
        self.truth = (np.asarray(times, dtype=float)[order],
                      np.asarray(states, dtype=float).reshape(-1, 13)[order])
        references.sort(key=lambda item: item[0])
        self.reference_stamps = np.array([s for s, _ in references], dtype=float)
        self.references = [samples for _, samples in references]
        self.setpoint_times = np.sort(np.asarray(setpoints, dtype=float))
        self.input_times = np.sort(np.asarray(inputs, dtype=float))
        self.diagnostics = diagnostics

    def tracking_errors(self, t_from, t_to):
        """Position (m) and orientation (rad) errors (K,) of the truth in [t_from, t_to] s.

        Each truth sample (by header stamp) is compared with the latest reference window
        stamped at or before it, interpolated at the sample's stamp (slerp for the attitude;
        held past its end), as the controller reads the window.
        """
        times, states = self.truth
        keep = (times >= t_from) & (times <= t_to)
        times, states = times[keep], states[keep]
        position, rotation = self.reference_at(times)
        known = np.isfinite(position[:, 0])
        if not np.any(known):
            return np.zeros(0), np.zeros(0)
        return (position_errors(position[known], states[known, 0:3]),
                orientation_errors(rotation[known], states[known, 6:10]))

    def reference_at(self, times):
        """The reference's position (K, 3) m and rotation (K, 4) at ``times`` (K,) s.

        From the latest window stamped at or before each time (interpolated; held past its
        end); NaN rows where no window was stamped yet.
        """
        times = np.asarray(times, dtype=float).reshape(-1)
        position = np.full((times.size, 3), np.nan)
        rotation = np.full((times.size, 4), np.nan)
        if not times.size or not self.reference_stamps.size:
            return position, rotation
        window = np.searchsorted(self.reference_stamps, times, side='right') - 1
        for index in np.unique(window[window >= 0]):
            rows = window == index
            reference = self.references[index].interpolate(times[rows])
            position[rows], rotation[rows] = reference.position, reference.rotation
        return position, rotation

    def first_reference_after(self, t):
        """Stamp (s) of the first reference window stamped at or after ``t``, or None."""
        later = self.reference_stamps[self.reference_stamps >= t]
        return float(later[0]) if later.size else None

    def control_rate_hz(self, t_from, t_to):
        """Setpoints received per second in [t_from, t_to] (nan with fewer than 2)."""
        return _rate(self.setpoint_times, t_from, t_to)

    def input_rate_hz(self, t_from, t_to):
        """Controller odometry messages received (by the recorder) per second in [t_from, t_to]."""
        return _rate(self.input_times, t_from, t_to)

    def statuses(self, name_part, t_from=-math.inf, t_to=math.inf, key=None):
        """Diagnostics ``[(receive time s, {key: value})]`` of the statuses named ``name_part``.

        Status names are matched by substring, case-insensitive; only statuses received in
        [t_from, t_to] and holding ``key`` (if given) are returned.
        """
        part = name_part.lower()
        return [(t, values) for t, name, values in self.diagnostics
                if part in name.lower() and t_from <= t <= t_to
                and (key is None or key in values)]


def _rate(times, t_from, t_to):
    """Events per second of sorted ``times`` (s) within [t_from, t_to]; nan with < 2."""
    times = times[(times >= t_from) & (times <= t_to)]
    if times.size < 2 or times[-1] <= times[0]:
        return float('nan')
    return float((times.size - 1) / (times[-1] - times[0]))


def missed_ticks(statuses, expected_rate_hz):
    """``(ticks, missed)`` over the diagnostics ``statuses`` of the controller.

    ``ticks``: solves published (the cumulative ``setpoints_published`` counter, last minus
    first). ``missed``: the controller's own cumulative ``missed_ticks`` counter if it
    publishes one; otherwise estimated: for each interval between two diagnostics, the ticks
    ``expected_rate_hz`` would have given minus those published, if positive, summed.
    Returns ``(ticks, missed, source)`` with source ``'controller'`` or ``'estimated'``.
    """
    ticks = _counter_delta(statuses, D_TICKS)
    if any(D_MISSED in values for _, values in statuses):
        return ticks, _counter_delta(statuses, D_MISSED), 'controller'
    missed = 0.0
    previous = None
    for t, values in statuses:
        count = status_float(values, D_TICKS)
        if previous is not None and math.isfinite(count):
            dt, done = t - previous[0], count - previous[1]
            missed += max(0.0, expected_rate_hz * dt - done)
        if math.isfinite(count):
            previous = (t, count)
    return ticks, int(round(missed)), 'estimated'


def window_percentiles(statuses, key50, key99):
    """Overall ``{'p50', 'p99'}`` (ms) from per-window diagnostics percentiles.

    p50: the median of the windows' p50; p99: the 99th percentile of their p99 (nan if none).
    """
    p50 = [v for v in (status_float(values, key50) for _, values in statuses) if math.isfinite(v)]
    p99 = [v for v in (status_float(values, key99) for _, values in statuses) if math.isfinite(v)]
    return {'p50': float(np.median(p50)) if p50 else float('nan'),
            'p99': float(np.percentile(p99, 99)) if p99 else float('nan')}


def step_percentiles(statuses, samples_key, key50, key99):
    """``{'p50', 'p99', 'p99_windows', 'samples'}`` (ms) of a per-step time over ``statuses``.

    p50 / p99: percentiles of every step's time, pooled from the windows' ``samples_key``
    lists (``*_window``; nan if none). ``p99_windows``: the 99th percentile of the windows'
    own p99 (the figure reported before the pooled one; close to the worst window's p99,
    so higher). Without ``samples_key`` (older controllers) p50 / p99 are those of
    :func:`window_percentiles`. ``samples``: how many steps were pooled.
    """
    from dq_nmpc_ros.ros.controller_diagnostics import window_samples

    windows = window_percentiles(statuses, key50, key99)
    pooled = [v for _, values in statuses for v in window_samples(values.get(samples_key, ''))]
    pooled = [v for v in pooled if math.isfinite(v)]
    if not any(samples_key in values for _, values in statuses):
        return {**windows, 'p99_windows': windows['p99'], 'samples': 0}
    nan = float('nan')
    return {'p50': float(np.percentile(pooled, 50)) if pooled else nan,
            'p99': float(np.percentile(pooled, 99)) if pooled else nan,
            'p99_windows': windows['p99'], 'samples': len(pooled)}


#: Summary key -> (per-step samples, p50, p99 keys) of the controller's status.
STEP_TIMES = {
    'latency_ms': (D_LATENCY_WINDOW, D_LATENCY_P50, D_LATENCY_P99),
    'stamp_latency_ms': (D_STAMP_LATENCY_WINDOW, D_STAMP_LATENCY_P50, D_STAMP_LATENCY_P99),
    'step_ms': (D_STEP_WINDOW, D_STEP_P50, D_STEP_P99),
}


def step_time_summaries(statuses, names=tuple(STEP_TIMES)):
    """``{name: step_percentiles(...)}`` for each of ``names`` (keys of :data:`STEP_TIMES`)."""
    return {name: step_percentiles(statuses, *STEP_TIMES[name]) for name in names}


def _counter_delta(statuses, key):
    """Last minus first value of a cumulative counter in ``statuses`` (0 if absent)."""
    values = [v for v in (status_float(values, key) for _, values in statuses) if math.isfinite(v)]
    if not values:
        return 0
    return int(round(values[-1] - (values[0] if len(values) > 1 else 0.0)))


def median(statuses, key):
    """Median of ``key`` over ``statuses`` (non-finite values dropped; nan if none)."""
    values = [v for v in (status_float(values, key) for _, values in statuses) if math.isfinite(v)]
    return float(np.median(values)) if values else float('nan')


def _as_bool(text):
    return str(text).strip().lower() in ('true', '1', 'yes', 'on')


def link_summary(data, t_from, t_to):
    """The bridge's ``{"setpoint_rate_hz", "thrust_clamps", "offboard", "armed"}``.

    From its diagnostics received in [t_from, t_to] s: the rate is their median, the rest
    come from the last message.
    """
    statuses = data.statuses(BRIDGE_NODE, t_from, t_to, key=D_LINK_RATE) or \
        data.statuses('bridge', t_from, t_to, key=D_LINK_RATE)
    if not statuses:
        return {'setpoint_rate_hz': float('nan'), 'thrust_clamps': None, 'offboard': False,
                'armed': False}
    rates = [status_float(values, D_LINK_RATE) for _, values in statuses]
    last = statuses[-1][1]
    clamps = status_float(last, D_LINK_CLAMPS)
    return {'setpoint_rate_hz': float(np.nanmedian(rates)),
            'thrust_clamps': int(clamps) if math.isfinite(clamps) else None,
            'offboard': _as_bool(last.get(D_LINK_OFFBOARD)),
            'armed': _as_bool(last.get(D_LINK_ARMED))}


#: Diagnostics keys of the controller's disturbance estimate (ros/disturbance_topic.py).
D_DISTURBANCE = {'force_n': 'disturbance_force_n', 'torque_n_m': 'disturbance_torque_n_m'}


def disturbance_summary(data, t_from, t_to):
    """The last disturbance estimate in [t_from, t_to], or None without the controller's keys.

    ``{'force_n': [x, y, z] (world ENU, N), 'torque_n_m': [x, y, z] (body FLU, N·m)}``.
    """
    statuses = data.statuses(DISTURBANCE_STATUS, t_from, t_to,
                             key=D_DISTURBANCE['force_n'] + '_x')
    if not statuses:
        return None
    last = statuses[-1][1]
    return {name: [status_float(last, f'{key}_{axis}') for axis in 'xyz']
            for name, key in D_DISTURBANCE.items()}
