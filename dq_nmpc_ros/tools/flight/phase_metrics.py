"""A whole flight's bag -> its phases, takeoff, landing, ground and arena figures.

Times are the recorder's receive times (s, wall clock), positions m world ENU, speeds m/s
(positive up). Reads ``flight/state``, ``flight/step``, ``vehicle/armed``,
``cmd/rates_thrust`` (thrust = ``linear.z`` x the vehicle's mass, N) and ``predicted_path``;
the true states come from :class:`~dq_nmpc_ros.tools.flight.metrics.FlightData`.
"""

import numpy as np

#: After the takeoff phase ends, the overshoot is still looked for this long (s): the hold
#: or the first step (at the takeoff height) can carry the climb's overshoot.
OVERSHOOT_AFTER_TAKEOFF_S = 2.0


class PhaseData:
    """The whole flight's own topics of a bag (see the module docstring).

    ``phases``, ``steps``: ``[(t s, text)]`` in receive order, consecutive repeats dropped;
    ``armed``: ``[(t, bool)]``; ``thrust``: ``(times (M,), thrust N (M,))``;
    ``prediction_max_violation_m``: the largest distance a ``predicted_path`` pose (nodes
    1..N) lay beyond ``bounds`` ((low, high) (3,) m, or None: not read).
    """

    def __init__(self, bag, mass_kg, bounds=None):
        from rclpy.serialization import deserialize_message

        from dq_nmpc_ros.experiments.arena_metrics import bounds_violation_m
        from dq_nmpc_ros.tools.bag_files import message_class, read_raw

        self.phases, self.steps, self.armed = [], [], []
        thrust_times, thrust = [], []
        self.prediction_max_violation_m = 0.0
        texts = {'/flight/state': self.phases, '/flight/step': self.steps}
        topics = ['/flight/state', '/flight/step', '/vehicle/armed', '/cmd/rates_thrust']
        if bounds is not None:
            topics.append('/predicted_path')
        classes = {}
        for topic, typename, stamp_ns, data in read_raw(bag, topics):
            if typename not in classes:
                classes[typename] = message_class(typename)
            msg = deserialize_message(data, classes[typename])
            t = stamp_ns * 1e-9
            if topic in texts:
                record = texts[topic]
                if not record or record[-1][1] != msg.data:
                    record.append((t, msg.data))
            elif topic == '/vehicle/armed':
                self.armed.append((t, bool(msg.data)))
            elif topic == '/cmd/rates_thrust':
                thrust_times.append(t)
                thrust.append(float(msg.twist.linear.z) * mass_kg)
            elif msg.poses[1:]:
                positions = [(p.pose.position.x, p.pose.position.y, p.pose.position.z)
                             for p in msg.poses[1:]]
                self.prediction_max_violation_m = max(
                    self.prediction_max_violation_m,
                    bounds_violation_m(positions, bounds[0], bounds[1]))
        self.thrust = (np.asarray(thrust_times, dtype=float), np.asarray(thrust, dtype=float))

    def spans(self, record, end_s):
        """``[(text, start s, end s)]`` of ``phases`` or ``steps``; the last ends at ``end_s``."""
        out = []
        for index, (t, text) in enumerate(record):
            out.append((text, t, record[index + 1][0] if index + 1 < len(record) else end_s))
        return out

    def first_span(self, record, predicate, end_s):
        """``(start, end)`` s of the first span whose text passes ``predicate``, or None."""
        for text, start, end in self.spans(record, end_s):
            if predicate(text):
                return start, end
        return None


def phase_list(data, origin_s, end_s):
    """The ``phases`` JSON list ``[{name, start_s, end_s}]``, in s from ``origin_s``."""
    return [{'name': name, 'start_s': start - origin_s, 'end_s': end - origin_s}
            for name, start, end in data.spans(data.phases, end_s)]


def _window(times, values, t_from, t_to):
    keep = (times >= t_from) & (times <= t_to)
    return values[keep]


def takeoff_summary(data, flight, requested_s, thrust_min_n, rest_z_m, height_m, speed_m_s,
                    end_s):
    """The ``takeoff`` dict (None if no takeoff phase was seen).

    ``flight``: the bag's :class:`~dq_nmpc_ros.tools.flight.metrics.FlightData`;
    ``requested_s``: when the takeoff was asked for (s); ``rest_z_m`` (m): where the vehicle
    rested; ``height_m`` (m): the climb; ``speed_m_s``: the manager's takeoff speed.
    ``max_thrust_before_takeoff_n``: the largest thrust commanded before the request;
    ``overshoot_m``: how far the true z rose above both rest + height and the reference's z,
    from the takeoff to :data:`OVERSHOOT_AFTER_TAKEOFF_S` after it (0 if never);
    ``climb_speed_max_m_s``: the largest true vertical speed in the takeoff phase.
    """
    span = data.first_span(data.phases, lambda name: name == 'takeoff', end_s)
    if span is None:
        return None
    start, end = span
    times, states = flight.truth
    before = data.thrust[1][data.thrust[0] < requested_s]
    after = (times >= start) & (times <= end + OVERSHOOT_AFTER_TAKEOFF_S)
    reference_z = flight.reference_at(times[after])[0][:, 2]
    ceiling = np.fmax(rest_z_m + height_m, reference_z)  # NaN (no reference yet): the target
    above = states[after, 2] - ceiling
    vz = _window(times, states[:, 5], start, end)
    return {
        'max_thrust_before_takeoff_n': float(before.max()) if before.size else float('nan'),
        'thrust_lower_bound_n': float(thrust_min_n),
        'setpoints_before_takeoff': int(before.size),
        'overshoot_m': max(0.0, float(above.max())) if above.size else float('nan'),
        'climb_speed_max_m_s': float(vz.max()) if vz.size else float('nan'),
        'takeoff_speed_m_s': float(speed_m_s),
        'duration_s': end - start,
    }


def landing_summary(data, touchdown_speed_m_s):
    """The ``landing`` dict.

    ``touchdown_speed_m_s``: the plant's last touchdown (m/s, downwards positive); ``landed``:
    the manager reported ``landed``; ``disarmed``: the vehicle and the manager ended disarmed.
    """
    landed = any(name == 'landed' for _, name in data.phases)
    disarmed = bool(data.armed) and data.armed[-1][1] is False and \
        bool(data.phases) and data.phases[-1][1] == 'disarmed'
    return {'touchdown_speed_m_s': touchdown_speed_m_s, 'landed': landed,
            'disarmed': disarmed}


def arena_result(arena, arena_file, positions, prediction_max_violation_m):
    """The ``arena`` dict, or None without an arena.

    :func:`~dq_nmpc_ros.experiments.arena_metrics.arena_summary` of the true ``positions``
    (K, 3) m (``inside``, ``min_margin_m``, ``prediction_max_violation_m``) and the ``file``.
    """
    if arena is None:
        return None
    from dq_nmpc_ros.experiments.arena_metrics import arena_summary

    result = arena_summary(arena, positions, prediction_max_violation_m)
    result.pop('max_multiplier', None)
    result['file'] = arena_file
    return result
