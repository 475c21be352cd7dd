"""A goal pose -> a minimum-jerk move from the current pose, sampled as a reference window.

The move (:class:`~dq_nmpc_ros.trajectories.sources.Setpoint`: position and yaw, roll/pitch
level) lasts ``max(min_duration_s, distance / speed_m_s)``; it is sampled once, densely, and the
goal is held after it (a reference sampler holds the last sample).
"""

import dataclasses

import numpy as np

from dq_nmpc_ros.algebra import as_finite_vector, yaw_of
from dq_nmpc_ros.trajectories.flatness import sample_reference
from dq_nmpc_ros.trajectories.sources import Setpoint

#: Sampling of a goal's minimum-jerk move (s), and the most samples it may take.
GOAL_SAMPLE_DT_S = 0.02
GOAL_MAX_SAMPLES = 2000


def goal_duration_s(start_position, goal_position, speed_m_s, min_duration_s):
    """Duration (s) of the move: ``max(min_duration_s, |goal - start| / speed_m_s)``."""
    distance = float(np.linalg.norm(as_finite_vector(goal_position, 3, 'goal_position')
                                    - as_finite_vector(start_position, 3, 'start_position')))
    return max(float(min_duration_s), distance / float(speed_m_s))


def plan_goal(state, start_s, goal_position, goal_rotation, vehicle, speed_m_s, min_duration_s,
              hold_s=0.0):
    """Reference samples of the move from ``state`` to the goal -> ``(ReferenceSamples, s)``.

    ``state``: current Newton-Euler state (13,) (its position and yaw start the move);
    ``start_s``: time (s) of that state, the samples' time origin; ``goal_position`` (3,) m world
    ENU; ``goal_rotation`` (4,) body -> world, only its yaw is used; ``hold_s``: how long past
    the move to sample (e.g. the horizon). Returns the samples (times in s, absolute) and the
    move's duration (s). Raises ValueError for non-finite input.
    """
    state = as_finite_vector(state, 13, 'state')
    duration = goal_duration_s(state[0:3], goal_position, speed_m_s, min_duration_s)
    source = Setpoint(state[0:3], yaw_of(state[6:10]), goal_position, yaw_of(goal_rotation),
                      duration)
    span = duration + float(hold_s)
    step = max(GOAL_SAMPLE_DT_S, span / GOAL_MAX_SAMPLES)
    times = np.arange(0.0, span + step, step)
    samples = sample_reference(source, times, vehicle)
    return dataclasses.replace(samples, time_s=times + float(start_s)), duration
