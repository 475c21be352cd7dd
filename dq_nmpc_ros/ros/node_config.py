"""Node-level settings of the controller and sim nodes (ROS parameters, YAML, Python).

Each node declares every leaf of its config's ``to_flat()`` as a ROS parameter (see
:mod:`dq_nmpc_ros.ros.params`); nested blocks become dotted names (``nmpc.dq.pose``). The
reference node uses :class:`~dq_nmpc_ros.trajectories.ReferenceConfig` directly.

``READ_ONLY`` lists the parameters that cannot change while a node runs (they need a rebuild
of compiled code, a new timer, or new subscriptions); ``RANGES`` the simple numeric ranges
declared in the parameter descriptors (the configs' ``validate()`` checks everything else).
"""

import dataclasses

from dq_nmpc_ros.algebra.validation import QUATERNION_NORM_TOLERANCE
from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite, require_ranges
from dq_nmpc_ros.controllers.config import REBUILD_FIELDS, ControllerConfig
from dq_nmpc_ros.simulation.config import PlantConfig
from dq_nmpc_ros.trajectories.config import ReferenceConfig

TRIGGERS = ('odometry', 'timer')


def _require_frame(name, value):
    require(bool(value) and value.strip() == value and ' ' not in value,
            f'{name} must be a non-empty frame id without spaces, got {value!r}')


@dataclasses.dataclass(frozen=True)
class ControllerNodeConfig(ConfigBase):
    """Controller node settings (``controller: ros__parameters`` of config/controller.yaml).

    - ``vehicle``: a shipped vehicle name (config/vehicles/<name>.yaml) or a file path.
    - ``world_frame``, ``body_frame``: frame ids (REP 105 ``world`` ENU, ``base_link`` FLU).
    - ``trigger``: ``'odometry'`` (solve on each new odometry, default) or ``'timer'``
      (solve at ``timer_rate_hz`` with the latest odometry).
    - ``rate_cap_hz``: odometry mode never solves faster than this on average over 50 ms (a
      token bucket, so 240 Hz odometry with a 200 Hz cap gives 200 Hz).
    - ``odom_timeout_s``: no valid odometry for this long -> stop publishing setpoints.
    - ``odom_queue_depth``: odometry messages queued while a solve runs (1: only the newest
      is solved, right for flight; more: every message of a burst is solved in order, for
      deterministic bag playback).
    - ``warm_start_reset_gap_s``: when odometry resumes after a gap longer than this, the
      NMPC's warm start is reset (a cold start with SQP iterations); after shorter gaps the
      shifted warm start is kept (a cold start costs several solves, bad on a busy CPU).
    - ``max_odom_age_s``: refuse odometry stamped further than this from the node clock
      (past or future); 0 disables the check (e.g. for bags played with old stamps).
    - ``quaternion_tolerance``: |q| may differ from 1 by this much (then normalized).
    - ``use_mocap_pose``: take ``mocap/pose`` (PoseStamped) instead of ``odom``; velocities
      from a first-order low-pass (``mocap_filter_cutoff_hz``) of finite differences.
    - ``publish_wrench``, ``publish_predicted_path`` (at most ``predicted_path_rate_hz``).
    - ``diagnostics_rate_hz``: diagnostics publish rate (Hz).
    - ``publish_visualization``, ``visualization_rate_hz``: ``reference/path`` and
      ``visualization/markers`` for RViz from a timer at this rate (Hz), only while someone
      subscribes (:mod:`dq_nmpc_ros.ros.visualization`).
    - ``goal_speed_m_s``, ``goal_min_duration_s``: a ``reference/pose`` goal is reached by a
      minimum-jerk move of ``max(goal_min_duration_s, distance / goal_speed_m_s)`` seconds.
    - ``wait_for_flight_manager``: True: the flight manager's ``flight/state`` decides when
      the NMPC flies (the idle stream before takeoff and on the floor; goals on
      ``reference/pose`` refused); False: track references from the first odometry
      (docs/flight.md, "The controller's side").
    - ``flight_manager_timeout_s``: in a flying phase, no ``flight/state`` for this long (s)
      -> the manager counts as lost: hold where the vehicle is.
    - ``airborne_height_m``: after the idle stream, the disturbance estimate stays frozen
      until the vehicle is this far (m) above the height where it rested.
    - ``arena_file``: an arena YAML file or shipped name (:func:`~dq_nmpc_ros.mission.arena.
      load_arena`); reference windows and goals outside it are refused, and the OCP keeps
      the predicted positions inside the walls and ceiling less the margin (soft; needs the
      direct HPIPM binding, else the node refuses to start). ``''``: no arena.
    - ``nmpc``: the :class:`ControllerConfig`.
    """

    vehicle: str = 'paper_quad'
    world_frame: str = 'world'
    body_frame: str = 'base_link'
    trigger: str = 'odometry'
    timer_rate_hz: float = 100.0
    rate_cap_hz: float = 200.0
    odom_timeout_s: float = 0.1
    odom_queue_depth: int = 1
    warm_start_reset_gap_s: float = 0.5
    max_odom_age_s: float = 0.5
    quaternion_tolerance: float = QUATERNION_NORM_TOLERANCE
    use_mocap_pose: bool = False
    mocap_filter_cutoff_hz: float = 20.0
    publish_wrench: bool = True
    publish_predicted_path: bool = True
    predicted_path_rate_hz: float = 20.0
    diagnostics_rate_hz: float = 2.0
    publish_visualization: bool = True
    visualization_rate_hz: float = 10.0
    goal_speed_m_s: float = 0.5
    goal_min_duration_s: float = 2.0
    wait_for_flight_manager: bool = True
    flight_manager_timeout_s: float = 1.0
    airborne_height_m: float = 0.05
    arena_file: str = ''
    nmpc: ControllerConfig = dataclasses.field(default_factory=ControllerConfig)

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        require(bool(self.vehicle), 'vehicle must name a vehicle file, got an empty string')
        _require_frame('world_frame', self.world_frame)
        _require_frame('body_frame', self.body_frame)
        require(1 <= self.odom_queue_depth <= 1000,
                f'odom_queue_depth must be in [1, 1000], got {self.odom_queue_depth}')
        require(self.trigger in TRIGGERS,
                f'trigger must be one of {list(TRIGGERS)}, got {self.trigger!r}')
        require_ranges(self, (('timer_rate_hz', 1.0, 1000.0), ('rate_cap_hz', 1.0, 1000.0),
                              ('odom_timeout_s', 1e-3, 10.0), ('max_odom_age_s', 0.0, 1e6),
                              ('warm_start_reset_gap_s', 0.0, 1e6),
                              ('quaternion_tolerance', 0.0, 0.5),
                              ('mocap_filter_cutoff_hz', 0.1, 1000.0),
                              ('predicted_path_rate_hz', 0.1, 1000.0),
                              ('diagnostics_rate_hz', 0.1, 100.0),
                              ('visualization_rate_hz', 0.1, 100.0),
                              ('goal_speed_m_s', 0.01, 20.0),
                              ('goal_min_duration_s', 0.1, 60.0),
                              ('flight_manager_timeout_s', 0.1, 60.0),
                              ('airborne_height_m', 0.0, 10.0)))


@dataclasses.dataclass(frozen=True)
class SimNodeConfig(ConfigBase):
    """Sim node settings (``sim: ros__parameters`` of config/sim.yaml).

    - ``vehicle``: shipped vehicle name or file path (the plant's rigid body).
    - ``odom_rate_hz``: rate of ``odom`` and ``sim/ground_truth`` (the mocap rate).
    - ``world_frame``, ``body_frame``: frame ids of the published odometry.
    - ``initial_position`` (3,) m world ENU and ``initial_yaw_rad``: the start, level, at rest.
    - ``hold_hover_thrust``: with ``start_armed``, until the first command arrives, command
      hover thrust (m g) and zero body rates (zero torque in wrench mode), so the vehicle
      waits in the air for the controller instead of falling.
    - ``start_armed``: armed from the start (true: the sim starts flying at
      ``initial_position``); false: disarmed, motors stopped, until ``~/arm``.
    - ``command_timeout_s``: armed in the air, no valid command for this long after one came
      -> the failsafe descent (:class:`~dq_nmpc_ros.simulation.sim_vehicle.SimVehicle`).
    - ``failsafe_descent_m_s``: the failsafe's level descent speed.
    - ``auto_disarm_s``: after a landing, disarm once on the floor this long (0: never).
    - ``max_catch_up_s``: after a stall (a paused process, a busy CPU), the plant advances at
      most this much simulated time in one tick; the rest is dropped, so simulated time lags
      the wall clock rather than jumping.
    - ``plant``: the :class:`PlantConfig` (input mode, rate loop, noise, latency, loads).
    """

    vehicle: str = 'paper_quad'
    odom_rate_hz: float = 240.0
    world_frame: str = 'world'
    body_frame: str = 'base_link'
    initial_position: tuple[float, ...] = (0.0, 0.0, 1.0)
    initial_yaw_rad: float = 0.0
    hold_hover_thrust: bool = True
    start_armed: bool = True
    command_timeout_s: float = 0.5
    failsafe_descent_m_s: float = 0.5
    auto_disarm_s: float = 2.0
    max_catch_up_s: float = 0.05
    plant: PlantConfig = dataclasses.field(default_factory=PlantConfig)

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        require(bool(self.vehicle), 'vehicle must name a vehicle file, got an empty string')
        _require_frame('world_frame', self.world_frame)
        _require_frame('body_frame', self.body_frame)
        require_finite('odom_rate_hz', self.odom_rate_hz)
        require(1.0 <= self.odom_rate_hz <= 1000.0,
                f'odom_rate_hz must be in [1, 1000], got {self.odom_rate_hz}')
        require(self.odom_rate_hz <= self.plant.rate_hz,
                f'odom_rate_hz = {self.odom_rate_hz} must not exceed plant.rate_hz = '
                f'{self.plant.rate_hz}')
        require(len(self.initial_position) == 3,
                f'initial_position needs 3 numbers, got {list(self.initial_position)}')
        require_finite('initial_position', *self.initial_position)
        require_finite('initial_yaw_rad', self.initial_yaw_rad)
        require_finite('max_catch_up_s', self.max_catch_up_s)
        require(0.0 < self.max_catch_up_s <= 1.0,
                f'max_catch_up_s must be in (0, 1], got {self.max_catch_up_s}')
        require_ranges(self, (('command_timeout_s', 0.01, 60.0),
                              ('failsafe_descent_m_s', 0.05, 5.0),
                              ('auto_disarm_s', 0.0, 600.0)))


#: Parameters fixed for a node's lifetime (need a rebuild, a new timer or new subscriptions).
CONTROLLER_READ_ONLY = (
    'vehicle', 'world_frame', 'body_frame', 'trigger', 'timer_rate_hz', 'use_mocap_pose',
    'diagnostics_rate_hz', 'odom_queue_depth', 'publish_visualization', 'visualization_rate_hz',
    'wait_for_flight_manager', 'arena_file',
    *(f'nmpc.{name}' for name in REBUILD_FIELDS),
)
SIM_READ_ONLY = ('vehicle', 'odom_rate_hz', 'world_frame', 'body_frame', 'initial_position',
                 'initial_yaw_rad', 'start_armed', 'plant.rate_hz', 'plant.input_mode')
REFERENCE_READ_ONLY = ('publish_rate_hz',)

#: Descriptor ranges (inclusive) of simple numeric parameters.
CONTROLLER_RANGES = {
    'timer_rate_hz': (1.0, 1000.0), 'rate_cap_hz': (1.0, 1000.0),
    'odom_timeout_s': (1e-3, 10.0), 'max_odom_age_s': (0.0, 1e6),
    'warm_start_reset_gap_s': (0.0, 1e6),
    'quaternion_tolerance': (0.0, 0.5), 'mocap_filter_cutoff_hz': (0.1, 1000.0),
    'predicted_path_rate_hz': (0.1, 1000.0), 'diagnostics_rate_hz': (0.1, 100.0),
    'visualization_rate_hz': (0.1, 100.0),
    'goal_speed_m_s': (0.01, 20.0), 'goal_min_duration_s': (0.1, 60.0),
    'flight_manager_timeout_s': (0.1, 60.0), 'airborne_height_m': (0.0, 10.0),
    'nmpc.horizon_steps': (2, 200), 'nmpc.horizon_s': (1e-3, 10.0),
    'nmpc.integrator_substeps': (1, 20), 'nmpc.qp_max_iter': (1, 1000),
    'nmpc.sqp_max_iter': (1, 10000), 'nmpc.recovery_sqp_iterations': (1, 1000),
    'nmpc.max_consecutive_failures': (1, 1000000),
}
SIM_RANGES = {
    'odom_rate_hz': (1.0, 1000.0), 'max_catch_up_s': (1e-3, 1.0),
    'command_timeout_s': (0.01, 60.0), 'failsafe_descent_m_s': (0.05, 5.0),
    'auto_disarm_s': (0.0, 600.0),
    'plant.rate_hz': (50.0, 20000.0), 'plant.latency_s': (0.0, 1.0),
}
REFERENCE_RANGES = {'publish_rate_hz': (20.0, 1000.0), 'window_points': (2, 100000)}

#: One-line parameter descriptions (others get a generic line naming their config type).
DESCRIPTIONS = {
    'vehicle': 'vehicle: shipped name (config/vehicles/<name>.yaml) or YAML file path',
    'world_frame': 'world frame id (ENU)',
    'body_frame': 'body frame id (FLU); also the trajectory joint name',
    'trigger': "'odometry': solve on each odometry message; 'timer': at timer_rate_hz",
    'timer_rate_hz': 'control rate in timer mode (Hz)',
    'rate_cap_hz': 'odometry mode: maximum average solve rate (Hz)',
    'odom_timeout_s': 'stop publishing setpoints after this long without valid odometry (s)',
    'max_odom_age_s': 'refuse odometry stamped further than this from the node clock (s); 0=off',
    'quaternion_tolerance': 'refuse quaternions with | |q| - 1 | above this; normalize below',
    'use_mocap_pose': 'use mocap/pose (PoseStamped) instead of odom',
    'publish_wrench': 'also publish cmd/wrench (thrust N, torque N m)',
    'publish_predicted_path': 'publish predicted_path (nav_msgs/Path) for RViz',
    'publish_visualization': 'publish reference/path and visualization/markers for RViz',
    'visualization_rate_hz': 'rate of reference/path and visualization/markers (Hz)',
    'wait_for_flight_manager': 'true: fly only in the phases flight/state names (idle stream '
                               'before); false: track from the first odometry',
    'flight_manager_timeout_s': 'flying without flight/state this long: hold in place (s)',
    'airborne_height_m': 'disturbance estimate frozen until this far above the rest height (m)',
    'arena_file': "arena YAML file or shipped name; windows and goals outside refused; '': none",
    'odom_rate_hz': 'odom and sim/ground_truth publish rate (Hz)',
    'initial_position': 'initial position (m, world ENU)',
    'hold_hover_thrust': 'hold hover thrust until the first command arrives',
    'start_armed': 'armed from the start (false: disarmed, motors stopped, until ~/arm)',
    'command_timeout_s': 'failsafe descent after this long without a command in the air (s)',
    'failsafe_descent_m_s': 'the failsafe descent speed (m/s)',
    'auto_disarm_s': 'disarm this long after landing (s); 0 = never',
}


def describe(name, config_type):
    """Description text of parameter ``name`` of a node whose config is ``config_type``."""
    if name in DESCRIPTIONS:
        return DESCRIPTIONS[name]
    owner = 'ControllerConfig' if name.startswith('nmpc.') else \
        'PlantConfig' if name.startswith('plant.') else config_type.__name__
    return f'{name}: see {owner} (SI units; dq_nmpc_ros docs)'


__all__ = ['ControllerNodeConfig', 'SimNodeConfig', 'ReferenceConfig', 'describe']
