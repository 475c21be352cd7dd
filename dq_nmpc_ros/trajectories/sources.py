"""Trajectory sources: hover, minimum-jerk setpoint, circle, Lissajous, sampled spline.

All sources give exact derivatives up to snap (analytic formulas; the sampled
source differentiates its spline). World frame ENU, SI units, yaw in rad
measured about world +z from world +x and kept continuous (not wrapped).

Circle and Lissajous are curves ``p(θ)`` of a phase ``θ(t)`` that grows at a
constant rate after an optional ramp (:class:`PhaseRamp`): with ``ramp_s > 0``
the phase rate rises from 0 to its final value along a degree-7 smoothstep, so
the trajectory starts at rest and ``θ`` is C4 (position, velocity,
acceleration, jerk and snap are continuous). The time derivatives follow from
the chain rule (Faà di Bruno) with the analytic phase derivatives.

:func:`paper_trajectory` builds the DQ-NMPC paper's trajectories (see there for
the chosen dimensions).
"""

import math
from fractions import Fraction

import numpy as np
from scipy.interpolate import CubicSpline, make_interp_spline
from scipy.optimize import minimize_scalar

from dq_nmpc_ros.algebra import as_finite_vector
from dq_nmpc_ros.trajectories.base import (
    FlatOutput, TrajectorySource, check_time, finite_float, non_negative_float, positive_float,
)

#: Peak speed (m/s) of the paper's robustness study (circle and Lissajous).
PAPER_ROBUSTNESS_V_MAX_M_S = 4.68
#: Peak speed (m/s) of the paper's aggressive Lissajous flight.
PAPER_AGGRESSIVE_V_MAX_M_S = 13.66
#: The paper's flight arena (m): x, y, z extent (11 x 4.5 x 3.65).
PAPER_ARENA_M = (11.0, 4.5, 3.65)


def wrap_angle(angle):
    """Angle (rad) wrapped to [-π, π)."""
    return (float(angle) + math.pi) % (2.0 * math.pi) - math.pi


class Hover(TrajectorySource):
    """Hold ``position`` (3,) m, world ENU, at heading ``yaw`` (rad) forever."""

    def __init__(self, position, yaw=0.0):
        self.position = as_finite_vector(position, 3, 'position')
        self.yaw = finite_float('yaw', yaw)

    @property
    def duration_s(self):
        """Endless: math.inf."""
        return math.inf

    def flat_output(self, t):
        """The hover point at rest, for every ``t`` (s)."""
        check_time(t)
        return FlatOutput.stationary(self.position, self.yaw)


def _min_jerk_profile(t, duration):
    """Minimum-jerk blend s(τ) = 10τ³ - 15τ⁴ + 6τ⁵, τ = t/T, and its time derivatives.

    Returns (5,): s, ṡ, s̈, s⃛, s⁽⁴⁾; all derivatives are 0 outside [0, T]
    (s = 0 before, 1 after).
    """
    if t <= 0.0:
        return np.zeros(5)
    if t >= duration:
        return np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    tau = t / duration
    return np.array([
        tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau * tau),
        tau * tau * (30.0 - 60.0 * tau + 30.0 * tau * tau) / duration,
        tau * (60.0 - 180.0 * tau + 120.0 * tau * tau) / duration ** 2,
        (60.0 - 360.0 * tau + 360.0 * tau * tau) / duration ** 3,
        (-360.0 + 720.0 * tau) / duration ** 4,
    ])


class Setpoint(TrajectorySource):
    """Minimum-jerk transition from a start pose to a goal pose, then hold the goal.

    Position (3,) m world ENU and yaw (rad) follow the quintic
    ``10τ³ - 15τ⁴ + 6τ⁵`` (τ = t / duration_s), with zero velocity and
    acceleration at both ends; yaw turns the short way (by the wrapped
    difference, so the final yaw equals ``goal_yaw`` modulo 2π). Before
    ``t = 0`` the start is held, from ``t = duration_s`` on the goal.
    """

    def __init__(self, start_position, start_yaw, goal_position, goal_yaw, duration_s):
        self.start_position = as_finite_vector(start_position, 3, 'start_position')
        self.goal_position = as_finite_vector(goal_position, 3, 'goal_position')
        self.start_yaw = finite_float('start_yaw', start_yaw)
        self.goal_yaw = finite_float('goal_yaw', goal_yaw)
        self._duration = positive_float('duration_s', duration_s)
        self._delta_yaw = wrap_angle(self.goal_yaw - self.start_yaw)

    @property
    def duration_s(self):
        """Length of the transition (s); the goal is held afterwards."""
        return self._duration

    def flat_output(self, t):
        """Flat output at ``t`` (s)."""
        s = _min_jerk_profile(check_time(t), self._duration)
        delta = self.goal_position - self.start_position
        position = self.start_position + s[0] * delta
        return FlatOutput(position, s[1] * delta, s[2] * delta, s[3] * delta, s[4] * delta,
                          self.start_yaw + s[0] * self._delta_yaw, s[1] * self._delta_yaw,
                          s[2] * self._delta_yaw)


class PhaseRamp:
    """Phase ``θ(t)`` (rad) growing at ``rate_rad_s`` after a smooth start ramp, with an end.

    For ``t <= 0``: θ = 0 at rest. For ``0 < t < T`` (T = ``ramp_s``): the
    phase rate is ``Ω s(t/T)`` with the smoothstep
    ``s(x) = 35x⁴ - 84x⁵ + 70x⁶ - 20x⁷`` (s and its first three derivatives
    vanish or match at both ends), so θ(t) = Ω T S(t/T) with ``S = ∫s``,
    ``S(1) = ½``. Then θ = Ω (t - T/2). θ is C4; ``ramp_s = 0`` means no ramp
    (θ = Ω t for t >= 0, already at full rate at t = 0; the rate jumps there).

    ``end_s`` (s, default math.inf: endless): the phase comes to rest at ``end_s``, its rate
    falling as ``Ω (1 - s(u / E))`` over the last ``E = stop_ramp_s`` seconds (default
    ``ramp_s``; u = t - (end_s - E)), C4 too; from ``end_s`` on θ holds. Raises ValueError
    unless ``end_s >= ramp_s + stop_ramp_s``.
    """

    def __init__(self, rate_rad_s, ramp_s=0.0, end_s=math.inf, stop_ramp_s=None):
        self.rate = finite_float('rate_rad_s', rate_rad_s)
        self.ramp_s = non_negative_float('ramp_s', ramp_s)
        self.stop_ramp_s = self.ramp_s if stop_ramp_s is None else \
            non_negative_float('stop_ramp_s', stop_ramp_s)
        end_s = float(end_s)
        if math.isnan(end_s) or end_s < self.ramp_s + self.stop_ramp_s:
            raise ValueError(f'end_s must be >= ramp_s + stop_ramp_s = '
                             f'{self.ramp_s + self.stop_ramp_s}, got {end_s!r}')
        self.end_s = end_s
        self.stop_start_s = end_s - self.stop_ramp_s

    def derivatives(self, t):
        """(5,) array: θ (rad), θ̇ (rad/s), θ̈, θ⁽³⁾, θ⁽⁴⁾ at time ``t`` (s)."""
        rate, ramp = self.rate, self.ramp_s
        if t < 0.0 or (t == 0.0 and ramp > 0.0):
            return np.zeros(5)
        if t < ramp:
            big_s, s0, s1, s2, s3 = _smoothstep(t / ramp)
            return np.array([rate * ramp * big_s, rate * s0, rate * s1 / ramp,
                             rate * s2 / ramp ** 2, rate * s3 / ramp ** 3])
        if t <= self.stop_start_s:
            return np.array([rate * (t - 0.5 * ramp), rate, 0.0, 0.0, 0.0])
        theta_stop = rate * (self.stop_start_s - 0.5 * ramp)
        stop = self.stop_ramp_s
        if t >= self.end_s:
            return np.array([theta_stop + 0.5 * rate * stop, 0.0, 0.0, 0.0, 0.0])
        u = t - self.stop_start_s
        big_s, s0, s1, s2, s3 = _smoothstep(u / stop)
        return np.array([theta_stop + rate * (u - stop * big_s), rate * (1.0 - s0),
                         -rate * s1 / stop, -rate * s2 / stop ** 2, -rate * s3 / stop ** 3])


def _smoothstep(x):
    """``(S, s, s', s'', s''')`` of the degree-7 smoothstep at ``x`` in [0, 1] (S = ∫s)."""
    x2, x3 = x * x, x * x * x
    return (x2 * x3 * (7.0 - 14.0 * x + 10.0 * x2 - 2.5 * x3),
            x2 * x2 * (35.0 - 84.0 * x + 70.0 * x2 - 20.0 * x3),
            x3 * (140.0 - 420.0 * x + 420.0 * x2 - 140.0 * x3),
            x2 * (420.0 - 1680.0 * x + 2100.0 * x2 - 840.0 * x3),
            x * (840.0 - 5040.0 * x + 8400.0 * x2 - 4200.0 * x3))


def _compose(curve_derivatives, phase):
    """Time derivatives of ``p(θ(t))`` up to the 4th, by Faà di Bruno's formula.

    ``curve_derivatives`` (5, n): p, p', p'', p''', p'''' with respect to θ;
    ``phase`` (5,): θ, θ̇, θ̈, θ⁽³⁾, θ⁽⁴⁾. Returns (5, n).
    """
    d0, d1, d2, d3, d4 = curve_derivatives
    _, w1, w2, w3, w4 = phase
    return np.stack([
        d0,
        d1 * w1,
        d2 * w1 ** 2 + d1 * w2,
        d3 * w1 ** 3 + 3.0 * d2 * w1 * w2 + d1 * w3,
        d4 * w1 ** 4 + 6.0 * d3 * w1 ** 2 * w2 + d2 * (3.0 * w2 ** 2 + 4.0 * w1 * w3) + d1 * w4,
    ])


class Circle(TrajectorySource):
    """Horizontal circle at constant speed, world ENU.

    ``p(θ) = (cx + R cos θ, cy ± R sin θ, height_m)`` (``+`` counter-clockwise
    seen from above, ``-`` for ``clockwise``), θ = (speed/R) t after the
    optional ``ramp_s`` (s) start ramp (:class:`PhaseRamp`); with a finite ``end_s`` (s) it
    slows down over the last ``ramp_s`` seconds and rests from ``end_s`` on. It starts at
    ``(cx + R, cy, height_m)``. ``center`` is (2,) m (x, y). ``yaw_mode``
    ``'constant'`` holds ``yaw`` (rad); ``'tangent'`` points body x along the
    direction of travel (yaw = ±(θ + π/2), continuous, also during the ramp).
    """

    def __init__(self, radius_m, speed_m_s, height_m=1.5, center=(0.0, 0.0), clockwise=False,
                 yaw_mode='constant', yaw=0.0, ramp_s=0.0, end_s=math.inf):
        self.radius_m = positive_float('radius_m', radius_m)
        self.speed_m_s = positive_float('speed_m_s', speed_m_s)
        self.height_m = finite_float('height_m', height_m)
        self.center = as_finite_vector(center, 2, 'center')
        self.clockwise = bool(clockwise)
        if yaw_mode not in ('constant', 'tangent'):
            raise ValueError(f"yaw_mode must be 'constant' or 'tangent', got {yaw_mode!r}")
        self.yaw_mode = yaw_mode
        self.yaw = finite_float('yaw', yaw)
        self.phase = PhaseRamp(self.speed_m_s / self.radius_m, ramp_s, end_s)

    @property
    def duration_s(self):
        """``end_s`` (s): math.inf unless it was given."""
        return self.phase.end_s

    @property
    def period_s(self):
        """Time (s) of one lap at full speed."""
        return 2.0 * math.pi * self.radius_m / self.speed_m_s

    def flat_output(self, t):
        """Flat output at ``t`` (s)."""
        phase = self.phase.derivatives(check_time(t))
        theta = phase[0]
        sign = -1.0 if self.clockwise else 1.0
        curve = np.array([[self.radius_m * math.cos(theta + k * math.pi / 2),
                           sign * self.radius_m * math.sin(theta + k * math.pi / 2), 0.0]
                          for k in range(5)])
        d = _compose(curve, phase)
        d[0] += (self.center[0], self.center[1], self.height_m)
        if self.yaw_mode == 'tangent':
            yaw = (sign * (theta + 0.5 * math.pi), sign * phase[1], sign * phase[2])
        else:
            yaw = (self.yaw, 0.0, 0.0)
        return FlatOutput(d[0], d[1], d[2], d[3], d[4], *yaw)


def _common_period(frequencies):
    """Smallest θ-period (rad) shared by sin(f_i θ), frequencies as rationals (den <= 1000)."""
    fractions = [Fraction(f).limit_denominator(1000) for f in frequencies]
    numerators = [fr.numerator for fr in fractions]
    denominators = [fr.denominator for fr in fractions]
    return 2.0 * math.pi * math.lcm(*denominators) / math.gcd(*numerators)


class Lissajous(TrajectorySource):
    """3-D Lissajous curve time-scaled to a given peak speed, world ENU.

    ``p_i(θ) = center_i + A_i sin(f_i θ + φ_i)`` with ``amplitudes`` A (3,) m,
    relative ``frequencies`` f (3,) (positive; treated as rationals with
    denominators up to 1000 to find the period), ``phases`` φ (3,) rad and
    ``center`` (3,) m. The phase grows as θ̇ = Ω (after the optional ``ramp_s``
    start ramp, :class:`PhaseRamp`), where Ω (rad/s) is chosen once so that the
    peak speed over one period equals ``v_max_m_s``: Ω = v_max / max_θ |dp/dθ|,
    the maximum found on a dense grid and refined by a bounded scalar search.
    ``yaw`` (rad) is held constant. A finite ``end_s`` (s) slows it down over the last
    ``ramp_s`` seconds to rest at ``end_s``.
    """

    def __init__(self, amplitudes, frequencies=(1.0, 2.0, 1.0), phases=(0.0, 0.0, 0.0),
                 center=(0.0, 0.0, 1.5), v_max_m_s=PAPER_ROBUSTNESS_V_MAX_M_S, yaw=0.0,
                 ramp_s=0.0, end_s=math.inf):
        self.amplitudes = as_finite_vector(amplitudes, 3, 'amplitudes')
        self.frequencies = as_finite_vector(frequencies, 3, 'frequencies')
        if np.any(self.frequencies <= 0.0):
            raise ValueError(f'frequencies must be positive, got {self.frequencies.tolist()}')
        self.phases = as_finite_vector(phases, 3, 'phases')
        self.center = as_finite_vector(center, 3, 'center')
        self.v_max_m_s = positive_float('v_max_m_s', v_max_m_s)
        self.yaw = finite_float('yaw', yaw)
        moving = np.abs(self.amplitudes) > 0.0
        if not np.any(moving):
            raise ValueError(f'amplitudes must not all be zero, got {self.amplitudes.tolist()}')
        self.period_rad = _common_period(self.frequencies[moving])
        self.peak_curve_speed = self._peak_curve_speed()
        self.phase = PhaseRamp(self.v_max_m_s / self.peak_curve_speed, ramp_s, end_s)

    def _curve_speed(self, theta):
        """|dp/dθ| (m/rad) at phases ``theta`` (K,)."""
        theta = np.asarray(theta, dtype=float)
        d1 = (self.amplitudes * self.frequencies)[:, None] * np.cos(
            self.frequencies[:, None] * theta[None, :] + self.phases[:, None])
        return np.linalg.norm(d1, axis=0)

    def _peak_curve_speed(self):
        count = int(min(max(4000 * self.period_rad / (2 * math.pi), 4000), 200000))
        grid = np.linspace(0.0, self.period_rad, count, endpoint=False)
        speeds = self._curve_speed(grid)
        best = int(np.argmax(speeds))
        step = grid[1] - grid[0]
        result = minimize_scalar(lambda th: -self._curve_speed([th])[0],
                                 bounds=(grid[best] - step, grid[best] + step),
                                 method='bounded', options={'xatol': 1e-12})
        return max(float(speeds[best]), -float(result.fun))

    @property
    def rate_rad_s(self):
        """Final phase rate Ω (rad/s)."""
        return self.phase.rate

    @property
    def period_s(self):
        """Time (s) of one full period at full speed."""
        return self.period_rad / self.phase.rate

    @property
    def duration_s(self):
        """``end_s`` (s): math.inf unless it was given."""
        return self.phase.end_s

    def flat_output(self, t):
        """Flat output at ``t`` (s)."""
        phase = self.phase.derivatives(check_time(t))
        arg = self.frequencies * phase[0] + self.phases
        curve = np.array([self.amplitudes * self.frequencies ** k * np.sin(arg + k * math.pi / 2)
                          for k in range(5)])
        d = _compose(curve, phase)
        d[0] += self.center
        return FlatOutput(d[0], d[1], d[2], d[3], d[4], self.yaw, 0.0, 0.0)


class Sampled(TrajectorySource):
    """Trajectory through sampled points, interpolated by a spline.

    ``times`` (K,) s strictly increasing, ``positions`` (K, 3) m world ENU,
    ``yaws`` (K,) rad (unwrapped before interpolation; None = all 0).
    ``degree`` 3 uses ``scipy.interpolate.CubicSpline`` (``bc_type`` passed on,
    default not-a-knot; its snap is 0 and its jerk is piecewise constant);
    degree 5 uses a quintic interpolating B-spline (needs K >= 6; continuous
    snap). Before ``times[0]`` and after ``times[-1]`` the end points are held
    at rest. ``duration_s`` is ``times[-1]``.
    """

    def __init__(self, times, positions, yaws=None, degree=3, bc_type='not-a-knot'):
        times = np.asarray(times, dtype=float).reshape(-1)
        if times.size < 2 or not np.all(np.isfinite(times)):
            raise ValueError(f'times must hold >= 2 finite values, got {times.tolist()}')
        if np.any(np.diff(times) <= 0.0):
            raise ValueError(f'times must be strictly increasing, got {times.tolist()}')
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (times.size, 3) or not np.all(np.isfinite(positions)):
            raise ValueError(f'positions must be finite with shape ({times.size}, 3), got '
                             f'shape {positions.shape}')
        yaws = np.zeros(times.size) if yaws is None else np.asarray(yaws, dtype=float)
        if yaws.shape != (times.size,) or not np.all(np.isfinite(yaws)):
            raise ValueError(f'yaws must be finite with shape ({times.size},), got '
                             f'{yaws.tolist()}')
        values = np.column_stack([positions, np.unwrap(yaws)])
        if degree == 3:
            self._spline = CubicSpline(times, values, axis=0, bc_type=bc_type)
        elif degree == 5:
            if times.size < 6:
                raise ValueError(f'degree 5 needs >= 6 samples, got {times.size}')
            self._spline = make_interp_spline(times, values, k=5)
        else:
            raise ValueError(f'degree must be 3 or 5, got {degree!r}')
        self.times = times
        self.degree = degree
        self._first = FlatOutput.stationary(positions[0], values[0, 3])
        self._last = FlatOutput.stationary(positions[-1], values[-1, 3])

    @property
    def duration_s(self):
        """Last sample time (s); the last sample is held afterwards."""
        return float(self.times[-1])

    def flat_output(self, t):
        """Flat output at ``t`` (s): spline values and derivatives, ends held."""
        t = check_time(t)
        if t < self.times[0]:
            return self._first
        if t > self.times[-1]:
            return self._last
        d = np.array([self._spline(t, nu) if nu <= self.degree else np.zeros(4)
                      for nu in range(5)])
        return FlatOutput(d[0, :3], d[1, :3], d[2, :3], d[3, :3], d[4, :3],
                          d[0, 3], d[1, 3], d[2, 3])


# Paper presets (dimensions chosen here; the paper does not state them).
_ROBUST_CIRCLE = dict(radius_m=2.0, height_m=1.5, center=(0.0, 0.0))
_ROBUST_LISSAJOUS = dict(amplitudes=(3.0, 1.5, 0.5), frequencies=(1.0, 2.0, 1.0),
                         phases=(0.0, 0.0, 0.0), center=(0.0, 0.0, 1.5))
_AGGRESSIVE_LISSAJOUS = dict(amplitudes=(4.75, 1.5, 0.25), frequencies=(1.0, 2.0, 2.0),
                             phases=(0.0, 0.0, 0.0), center=(0.0, 0.0, 1.5))
_DEFAULT_RAMP_S = {'circle': 2.0, 'lissajous': 2.0, 'aggressive': 4.0}
PAPER_TRAJECTORIES = ('hover', 'circle', 'lissajous', 'aggressive')


def paper_trajectory(name, v_max=None, ramp_s=None, end_s=math.inf):
    """A trajectory of the DQ-NMPC paper by ``name``, world ENU, arena centred at (0, 0).

    - ``'hover'``: hold (0, 0, 1.5) m, yaw 0.
    - ``'circle'`` (robustness study): radius 2.0 m at 1.5 m height around
      (0, 0), counter-clockwise, constant yaw 0, speed ``v_max`` (default
      4.68 m/s; centripetal acceleration v²/R = 10.95 m/s² at 4.68 m/s).
    - ``'lissajous'`` (robustness study): figure of eight, amplitudes
      (3.0, 1.5, 0.5) m, frequencies (1, 2, 1), centre (0, 0, 1.5) m, peak
      speed ``v_max`` (default 4.68 m/s; peak acceleration 7.66 m/s² = 0.78 g then).
    - ``'aggressive'``: amplitudes (4.75, 1.5, 0.25) m, frequencies (1, 2, 2),
      centre (0, 0, 1.5) m, so it spans x ±4.75, y ±1.5, z 1.25-1.75 m inside
      the 11 x 4.5 x 3.65 m arena; peak speed ``v_max`` (default 13.66 m/s),
      which gives Ω = 2.42 rad/s (period 2.59 s) and a peak kinematic
      acceleration |p̈| of 41.1 m/s² = 4.19 g (the paper: 4.2 g). For the
      1 kg paper vehicle its flatness thrust peaks at 43.6 N (above the 42 N
      bound) and its body rates at about 18 rad/s (above the 10 rad/s limits):
      any 4.2 g trajectory needs more than 42 N per kg.

    ``ramp_s`` (s): phase-rate start ramp so the trajectory starts at rest
    (default 2 s for circle and lissajous, 4 s for aggressive; 0 = none); ``end_s`` (s):
    where a finite one ends at rest after a ramp of the same length (hover ignores it).
    Raises ValueError for an unknown name.
    """
    if name not in PAPER_TRAJECTORIES:
        raise ValueError(f'unknown paper trajectory {name!r}; known: {list(PAPER_TRAJECTORIES)}')
    if name == 'hover':
        return Hover((0.0, 0.0, 1.5), 0.0)
    ramp = _DEFAULT_RAMP_S[name] if ramp_s is None else ramp_s
    if name == 'circle':
        speed = PAPER_ROBUSTNESS_V_MAX_M_S if v_max is None else v_max
        return Circle(speed_m_s=speed, ramp_s=ramp, end_s=end_s, **_ROBUST_CIRCLE)
    if name == 'lissajous':
        speed = PAPER_ROBUSTNESS_V_MAX_M_S if v_max is None else v_max
        return Lissajous(v_max_m_s=speed, ramp_s=ramp, end_s=end_s, **_ROBUST_LISSAJOUS)
    speed = PAPER_AGGRESSIVE_V_MAX_M_S if v_max is None else v_max
    return Lissajous(v_max_m_s=speed, ramp_s=ramp, end_s=end_s, **_AGGRESSIVE_LISSAJOUS)
