"""px4_sim's parameters (PX4's names and defaults where PX4 has them) and command line.

:class:`Px4SimConfig` is the one config type of px4_sim: plain YAML (``--params FILE``, e.g.
``config/px4_sim.yaml``) or Python keywords; the command-line options below override it.
"""

import argparse
import dataclasses

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite
from dq_nmpc_ros.mavlink.timesync import TimesyncConfig
from dq_nmpc_ros.mission.land_detector import LandDetectorConfig
from dq_nmpc_ros.simulation.px4_thrust import Px4ThrustConfig
from dq_nmpc_ros.simulation.px4_vision import Ekf2VisionConfig

#: Answers px4_sim can be scripted to give (MAV_RESULT names, and DROP = no answer at all).
SCRIPTED_ANSWERS = ('ACCEPTED', 'TEMPORARILY_REJECTED', 'DENIED', 'UNSUPPORTED', 'FAILED',
                    'IN_PROGRESS', 'DROP')


def parse_command_script(text):
    """``'400=IN_PROGRESS,DROP;176=TEMPORARILY_REJECTED'`` -> ``{400: [...], 176: [...]}``.

    For tests: the first COMMAND_LONGs of each command id get these answers in order (DROP:
    none; IN_PROGRESS: an IN_PROGRESS ACK now and the real outcome 0.3 s later;
    TEMPORARILY_REJECTED etc.: that ACK, the command not executed), later ones the real
    outcome. Raises ValueError naming a malformed entry.
    """
    script = {}
    for entry in filter(None, (part.strip() for part in str(text).split(';'))):
        command, sep, answers = entry.partition('=')
        if not sep or not command.strip().isdigit():
            raise ValueError(f'command_script entry must be COMMAND=ANSWER[,ANSWER...], '
                             f'got {entry!r}')
        names = [name.strip().upper() for name in answers.split(',') if name.strip()]
        bad = [name for name in names if name not in SCRIPTED_ANSWERS]
        if bad or not names:
            raise ValueError(f'command_script answers must be among {SCRIPTED_ANSWERS}, '
                             f'got {answers!r}')
        script[int(command)] = names
    return script


@dataclasses.dataclass(frozen=True)
class Px4SimConfig(ConfigBase):
    """px4_sim's behaviour; times in s, rates in Hz."""

    #: COM_OF_LOSS_T: an offboard setpoint this recent makes OFFBOARD available; silence this
    #: long in OFFBOARD triggers the offboard-loss failsafe (PX4 default 1 s).
    com_of_loss_t: float = 1.0
    #: ODOMETRY / ATTITUDE_QUATERNION / LOCAL_POSITION_NED rate, 50-100 Hz.
    telemetry_rate_hz: float = 50.0
    #: NAMED_VALUE_INT / _FLOAT status (EV and TIMESYNC counters) rate.
    status_rate_hz: float = 1.0
    #: The motors and PX4's thrust curve.
    thrust: Px4ThrustConfig = dataclasses.field(default_factory=Px4ThrustConfig)
    #: EKF2's external-vision parameters.
    ev: Ekf2VisionConfig = dataclasses.field(default_factory=Ekf2VisionConfig)
    #: PX4's own TIMESYNC requests to the companion (its estimate converts EV stamps).
    timesync: TimesyncConfig = dataclasses.field(default_factory=TimesyncConfig)
    #: Scripted COMMAND_ACK answers for tests (:func:`parse_command_script`); '' = none.
    command_script: str = ''
    #: COM_DISARM_LAND: disarm once landed this long (after a takeoff; <= 0: never).
    com_disarm_land: float = 2.0
    #: COM_DISARM_PRFLT: disarm this long after arming unless a takeoff was detected (<= 0: never).
    com_disarm_prflt: float = 10.0
    #: COM_SPOOLUP_TIME: no takeoff in a climb-rate mode this soon after arming.
    com_spoolup_time: float = 1.0
    #: MIS_TAKEOFF_ALT (m): MAV_CMD_NAV_TAKEOFF's climb when param7 gives no altitude.
    mis_takeoff_alt: float = 2.5
    #: NAV_MC_ALT_RAD (m): the takeoff is complete this close below its altitude.
    nav_mc_alt_rad: float = 0.8
    #: MPC_TKO_SPEED, MPC_LAND_SPEED (m/s): the takeoff climb and the landing descent.
    mpc_tko_speed: float = 1.5
    mpc_land_speed: float = 0.7
    #: MPC_Z_P (1/s): vertical position gain (the takeoff climb slows near its altitude).
    mpc_z_p: float = 1.0
    #: MPC_THR_MIN, MPC_THR_HOVER, MPC_MANTHR_MIN: normalized thrusts of the land detector.
    mpc_thr_min: float = 0.12
    mpc_thr_hover: float = 0.5
    mpc_manthr_min: float = 0.08
    #: The multicopter land detector's LNDMC_* parameters.
    land_detector: LandDetectorConfig = dataclasses.field(default_factory=LandDetectorConfig)
    #: EXTENDED_SYS_STATE rate (PX4's onboard-link stream rate: 5 Hz).
    extended_sys_state_rate_hz: float = 5.0

    def validate(self):
        """Raise ValueError naming a bad value."""
        require_finite('com_of_loss_t', self.com_of_loss_t, self.telemetry_rate_hz,
                       self.status_rate_hz)
        for name in ('com_disarm_land', 'com_disarm_prflt', 'com_spoolup_time',
                     'mis_takeoff_alt', 'nav_mc_alt_rad', 'mpc_tko_speed', 'mpc_land_speed',
                     'mpc_z_p', 'mpc_thr_min', 'mpc_thr_hover', 'mpc_manthr_min',
                     'extended_sys_state_rate_hz'):
            require_finite(name, getattr(self, name))
        for name in ('mis_takeoff_alt', 'nav_mc_alt_rad', 'mpc_tko_speed', 'mpc_land_speed',
                     'mpc_z_p', 'extended_sys_state_rate_hz'):
            value = getattr(self, name)
            require(value > 0.0, f'{name} must be positive, got {value}')
        require(self.com_spoolup_time >= 0.0,
                f'com_spoolup_time must be >= 0, got {self.com_spoolup_time}')
        require(0.0 <= self.mpc_thr_min < self.mpc_thr_hover < 1.0,
                f'need 0 <= mpc_thr_min < mpc_thr_hover < 1, got {self.mpc_thr_min}, '
                f'{self.mpc_thr_hover}')
        require(0.0 <= self.mpc_manthr_min < 1.0,
                f'mpc_manthr_min must be in [0, 1), got {self.mpc_manthr_min}')
        require(0.0 < self.com_of_loss_t <= 60.0,
                f'com_of_loss_t must be in (0, 60] s, got {self.com_of_loss_t}')
        require(50.0 <= self.telemetry_rate_hz <= 100.0,
                f'telemetry_rate_hz must be in [50, 100] Hz, got {self.telemetry_rate_hz}')
        require(0.1 <= self.status_rate_hz <= 10.0,
                f'status_rate_hz must be in [0.1, 10] Hz, got {self.status_rate_hz}')
        parse_command_script(self.command_script)


def build_parser():
    """Command-line options of ``python -m dq_nmpc_ros.tools.px4_sim``."""
    parser = argparse.ArgumentParser(prog='python -m dq_nmpc_ros.tools.px4_sim',
                                     description='PX4-like MAVLink autopilot around the plant.')
    parser.add_argument('--url', default='udpout:127.0.0.1:14540',
                        help='MAVLink URL (udpout:H:P, udpin:H:P, tcp:H:P, serial:DEV:BAUD)')
    parser.add_argument('--vehicle', default='px4_1500g',
                        help='vehicle YAML file or shipped vehicle name')
    parser.add_argument('--params', default='',
                        help='px4_sim parameter file (Px4SimConfig YAML, e.g. '
                             'config/px4_sim.yaml); default: the built-in PX4 defaults')
    parser.add_argument('--sim-params', default='',
                        help='sim parameter file with a "sim: ros__parameters" block (plant)')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='stop after this many seconds (0 = run until SIGINT/SIGTERM)')
    parser.add_argument('--telemetry-rate', type=float, default=None,
                        help='ODOMETRY/ATTITUDE_QUATERNION rate, 50-100 Hz (overrides --params)')
    parser.add_argument('--offboard-loss-timeout', type=float, default=None,
                        help='COM_OF_LOSS_T (s), overrides --params')
    parser.add_argument('--command-script', default=None,
                        help='tests: scripted COMMAND_ACK answers, e.g. '
                             '"400=IN_PROGRESS;176=TEMPORARILY_REJECTED,DROP"')
    parser.add_argument('--timesync-samples', type=int, default=None,
                        help='TIMESYNC samples to converge (PX4: 500), overrides --params')
    parser.add_argument('--timesync-rate', type=float, default=None,
                        help='TIMESYNC request rate (Hz), overrides --params')
    parser.add_argument('--ev-delay-ms', type=float, default=None,
                        help='EKF2_EV_DELAY (ms), overrides --params')
    parser.add_argument('--rc-override-after', type=float, default=None, metavar='S',
                        help='simulate an RC override: S s after OFFBOARD is first granted, '
                             'switch to POSCTL (once)')
    parser.add_argument('--loop-rate', type=float, default=250.0,
                        help='simulation/IO loop rate (Hz)')
    parser.add_argument('--initial-position', type=float, nargs=3, default=(0.0, 0.0, 0.0),
                        metavar=('X', 'Y', 'Z'), help='start position, m world ENU')
    parser.add_argument('--system-id', type=int, default=1)
    parser.add_argument('--seed', type=int, default=0)
    return parser


def config_from_args(args):
    """The :class:`Px4SimConfig` of parsed ``args``: ``--params`` then the overriding options.

    Raises ValueError for a bad file or value, naming it.
    """
    config = Px4SimConfig.from_yaml(args.params) if args.params else Px4SimConfig()
    overrides = {'telemetry_rate_hz': args.telemetry_rate,
                 'com_of_loss_t': args.offboard_loss_timeout,
                 'command_script': args.command_script,
                 'timesync.convergence_samples': args.timesync_samples,
                 'timesync.rate_hz': args.timesync_rate,
                 'ev.ev_delay_ms': args.ev_delay_ms}
    flat = config.to_flat()
    flat.update({name: value for name, value in overrides.items() if value is not None})
    config = Px4SimConfig.from_flat(flat)
    if args.loop_rate < config.telemetry_rate_hz:
        raise ValueError(f'--loop-rate ({args.loop_rate}) must be >= the telemetry rate '
                         f'({config.telemetry_rate_hz})')
    if args.rc_override_after is not None and not args.rc_override_after >= 0.0:
        raise ValueError(f'--rc-override-after must be >= 0, got {args.rc_override_after}')
    if args.duration < 0.0:
        raise ValueError(f'--duration must be >= 0, got {args.duration}')
    return config
