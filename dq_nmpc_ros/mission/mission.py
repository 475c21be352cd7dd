"""Missions: a list of steps (takeoff, goto, trajectory, hold, land), validated when loaded.

YAML (``load_mission``; shipped files in ``config/missions/``), world ENU, SI units::

    name: circle                    # optional; default: the file's stem
    steps:
      - takeoff: {height_m: 1.5}    # 0 or absent: the manager's takeoff_height_m
      - trajectory:
          name: circle              # hover | circle | lissajous | aggressive
          duration_s: 20.0          # the step's length, after its approach if one is needed
          v_max_m_s: 2.0            # circle speed / Lissajous peak speed; 0: the paper's
          circle: {radius_m: 2.0, height_m: 1.5, center_m: [0.0, 0.0]}
      - goto: {position_m: [1.0, 0.0, 1.5], yaw_rad: 1.57, speed_m_s: 0.5}
      - hold: {duration_s: 3.0}
      - land: {}                    # speed_m_s 0 or absent: the manager's land_speed_m_s

Each step is a mapping with one key, its kind. Rules: at least one step; ``takeoff`` only as
the first step, ``land`` only as the last. Errors name the step (from 1) and the field, e.g.
``mission step 2 (trajectory): circle.radius_m must be positive, got -1.0``. How each step
becomes a reference: :mod:`dq_nmpc_ros.mission.motions`; docs/flight.md ("Missions").
"""

import dataclasses

import numpy as np

from dq_nmpc_ros.common.config_io import ConfigBase, read_yaml, require, require_finite
from dq_nmpc_ros.common.paths import config_dir, shipped_file
from dq_nmpc_ros.trajectories.composed import Translated
from dq_nmpc_ros.trajectories.config import (
    CircleParams, HoverParams, LissajousParams, ReferenceConfig, make_trajectory,
)
from dq_nmpc_ros.trajectories.sources import PAPER_TRAJECTORIES, Circle, Hover, Lissajous

STEP_KINDS = ('takeoff', 'goto', 'trajectory', 'hold', 'land')
#: Steps that start or end on the floor: the arena's floor margin does not apply to them.
GROUND_STEPS = frozenset(('takeoff', 'land'))


def _non_negative(name, value):
    require_finite(name, value)
    require(value >= 0.0, f'{name} must be >= 0, got {value}')


@dataclasses.dataclass(frozen=True)
class TakeoffStep(ConfigBase):
    """Climb vertically ``height_m`` (m) above where the vehicle rests, at most ``speed_m_s``.

    0 (the default) takes the manager's ``takeoff_height_m`` / ``takeoff_speed_m_s``.
    """

    height_m: float = 0.0
    speed_m_s: float = 0.0

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        _non_negative('height_m', self.height_m)
        _non_negative('speed_m_s', self.speed_m_s)


@dataclasses.dataclass(frozen=True)
class GotoStep(ConfigBase):
    """Minimum-jerk move to ``position_m`` (3,) m at heading ``yaw_rad`` (None: keep the yaw).

    ``speed_m_s``: the move's peak speed (0: the manager's ``goto_speed_m_s``).
    """

    position_m: tuple[float, ...] = ()
    yaw_rad: float | None = None
    speed_m_s: float = 0.0

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        require(len(self.position_m) == 3,
                f'position_m needs 3 numbers [x, y, z] (m), got {list(self.position_m)}')
        require_finite('position_m', *self.position_m)
        if self.yaw_rad is not None:
            require_finite('yaw_rad', self.yaw_rad)
        _non_negative('speed_m_s', self.speed_m_s)


@dataclasses.dataclass(frozen=True)
class TrajectoryStep(ConfigBase):
    """``duration_s`` (s) of the trajectory ``name`` (hover, circle, lissajous, aggressive).

    Its parameters: ``v_max_m_s`` (m/s; 0: the paper's 4.68, or 13.66 for aggressive),
    ``ramp_s`` (s: the speed ramps up over the first and down over the last ``ramp_s``
    seconds, so the step starts and ends at rest; 0: none, it then ends moving), the
    ``hover``, ``circle`` and ``lissajous`` blocks of the reference node
    (:class:`~dq_nmpc_ros.trajectories.config.ReferenceConfig`), and ``center_m`` ((3,) m, or
    empty: the block's own centre): where the trajectory's centre is put (the hover
    position; the circle's centre and height; the Lissajous centre).
    """

    name: str = ''
    duration_s: float = 0.0
    v_max_m_s: float = 0.0
    ramp_s: float = 2.0
    center_m: tuple[float, ...] = ()
    hover: HoverParams = dataclasses.field(default_factory=HoverParams)
    circle: CircleParams = dataclasses.field(default_factory=CircleParams)
    lissajous: LissajousParams = dataclasses.field(default_factory=LissajousParams)

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        require(self.name in PAPER_TRAJECTORIES,
                f'name must be one of {list(PAPER_TRAJECTORIES)}, got {self.name!r}')
        require_finite('duration_s', self.duration_s)
        require(self.duration_s > 0.0, f'duration_s must be positive, got {self.duration_s}')
        _non_negative('v_max_m_s', self.v_max_m_s)
        _non_negative('ramp_s', self.ramp_s)
        if self.name != 'hover':
            require(self.duration_s >= 2.0 * self.ramp_s,
                    f'duration_s ({self.duration_s:g} s) must be at least twice ramp_s '
                    f'({self.ramp_s:g} s): the speed ramps up and down again')
        if self.center_m:
            require(len(self.center_m) == 3,
                    f'center_m needs 3 numbers [x, y, z] (m) or none, got {list(self.center_m)}')
            require_finite('center_m', *self.center_m)

    def path(self):
        """The trajectory in the step's own time (s from its start), without any approach.

        Built by :func:`~dq_nmpc_ros.trajectories.config.make_trajectory`: it starts at rest
        (after a ``ramp_s`` ramp) and rests from ``duration_s`` on; moved to ``center_m``.
        """
        config = ReferenceConfig(trajectory=self.name, v_max_m_s=self.v_max_m_s,
                                 ramp_s=self.ramp_s, hover=self.hover, circle=self.circle,
                                 lissajous=self.lissajous)
        source = make_trajectory(config, end_s=self.duration_s)
        if not self.center_m:
            return source
        return Translated(source, np.asarray(self.center_m) - trajectory_center(source))


def trajectory_center(source):
    """The centre (3,) m of a Hover, Circle or Lissajous source (its position, centre)."""
    if isinstance(source, Hover):
        return source.position
    if isinstance(source, Circle):
        return np.array([*source.center, source.height_m])
    if isinstance(source, Lissajous):
        return source.center
    raise ValueError(f'no centre for {source!r}')


@dataclasses.dataclass(frozen=True)
class HoldStep(ConfigBase):
    """Stop smoothly (if moving) and hold the pose for ``duration_s`` (s) from the step's start."""

    duration_s: float = 0.0

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        require_finite('duration_s', self.duration_s)
        require(self.duration_s > 0.0, f'duration_s must be positive, got {self.duration_s}')


@dataclasses.dataclass(frozen=True)
class LandStep(ConfigBase):
    """Stop, descend at most ``speed_m_s`` (0: the manager's ``land_speed_m_s``), disarm."""

    speed_m_s: float = 0.0

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        _non_negative('speed_m_s', self.speed_m_s)


STEP_TYPES = {'takeoff': TakeoffStep, 'goto': GotoStep, 'trajectory': TrajectoryStep,
              'hold': HoldStep, 'land': LandStep}
_KINDS = {cls: kind for kind, cls in STEP_TYPES.items()}


def step_kind(step):
    """The kind (``'takeoff'``, ...) of a step object."""
    return _KINDS[type(step)]


def step_label(step):
    """``'<kind>'``, or ``'trajectory <name>'`` for a trajectory step."""
    kind = step_kind(step)
    return f'{kind} {step.name}' if kind == 'trajectory' else kind


@dataclasses.dataclass(frozen=True)
class Mission:
    """A named tuple of steps (:data:`STEP_TYPES` instances); checked when built."""

    name: str
    steps: tuple

    def __post_init__(self):
        object.__setattr__(self, 'steps', tuple(self.steps))
        if not self.steps:
            raise ValueError(f'mission {self.name!r} has no steps')
        count = len(self.steps)
        for index, step in enumerate(self.steps, start=1):
            if type(step) not in _KINDS:
                raise ValueError(f'mission step {index}: not a step: {step!r}')
            kind = step_kind(step)
            if kind == 'takeoff' and index != 1:
                raise ValueError(f'mission step {index} (takeoff): takeoff may only be the '
                                 f'first step')
            if kind == 'land' and index != count:
                raise ValueError(f'mission step {index} (land): land may only be the last '
                                 f'step ({count} steps)')

    def step_text(self, index):
        """``'<index + 1>/<count> <label>'`` of step ``index`` (from 0), as on flight/step."""
        return f'{index + 1}/{len(self.steps)} {step_label(self.steps[index])}'

    @property
    def starts_with_takeoff(self):
        """Whether the first step is a takeoff (the mission may start on the floor)."""
        return step_kind(self.steps[0]) == 'takeoff'


def parse_step(index, item):
    """Step ``index`` (from 1) of a mission file (a one-key mapping) -> a step object.

    Raises ValueError naming the step and the field.
    """
    if not isinstance(item, dict) or len(item) != 1:
        raise ValueError(f'mission step {index}: must be a mapping with one key, the kind '
                         f'({", ".join(STEP_KINDS)}), got {item!r}')
    (kind, fields), = item.items()
    if kind not in STEP_TYPES:
        raise ValueError(f'mission step {index}: unknown kind {kind!r}; kinds: '
                         f'{list(STEP_KINDS)}')
    try:
        return STEP_TYPES[kind].from_dict({} if fields is None else fields)
    except ValueError as error:
        raise ValueError(f'mission step {index} ({kind}): {error}') from error


def mission_from_dict(data, default_name='mission'):
    """A :class:`Mission` from a mapping ``{name, steps}``; ValueError naming the step/field."""
    if not isinstance(data, dict):
        raise ValueError(f'a mission must be a mapping with "steps", got {data!r}')
    unknown = sorted(set(data) - {'name', 'steps'})
    if unknown:
        raise ValueError(f'unknown mission key(s) {unknown}; known keys: [name, steps]')
    steps = data.get('steps')
    if not isinstance(steps, list) or not steps:
        raise ValueError(f'mission "steps" must be a non-empty list, got {steps!r}')
    name = data.get('name', default_name)
    if not isinstance(name, str) or not name:
        raise ValueError(f'mission name must be a non-empty string, got {name!r}')
    return Mission(name, [parse_step(i, item) for i, item in enumerate(steps, start=1)])


def missions_dir():
    """The folder of the shipped missions (``config/missions``)."""
    return config_dir() / 'missions'


def load_mission(name_or_path):
    """The :class:`Mission` of a YAML file, or of a shipped one by name (``'circle'``).

    Raises ValueError naming the file, the step and the field, or listing the shipped
    missions.
    """
    path = shipped_file(name_or_path, 'missions', 'mission')
    try:
        return mission_from_dict(read_yaml(path), default_name=path.stem)
    except ValueError as error:
        raise ValueError(f'{path}: {error}') from error


def flight_mission(trajectory, duration_s, v_max_m_s=0.0, takeoff_height_m=0.0, ramp_s=2.0):
    """The mission "takeoff, ``duration_s`` s of ``trajectory`` at ``v_max_m_s``, land".

    ``trajectory``: hover, circle, lissajous or aggressive, with the reference node's default
    parameters (the circle: 2 m radius at 1.5 m around the origin); ``v_max_m_s`` (m/s; 0:
    the paper's); ``takeoff_height_m`` (m; 0: the manager's); ``ramp_s`` (s). Raises
    ValueError (naming the field) for bad values.
    """
    step = parse_step(2, {'trajectory': {'name': trajectory, 'duration_s': duration_s,
                                         'v_max_m_s': v_max_m_s, 'ramp_s': ramp_s}})
    return Mission(f'{trajectory}', [TakeoffStep(height_m=takeoff_height_m), step, LandStep()])


def first_trajectory_start(mission):
    """Where the first trajectory starts: ``((3,) m, yaw rad)``, or None.

    None when a goto, hold or land comes before it (then nothing starts there).
    """
    for step in mission.steps:
        kind = step_kind(step)
        if kind == 'trajectory':
            start = step.path().flat_output(0.0)
            return start.position, start.yaw
        if kind != 'takeoff':
            return None
    return None


def start_position_hint(mission, floor_z_m=0.0):
    """Where a vehicle should rest so the mission needs no approach: ``((3,) m, yaw rad)``.

    Below the start of a trajectory that directly follows the takeoff, at ``floor_z_m`` (m),
    facing its start yaw (a takeoff there climbs straight to the trajectory's start when its
    height matches); else (0, 0, ``floor_z_m``), yaw 0.
    """
    found = first_trajectory_start(mission)
    if found is None:
        return np.array([0.0, 0.0, float(floor_z_m)]), 0.0
    position, yaw = found
    return np.array([position[0], position[1], float(floor_z_m)]), float(yaw)
