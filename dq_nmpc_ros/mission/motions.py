"""The references of a flight: takeoff, stop and hold, goto, trajectory steps, landing.

Each is a :class:`Motion`: a trajectory source in its own time (t = 0 when it starts) and
the absolute time of that start, entered from the flat output the reference had then
(``entry``), so position, velocity and acceleration are continuous at every change (yaw,
yaw rate and yaw acceleration too, up to whole turns). World ENU, SI units, a
:class:`~dq_nmpc_ros.mission.flight_config.FlightConfig` for the speeds and limits.

- takeoff: the minimum-jerk climb from rest to rest ``height_m`` higher, its duration set so
  the peak speed is the takeoff speed (1.875 h / T); never above the target.
- stop (hold): the minimum-jerk stop with a free end point
  (:func:`~dq_nmpc_ros.trajectories.transitions.stop`), at most ``stop_acceleration_m_s2``
  from the speed; on a trajectory's path when the trajectory can stop along it
  (:func:`path_stop`).
- goto: a quintic from the entry to rest at the target, peak speed at most the goto speed
  and peak yaw rate at most ``yaw_rate_rad_s`` for a start at rest.
- trajectory: an approach (a quintic from the entry to the trajectory's start state, as a
  goto) unless the entry is the start already, then the trajectory, whose time starts when
  the approach ends (at once without one).
- landing: stop, then a vertical line down at the land speed with smooth speed ramps, to
  ``land_depth_m`` below the floor (endless without a known floor).
"""

import dataclasses
import math

import numpy as np

from dq_nmpc_ros.mission.mission import TrajectoryStep, step_kind
from dq_nmpc_ros.trajectories.base import FlatOutput
from dq_nmpc_ros.trajectories.composed import Chain
from dq_nmpc_ros.trajectories.sources import Hover, Setpoint
from dq_nmpc_ros.trajectories.transitions import Line, Quintic, stop, stop_duration_s

#: Peak speed of the minimum-jerk move 10τ³ - 15τ⁴ + 6τ⁵, per distance / duration.
MIN_JERK_PEAK_SPEED = 1.875
#: A state this close to another (m, m/s, m/s², rad, rad/s, rad/s²) counts as the same.
SAME_STATE_TOLERANCE = 1e-6
DOWN = np.array([0.0, 0.0, -1.0])


@dataclasses.dataclass(frozen=True, eq=False)
class Motion:
    """A reference ``source`` in its own time, started at ``origin_s`` (s, absolute).

    ``kind``: ``'takeoff'``, ``'stop'``, ``'goto'``, ``'trajectory'``, ``'landing'``;
    ``length_s`` (s): when it is complete in its own time (math.inf: only an event ends
    it); ``target`` (3,) m for a takeoff; ``step``/``approach_s`` for a trajectory (its
    path starts ``approach_s`` after the motion).
    """

    kind: str
    source: object
    origin_s: float
    length_s: float
    target: np.ndarray | None = None
    step: TrajectoryStep | None = None
    approach_s: float = 0.0

    def local_s(self, t):
        """The motion's own time (s) at absolute time ``t`` (s)."""
        return float(t) - self.origin_s

    def flat(self, t):
        """The reference's :class:`FlatOutput` at absolute time ``t`` (s)."""
        return self.source.flat_output(self.local_s(t))

    def complete(self, t):
        """Whether the motion is complete at absolute time ``t`` (s)."""
        return self.local_s(t) >= self.length_s


def at_rest(flat):
    """Whether ``flat`` has no velocity, acceleration, yaw rate or yaw acceleration."""
    moving = np.concatenate([flat.velocity, flat.acceleration,
                             [flat.yaw_rate, flat.yaw_acceleration]])
    return bool(np.all(np.abs(moving) <= SAME_STATE_TOLERANCE))


def same_state(a, b):
    """Whether the flat outputs ``a`` and ``b`` agree in p, v, a and yaw (mod 2π) and its rates."""
    difference = np.concatenate([a.position - b.position, a.velocity - b.velocity,
                                 a.acceleration - b.acceleration,
                                 [math.remainder(a.yaw - b.yaw, 2.0 * math.pi),
                                  a.yaw_rate - b.yaw_rate,
                                  a.yaw_acceleration - b.yaw_acceleration]])
    return bool(np.all(np.abs(difference) <= SAME_STATE_TOLERANCE))


def move_duration_s(entry, target_position, target_yaw, speed_m_s, config):
    """Duration (s) of a quintic move from ``entry`` to ``target_position`` (3,) m, yaw (rad).

    At least ``transition_min_s``, the stop of the entry's speed, and the minimum-jerk times
    for the distance at ``speed_m_s`` (m/s) and the turn (the short way) at
    ``yaw_rate_rad_s`` peak rates.
    """
    distance = float(np.linalg.norm(np.asarray(target_position, dtype=float) - entry.position))
    turn = abs(math.remainder(float(target_yaw) - entry.yaw, 2.0 * math.pi))
    return max(stop_duration_s(entry, config.stop_acceleration_m_s2, config.transition_min_s),
               MIN_JERK_PEAK_SPEED * distance / speed_m_s,
               MIN_JERK_PEAK_SPEED * turn / config.yaw_rate_rad_s)


def takeoff_motion(rest_position, rest_yaw, origin_s, height_m, speed_m_s):
    """The climb from rest at ``rest_position`` (3,) m to ``height_m`` (m) above it.

    Peak speed ``speed_m_s`` (m/s) halfway up; the target is held afterwards.
    """
    rest = np.asarray(rest_position, dtype=float)
    target = rest + np.array([0.0, 0.0, float(height_m)])
    duration = MIN_JERK_PEAK_SPEED * float(height_m) / float(speed_m_s)
    source = Setpoint(rest, rest_yaw, target, rest_yaw, duration)
    return Motion('takeoff', source, origin_s, duration, target=target)


def stop_motion(entry, origin_s, config):
    """From ``entry`` to rest (the hold), or hold ``entry`` if it is at rest already."""
    if at_rest(entry):
        return Motion('stop', Hover(entry.position, entry.yaw), origin_s, 0.0)
    source = stop(entry, config.stop_acceleration_m_s2, config.transition_min_s)
    return Motion('stop', source, origin_s, source.duration_s)


def goto_motion(entry, origin_s, position, yaw, speed_m_s, config):
    """From ``entry`` to rest at ``position`` (3,) m, heading ``yaw`` (rad; None: keep it)."""
    position = np.asarray(position, dtype=float)
    yaw = entry.yaw if yaw is None else float(yaw)
    duration = move_duration_s(entry, position, yaw, speed_m_s, config)
    source = Quintic(entry, FlatOutput.stationary(position, yaw), duration)
    return Motion('goto', source, origin_s, duration)


def trajectory_motion(entry, origin_s, step, config):
    """The trajectory step ``step`` entered from ``entry`` (an approach first if needed)."""
    path = step.path()
    start = path.flat_output(0.0)
    if same_state(entry, start):
        return Motion('trajectory', path, origin_s, step.duration_s, step=step)
    approach_s = move_duration_s(entry, start.position, start.yaw, config.goto_speed_m_s,
                                 config)
    source = Chain([(Quintic(entry, start, approach_s), approach_s), (path, math.inf)])
    return Motion('trajectory', source, origin_s, approach_s + step.duration_s, step=step,
                  approach_s=approach_s)


def path_stop(motion, t):
    """``motion`` (a trajectory) stopping along its path from time ``t`` (s), or None.

    The trajectory rebuilt to slow down over its ``ramp_s`` from ``t`` on (the same
    reference before ``t``, continuous to the fourth derivative at ``t``), if ``t`` is past
    its approach and start ramp and before its own slow-down; None otherwise (then stop with
    :func:`stop_motion`), and for hover or a trajectory without ramps.
    """
    step = motion.step
    if motion.kind != 'trajectory' or step.name == 'hover' or step.ramp_s <= 0.0:
        return None
    path_s = motion.local_s(t) - motion.approach_s
    if path_s < step.ramp_s or path_s + step.ramp_s >= step.duration_s:
        return None
    shorter = dataclasses.replace(step, duration_s=path_s + step.ramp_s)
    source = shorter.path()
    if motion.approach_s > 0.0:
        source = Chain([(motion.source.sources[0], motion.approach_s), (source, math.inf)])
    return Motion('trajectory', source, motion.origin_s, motion.approach_s + shorter.duration_s,
                  step=shorter, approach_s=motion.approach_s)


def landing_motion(entry, origin_s, speed_m_s, floor_z_m, config):
    """Stop (if moving), then descend at ``speed_m_s`` to ``land_depth_m`` below ``floor_z_m``.

    ``floor_z_m`` (m): the rest height on the floor, or None (the descent does not end).
    ``length_s`` of the result: when the reference reaches the floor (math.inf without one).
    """
    ramp = max(config.transition_min_s,
               Line.PEAK_RAMP_SLOPE * speed_m_s / config.stop_acceleration_m_s2)
    segments, stop_s, top = [], 0.0, entry
    if not at_rest(entry):
        stopping = stop(entry, config.stop_acceleration_m_s2, config.transition_min_s)
        stop_s = stopping.duration_s
        top = stopping.flat_output(stop_s)
        segments.append((stopping, stop_s))
    if floor_z_m is None:
        length, touchdown = math.inf, math.inf
    else:
        drop = float(top.position[2] - floor_z_m)
        length = max(drop + config.land_depth_m, speed_m_s * ramp)
        # The line covers speed * ramp / 2 in its start ramp, then speed per second.
        touchdown = stop_s + (max(drop, 0.0) / speed_m_s + ramp / 2.0
                              if drop >= speed_m_s * ramp / 2.0 else ramp)
    line = Line(top.position, DOWN, speed_m_s, ramp, length, top.yaw)
    segments.append((line, math.inf))
    return Motion('landing', Chain(segments), origin_s, touchdown)


def step_motion(step, entry, origin_s, config, rest_z_m=None):
    """The :class:`Motion` of a mission step entered from ``entry`` at ``origin_s`` (s).

    ``rest_z_m`` (m): the height the vehicle rests at on the floor (the landing's floor),
    or None. A takeoff starts from ``entry``'s position and yaw (at rest on the floor); a
    hold's ``length_s`` is its duration.
    """
    kind = step_kind(step)
    if kind == 'takeoff':
        height = step.height_m or config.takeoff_height_m
        speed = step.speed_m_s or config.takeoff_speed_m_s
        return takeoff_motion(entry.position, entry.yaw, origin_s, height, speed)
    if kind == 'goto':
        return goto_motion(entry, origin_s, step.position_m, step.yaw_rad,
                           step.speed_m_s or config.goto_speed_m_s, config)
    if kind == 'trajectory':
        return trajectory_motion(entry, origin_s, step, config)
    if kind == 'hold':
        return dataclasses.replace(stop_motion(entry, origin_s, config),
                                   length_s=step.duration_s)
    return landing_motion(entry, origin_s, step.speed_m_s or config.land_speed_m_s, rest_z_m,
                          config)
