"""Motions between states: a quintic from any state to any state, a smooth stop, a line.

- :class:`Quintic`: position (3,) m and yaw (rad) each follow the quintic polynomial that
  matches value, first and second derivative at both ends (world ENU). From a moving state
  to rest, to another moving state (a trajectory's start), or rest to rest (then it is the
  minimum-jerk move of :class:`~dq_nmpc_ros.trajectories.sources.Setpoint`).
- :func:`stop_point` and :func:`stop_duration_s`: where and how fast a moving state comes to
  rest along the minimum-jerk stop with a free end point (a quartic).
- :class:`Line`: a straight line at constant speed, with smooth speed ramps at both ends
  (:class:`~dq_nmpc_ros.trajectories.sources.PhaseRamp`), e.g. a vertical descent.
"""

import math

import numpy as np

from dq_nmpc_ros.algebra import as_finite_vector
from dq_nmpc_ros.trajectories.base import (
    FlatOutput, TrajectorySource, check_time, finite_float, non_negative_float, positive_float,
)
from dq_nmpc_ros.trajectories.sources import PhaseRamp, wrap_angle

#: Peak acceleration of the minimum-jerk stop from speed v over T, as a multiple of v / T.
STOP_PEAK_ACCELERATION = 1.5


def _channels(flat):
    """(3, 4): value, first and second time derivative of x, y, z and yaw."""
    return np.array([[*flat.position, flat.yaw], [*flat.velocity, flat.yaw_rate],
                     [*flat.acceleration, flat.yaw_acceleration]])


class Quintic(TrajectorySource):
    """From the flat output ``start`` to ``end`` in ``duration_s`` (s), quintic per channel.

    Position, velocity and acceleration (and yaw, yaw rate, yaw acceleration) equal
    ``start``'s at t = 0 and ``end``'s at ``t = duration_s``; jerk and snap follow from the
    polynomial. The end yaw is moved by a whole number of turns to within π of the start
    yaw (the short way; the attitude is the same). Before t = 0 the start is held at rest;
    from ``duration_s`` on the end is returned as given, with zero jerk and snap (at rest if
    ``end`` is; a moving end is meant to be followed by the source it joins, see
    :class:`~dq_nmpc_ros.trajectories.composed.Chain`). Raises ValueError for a duration that
    is not positive and finite.
    """

    def __init__(self, start, end, duration_s):
        if not isinstance(start, FlatOutput) or not isinstance(end, FlatOutput):
            raise ValueError(f'start and end must be FlatOutputs, got {start!r}, {end!r}')
        self.start, self._duration = start, positive_float('duration_s', duration_s)
        end_yaw = start.yaw + wrap_angle(end.yaw - start.yaw)
        self.end = FlatOutput(end.position, end.velocity, end.acceleration, np.zeros(3),
                              np.zeros(3), end_yaw, end.yaw_rate, end.yaw_acceleration)
        T = self._duration
        b0, b1 = _channels(self.start), _channels(self.end)
        c0, c1, c2 = b0[0], b0[1] * T, 0.5 * b0[2] * T * T
        a = b1[0] - (c0 + c1 + c2)
        b = b1[1] * T - (c1 + 2.0 * c2)
        c = b1[2] * T * T - 2.0 * c2
        # Coefficients of τ^0..τ^5 (τ = t / T), one column per channel.
        self._coefficients = np.array([c0, c1, c2, 10.0 * a - 4.0 * b + 0.5 * c,
                                       -15.0 * a + 7.0 * b - c, 6.0 * a - 3.0 * b + 0.5 * c])

    @property
    def duration_s(self):
        """Length (s) of the transition."""
        return self._duration

    def flat_output(self, t):
        """Flat output at ``t`` (s)."""
        t = check_time(t)
        if t < 0.0:
            return FlatOutput.stationary(self.start.position, self.start.yaw)
        if t >= self._duration:
            return self.end
        T, tau = self._duration, t / self._duration
        powers = tau ** np.arange(6)
        d = np.empty((5, 4))
        for order, factors in enumerate(_DERIVATIVE_FACTORS):
            # d^order/dτ^order of Σ c_k τ^k, divided by T^order for the time derivative.
            d[order] = (factors * powers[:6 - order]) @ self._coefficients[order:] / T ** order
        return FlatOutput(d[0, :3], d[1, :3], d[2, :3], d[3, :3], d[4, :3], d[0, 3], d[1, 3],
                          d[2, 3])


#: k! / (k - n)! for k = n..5: the factors of the n-th derivative of τ^k (n = 0..4).
_DERIVATIVE_FACTORS = [np.array([math.perm(k, n) for k in range(n, 6)], dtype=float)
                       for n in range(5)]


def stop_point(flat, duration_s):
    """``(position (3,) m, yaw rad)`` where ``flat`` comes to rest in ``duration_s`` (s).

    The minimum-jerk stop with a free end point (a quartic: the quintic's fifth-order term
    vanishes) travels ``v T / 2 + a T² / 12`` from the state (p, v, a), and the same in yaw.
    A :class:`Quintic` from ``flat`` to rest there is that stop: its velocity falls
    monotonically from ``v`` when ``a = 0``, with a peak deceleration of ``1.5 |v| / T``.
    """
    T = positive_float('duration_s', duration_s)
    position = flat.position + flat.velocity * T / 2.0 + flat.acceleration * T * T / 12.0
    yaw = flat.yaw + flat.yaw_rate * T / 2.0 + flat.yaw_acceleration * T * T / 12.0
    return position, yaw


def stop_duration_s(flat, acceleration_m_s2, min_duration_s):
    """Duration (s) of the stop of ``flat`` (see :func:`stop_point`).

    At least ``min_duration_s``, and long enough that the deceleration from its speed peaks
    at ``acceleration_m_s2`` (m/s²; the state's own acceleration decays on top of it).
    """
    acceleration = positive_float('acceleration_m_s2', acceleration_m_s2)
    speed = float(np.linalg.norm(flat.velocity))
    return max(positive_float('min_duration_s', min_duration_s),
               STOP_PEAK_ACCELERATION * speed / acceleration)


def stop(flat, acceleration_m_s2, min_duration_s):
    """A :class:`Quintic` that brings ``flat`` smoothly to rest (see :func:`stop_point`)."""
    duration = stop_duration_s(flat, acceleration_m_s2, min_duration_s)
    position, yaw = stop_point(flat, duration)
    return Quintic(flat, FlatOutput.stationary(position, yaw), duration)


class Line(TrajectorySource):
    """From rest at ``start`` (3,) m along ``direction`` (3,) at ``speed_m_s``, world ENU.

    The speed rises from 0 over ``ramp_s`` (s) and falls back to rest over the same time at
    the end of ``length_m`` (m; math.inf: endless), as :class:`PhaseRamp` does (peak
    acceleration ``2.1875 speed / ramp_s``). ``yaw`` (rad) is held. Raises ValueError for a
    zero direction, a speed that is not positive, or a line too short for its two ramps
    (``length_m < speed ramp_s``).
    """

    #: Peak of the degree-7 smoothstep's slope: the ramp's peak acceleration per speed / ramp.
    PEAK_RAMP_SLOPE = 2.1875

    def __init__(self, start, direction, speed_m_s, ramp_s, length_m=math.inf, yaw=0.0):
        self.start = as_finite_vector(start, 3, 'start')
        direction = as_finite_vector(direction, 3, 'direction')
        norm = float(np.linalg.norm(direction))
        if norm == 0.0:
            raise ValueError('direction must not be zero')
        self.direction = direction / norm
        self.speed_m_s = positive_float('speed_m_s', speed_m_s)
        ramp = non_negative_float('ramp_s', ramp_s)
        length = float(length_m)
        if math.isnan(length) or length < self.speed_m_s * ramp:
            raise ValueError(f'length_m must be >= speed_m_s * ramp_s = '
                             f'{self.speed_m_s * ramp:.4g} m, got {length_m!r}')
        self.length_m = length
        end_s = math.inf if math.isinf(length) else length / self.speed_m_s + ramp
        self.phase = PhaseRamp(self.speed_m_s, ramp, end_s)
        self.yaw = finite_float('yaw', yaw)

    @property
    def duration_s(self):
        """Time (s) until it rests at the end of the line (math.inf if endless)."""
        return self.phase.end_s

    def flat_output(self, t):
        """Flat output at ``t`` (s)."""
        d = self.phase.derivatives(check_time(t))
        moves = d[:, None] * self.direction[None, :]
        return FlatOutput(self.start + moves[0], moves[1], moves[2], moves[3], moves[4],
                          self.yaw, 0.0, 0.0)
