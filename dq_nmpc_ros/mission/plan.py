"""A mission planned from a start state, and its check against an arena (before anything arms).

:func:`plan_mission` builds every step's :class:`~dq_nmpc_ros.mission.motions.Motion` in
turn, each entered from where the one before it ends (a takeoff's when its reference is at
the target, a landing's when it reaches the floor): the references the flight manager will
publish if every step completes on time. :func:`check_mission` samples them and raises a
:class:`MissionError` naming the first step that leaves the arena, the time into the step
and the bound crossed; takeoff and land steps may go near the floor, the others keep the
margin from it too (:meth:`~dq_nmpc_ros.mission.arena.Arena.first_violation`).
"""

import dataclasses

import numpy as np

from dq_nmpc_ros.mission.flight_config import FlightConfig
from dq_nmpc_ros.mission.mission import GROUND_STEPS, step_kind
from dq_nmpc_ros.mission.motions import step_motion
from dq_nmpc_ros.trajectories.base import FlatOutput

#: Sampling (s) of the planned references in :func:`check_mission`: between samples a path
#: bulges out by at most a dt² / 8 (1.3 cm at the aggressive trajectory's 41 m/s²).
CHECK_SAMPLE_S = 0.05


class MissionError(ValueError):
    """A mission that cannot be flown from here (e.g. a step outside the arena)."""


@dataclasses.dataclass(frozen=True, eq=False)
class PlannedStep:
    """Step ``index`` (from 0) of a plan: its ``text`` (as on flight/step) and ``motion``."""

    index: int
    text: str
    kind: str
    motion: object

    @property
    def airborne(self):
        """Whether the arena's floor margin applies (every step but takeoff and land)."""
        return self.kind not in GROUND_STEPS


def plan_mission(mission, start, config=None, in_air=False, rest_z_m=None):
    """The :class:`PlannedStep` list of ``mission`` from the flat output ``start``.

    ``in_air``: the mission starts from a hold at ``start`` (a leading takeoff step is then
    skipped, as the manager does); else from rest on the floor at ``start`` (its height is
    the rest height). ``rest_z_m`` (m): the floor's rest height when ``in_air`` (None: the
    landing does not end). Step times are local (each motion starts at 0).
    """
    config = FlightConfig() if config is None else config
    entry = start
    if not in_air:
        rest_z_m = float(start.position[2])
    planned = []
    for index, step in enumerate(mission.steps):
        kind = step_kind(step)
        if kind == 'takeoff' and in_air:
            continue
        motion = step_motion(step, entry, 0.0, config, rest_z_m)
        planned.append(PlannedStep(index, mission.step_text(index), kind, motion))
        if np.isfinite(motion.length_s):
            entry = motion.source.flat_output(motion.length_s)
    return planned


def check_plan(planned, arena, sample_s=CHECK_SAMPLE_S):
    """Raise :class:`MissionError` at the first sample of ``planned`` outside ``arena``.

    Each step is sampled every ``sample_s`` (s) from its start to its end (a landing to the
    floor; an endless one for 60 s); the message names the step, the time into it and the
    bound crossed.
    """
    for item in planned:
        length = item.motion.length_s if np.isfinite(item.motion.length_s) else 60.0
        times = np.append(np.arange(0.0, length, sample_s), length)
        positions = [item.motion.source.flat_output(t).position for t in times]
        violation = arena.first_violation(positions, airborne=item.airborne)
        if violation is not None:
            index, bound = violation
            raise MissionError(f'mission step {item.text} leaves the arena '
                               f'{times[index]:.2f} s into the step: {bound}')


def check_mission(mission, arena, start_position, start_yaw=0.0, config=None, in_air=False,
                  rest_z_m=None):
    """Check ``mission`` flown from ``start_position`` (3,) m (at rest) against ``arena``.

    Returns the plan (:func:`plan_mission`); raises :class:`MissionError` naming the step,
    the time into it and the bound, e.g. ``mission step 2/3 trajectory circle leaves the
    arena 7.32 s into the step: x = 5.30 m > 5.00 m (max 5.5 m - margin 0.5 m)``.
    """
    start = FlatOutput.stationary(start_position, start_yaw)
    planned = plan_mission(mission, start, config, in_air, rest_z_m)
    check_plan(planned, arena)
    return planned
