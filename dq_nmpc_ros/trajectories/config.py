"""ReferenceConfig: which trajectory the reference node publishes, and how.

Loaded like every config (:mod:`dq_nmpc_ros.common.config_io`), e.g. from the ROS
parameter file ``config/reference.yaml`` with
``ReferenceConfig.from_yaml(path, node='reference')``. :func:`make_trajectory`
turns it into a :class:`~dq_nmpc_ros.trajectories.base.TrajectorySource`.
"""

import dataclasses
import math

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite
from dq_nmpc_ros.trajectories.composed import Delayed
from dq_nmpc_ros.trajectories.sources import (
    PAPER_AGGRESSIVE_V_MAX_M_S, PAPER_ROBUSTNESS_V_MAX_M_S, Circle, Hover, Lissajous, Setpoint,
    paper_trajectory,
)

TRAJECTORY_TYPES = ('hover', 'setpoint', 'circle', 'lissajous', 'aggressive')
#: Lowest allowed publish rate of the reference window (Hz).
MIN_PUBLISH_RATE_HZ = 20.0


def _require_vector(name, values, size):
    require(len(values) == size, f'{name} needs {size} numbers, got {list(values)}')
    require_finite(name, *values)


def check_window(window_points, window_dt_s, publish_rate_hz):
    """Raise ValueError naming the field unless a reference window's settings are valid.

    ``window_points`` >= 2, ``window_dt_s`` (s) > 0, ``publish_rate_hz`` (Hz) >=
    :data:`MIN_PUBLISH_RATE_HZ`; shared by the reference node and the flight manager.
    """
    require(window_points >= 2, f'window_points must be >= 2, got {window_points}')
    require_finite('window_dt_s', window_dt_s)
    require(window_dt_s > 0.0, f'window_dt_s must be positive, got {window_dt_s}')
    require_finite('publish_rate_hz', publish_rate_hz)
    require(publish_rate_hz >= MIN_PUBLISH_RATE_HZ,
            f'publish_rate_hz must be >= {MIN_PUBLISH_RATE_HZ}, got {publish_rate_hz}')


def window_times(t, window_points, window_dt_s):
    """A window's sample times (window_points,) s: ``t, t + dt, ...`` (s)."""
    return [float(t) + i * window_dt_s for i in range(window_points)]


@dataclasses.dataclass(frozen=True)
class HoverParams(ConfigBase):
    """Hover point: ``position_m`` (3,) world ENU (m), ``yaw_rad`` (rad)."""

    position_m: tuple[float, ...] = (0.0, 0.0, 1.5)
    yaw_rad: float = 0.0

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        _require_vector('hover.position_m', self.position_m, 3)
        require_finite('hover.yaw_rad', self.yaw_rad)


@dataclasses.dataclass(frozen=True)
class SetpointParams(ConfigBase):
    """Minimum-jerk move from start to goal (world ENU m, yaw rad) over ``duration_s`` (s)."""

    start_position_m: tuple[float, ...] = (0.0, 0.0, 1.5)
    start_yaw_rad: float = 0.0
    goal_position_m: tuple[float, ...] = (1.0, 0.0, 1.5)
    goal_yaw_rad: float = 0.0
    duration_s: float = 3.0

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        _require_vector('setpoint.start_position_m', self.start_position_m, 3)
        _require_vector('setpoint.goal_position_m', self.goal_position_m, 3)
        require_finite('setpoint yaw', self.start_yaw_rad, self.goal_yaw_rad)
        require_finite('setpoint.duration_s', self.duration_s)
        require(self.duration_s > 0.0,
                f'setpoint.duration_s must be positive, got {self.duration_s}')


@dataclasses.dataclass(frozen=True)
class CircleParams(ConfigBase):
    """Horizontal circle: radius (m), height (m), centre (x, y) m, direction, yaw mode.

    ``yaw_mode``: ``'constant'`` (hold ``yaw_rad``) or ``'tangent'`` (face the
    direction of travel). The speed is the config's ``v_max_m_s``.
    """

    radius_m: float = 2.0
    height_m: float = 1.5
    center_m: tuple[float, ...] = (0.0, 0.0)
    clockwise: bool = False
    yaw_mode: str = 'constant'
    yaw_rad: float = 0.0

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        require_finite('circle.radius_m', self.radius_m)
        require(self.radius_m > 0.0, f'circle.radius_m must be positive, got {self.radius_m}')
        require_finite('circle.height_m', self.height_m)
        _require_vector('circle.center_m', self.center_m, 2)
        require(self.yaw_mode in ('constant', 'tangent'),
                f"circle.yaw_mode must be 'constant' or 'tangent', got {self.yaw_mode!r}")
        require_finite('circle.yaw_rad', self.yaw_rad)


@dataclasses.dataclass(frozen=True)
class LissajousParams(ConfigBase):
    """Lissajous ``c_i + A_i sin(f_i θ + φ_i)``: amplitudes (m), frequencies, phases (rad).

    ``center_m`` (3,) world ENU (m); ``yaw_rad`` is held. The peak speed is the
    config's ``v_max_m_s``.
    """

    amplitudes_m: tuple[float, ...] = (3.0, 1.5, 0.5)
    frequencies: tuple[float, ...] = (1.0, 2.0, 1.0)
    phases_rad: tuple[float, ...] = (0.0, 0.0, 0.0)
    center_m: tuple[float, ...] = (0.0, 0.0, 1.5)
    yaw_rad: float = 0.0

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        _require_vector('lissajous.amplitudes_m', self.amplitudes_m, 3)
        require(any(a != 0.0 for a in self.amplitudes_m),
                f'lissajous.amplitudes_m must not all be 0, got {list(self.amplitudes_m)}')
        _require_vector('lissajous.frequencies', self.frequencies, 3)
        require(all(f > 0.0 for f in self.frequencies),
                f'lissajous.frequencies must be positive, got {list(self.frequencies)}')
        _require_vector('lissajous.phases_rad', self.phases_rad, 3)
        _require_vector('lissajous.center_m', self.center_m, 3)
        require_finite('lissajous.yaw_rad', self.yaw_rad)


@dataclasses.dataclass(frozen=True)
class ReferenceConfig(ConfigBase):
    """Reference node settings: the trajectory and the published window.

    - ``trajectory``: one of ``hover``, ``setpoint``, ``circle``,
      ``lissajous``, ``aggressive`` (the paper's 13.66 m/s Lissajous, see
      :func:`~dq_nmpc_ros.trajectories.sources.paper_trajectory`); its
      parameters are in the nested ``hover``, ``setpoint``, ``circle``,
      ``lissajous`` blocks (``aggressive`` has none of its own).
    - ``v_max_m_s`` (m/s): circle speed / Lissajous peak speed; 0 means the
      paper's value (4.68 m/s for circle and lissajous, 13.66 for aggressive).
    - ``ramp_s`` (s): phase-rate start ramp of circle, lissajous and aggressive
      (0 = start at full speed).
    - ``start_delay_s`` (s): hold the trajectory's start this long first.
    - ``window_points`` and ``window_dt_s`` (s): the published window samples
      the reference at ``t, t + dt, ..., t + (n-1) dt``; it must reach beyond
      the controller's horizon (default 31 x 0.06 s spans 1.8 s, over the
      1.5 s horizon of N = 20 steps of 0.075 s); see :meth:`check_covers`.
    - ``publish_rate_hz`` (Hz): window publish rate, >= 20 (default 25: each window
      costs milliseconds of CPU to build and to read).
    """

    trajectory: str = 'hover'
    v_max_m_s: float = 0.0
    ramp_s: float = 2.0
    start_delay_s: float = 0.0
    window_points: int = 31
    window_dt_s: float = 0.06
    publish_rate_hz: float = 25.0
    hover: HoverParams = dataclasses.field(default_factory=HoverParams)
    setpoint: SetpointParams = dataclasses.field(default_factory=SetpointParams)
    circle: CircleParams = dataclasses.field(default_factory=CircleParams)
    lissajous: LissajousParams = dataclasses.field(default_factory=LissajousParams)

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        require(self.trajectory in TRAJECTORY_TYPES,
                f'trajectory must be one of {list(TRAJECTORY_TYPES)}, got {self.trajectory!r}')
        for name in ('v_max_m_s', 'ramp_s', 'start_delay_s'):
            value = getattr(self, name)
            require_finite(name, value)
            require(value >= 0.0, f'{name} must be >= 0, got {value}')
        check_window(self.window_points, self.window_dt_s, self.publish_rate_hz)

    @property
    def window_span_s(self):
        """Time (s) from the first to the last window point."""
        return (self.window_points - 1) * self.window_dt_s

    def window_times(self, t):
        """Window sample times (window_points,) s starting at ``t`` (s)."""
        return window_times(t, self.window_points, self.window_dt_s)

    def check_covers(self, horizon_steps, horizon_s):
        """Raise ValueError unless the window reaches a controller horizon.

        The controller has ``horizon_steps`` (N) intervals over ``horizon_s``
        (s), so needs N + 1 nodes over ``horizon_s``: window_points >= N + 1
        and window_span_s >= horizon_s.
        """
        require(self.window_points >= int(horizon_steps) + 1,
                f'window_points = {self.window_points} < controller horizon steps + 1 = '
                f'{int(horizon_steps) + 1}')
        require(self.window_span_s >= float(horizon_s) - 1e-9,
                f'window span {self.window_span_s:.4g} s (window_points = '
                f'{self.window_points}, window_dt_s = {self.window_dt_s}) is shorter than the '
                f'controller horizon {horizon_s} s')

    @property
    def speed_m_s(self):
        """The effective speed (m/s): ``v_max_m_s``, or the paper's value when it is 0."""
        if self.v_max_m_s > 0.0:
            return self.v_max_m_s
        if self.trajectory == 'aggressive':
            return PAPER_AGGRESSIVE_V_MAX_M_S
        return PAPER_ROBUSTNESS_V_MAX_M_S


def make_trajectory(config, end_s=math.inf):
    """The :class:`TrajectorySource` that ``config`` (a ReferenceConfig) describes.

    Wrapped in :class:`~dq_nmpc_ros.trajectories.composed.Delayed` when
    ``start_delay_s > 0``. ``end_s`` (s, before any delay): circle, lissajous and
    aggressive slow down over their last ``ramp_s`` seconds and rest from ``end_s`` on
    (default math.inf: endless); hover and setpoint ignore it.
    """
    if not isinstance(config, ReferenceConfig):
        raise ValueError(f'make_trajectory needs a ReferenceConfig, got {config!r}')
    kind = config.trajectory
    if kind == 'hover':
        source = Hover(config.hover.position_m, config.hover.yaw_rad)
    elif kind == 'setpoint':
        sp = config.setpoint
        source = Setpoint(sp.start_position_m, sp.start_yaw_rad, sp.goal_position_m,
                          sp.goal_yaw_rad, sp.duration_s)
    elif kind == 'circle':
        c = config.circle
        source = Circle(c.radius_m, config.speed_m_s, c.height_m, c.center_m, c.clockwise,
                        c.yaw_mode, c.yaw_rad, config.ramp_s, end_s)
    elif kind == 'lissajous':
        li = config.lissajous
        source = Lissajous(li.amplitudes_m, li.frequencies, li.phases_rad, li.center_m,
                           config.speed_m_s, li.yaw_rad, config.ramp_s, end_s)
    else:
        source = paper_trajectory('aggressive', v_max=config.speed_m_s, ramp_s=config.ramp_s,
                                  end_s=end_s)
    if config.start_delay_s > 0.0 and not math.isinf(config.start_delay_s):
        source = Delayed(source, config.start_delay_s)
    return source
