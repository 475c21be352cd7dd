"""PX4's multicopter land detector: ground contact, maybe landed, landed (pure Python).

The three stages of PX4's ``MulticopterLandDetector`` (src/modules/land_detector/
MulticopterLandDetector.cpp, LandDetector.cpp), each entered once its condition has held
for ``trigger_time_s / 3`` and left at once when it fails (PX4's ``systemlib::Hysteresis``):

1. ground contact: low thrust (below ``min + low_thrust_fraction (hover - min)``), no
   vertical movement (``|v_z| <= z_vel_max_m_s``, 2.5x wider once maybe landed), no
   horizontal movement (``|v_xy| <= xy_vel_max_m_s``); with climb-rate control (a position
   or altitude mode), a commanded descent too, until maybe landed;
2. maybe landed: ground contact held, minimal thrust (``min + min_thrust_fraction
   (hover - min)`` with climb-rate control, else ``manual_min_thrust + 0.01``), not rotating
   (roll/pitch rate norm <= ``rot_max_rad_s``, 2.5x wider once maybe landed);
3. landed: maybe landed held.

Disarmed, every stage holds (PX4: "when not armed, consider to be landed"). Thrusts are in
any one unit (N for the flight manager, PX4's normalized thrust for px4_sim). The free-fall,
ground-effect and distance-sensor checks of PX4 are not modelled (no accelerometer or range
finder here). Used by the flight manager and px4_sim; see docs/flight.md and docs/px4.md.
"""

import dataclasses
import math

import numpy as np

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite

#: PX4 widens the vertical-speed and rotation thresholds by this factor once maybe landed.
WIDENING_WHEN_MAYBE_LANDED = 2.5


@dataclasses.dataclass(frozen=True)
class LandDetectorConfig(ConfigBase):
    """PX4's land-detector parameters (names and defaults of PX4 main).

    - ``trigger_time_s`` (LNDMC_TRIG_TIME, 1.0 s): the three stages take a third each;
    - ``z_vel_max_m_s`` (LNDMC_Z_VEL_MAX, 0.25 m/s), ``xy_vel_max_m_s`` (LNDMC_XY_VEL_MAX,
      1.5 m/s): the largest vertical and horizontal speeds of a landed vehicle;
    - ``rot_max_rad_s`` (LNDMC_ROT_MAX, 20 deg/s): the largest roll/pitch rate;
    - ``low_thrust_fraction`` (0.3) and ``min_thrust_fraction`` (0.1): the ground-contact
      and maybe-landed thrust thresholds, as fractions of the range from the minimum to the
      hover thrust (PX4's constants, without a hover-thrust estimate).
    """

    trigger_time_s: float = 1.0
    z_vel_max_m_s: float = 0.25
    xy_vel_max_m_s: float = 1.5
    rot_max_rad_s: float = math.radians(20.0)
    low_thrust_fraction: float = 0.3
    min_thrust_fraction: float = 0.1

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        for name in ('trigger_time_s', 'z_vel_max_m_s', 'xy_vel_max_m_s', 'rot_max_rad_s'):
            value = getattr(self, name)
            require_finite(name, value)
            require(value > 0.0, f'{name} must be positive, got {value}')
        for name in ('low_thrust_fraction', 'min_thrust_fraction'):
            value = getattr(self, name)
            require_finite(name, value)
            require(0.0 <= value <= 1.0, f'{name} must be in [0, 1], got {value}')


@dataclasses.dataclass(frozen=True)
class LandState:
    """The detector's output: the three stages (bools)."""

    ground_contact: bool = True
    maybe_landed: bool = True
    landed: bool = True


class _Hysteresis:
    """A boolean that turns true only after its input held true for ``delay_s``; false at once."""

    def __init__(self, delay_s, state=True):
        self.delay_s = delay_s
        self.state = state
        self._since = None

    def reset(self, state):
        self.state, self._since = state, None

    def update(self, value, time_s):
        if not value:
            self.state, self._since = False, None
        elif not self.state:
            if self._since is None:
                self._since = time_s
            if time_s - self._since >= self.delay_s:
                self.state, self._since = True, None
        return self.state


class LandDetector:
    """PX4's multicopter land detector (see the module docstring).

    ``min_thrust`` and ``hover_thrust``: the vehicle's minimum and hover thrust, in the unit
    of the thrust given to :meth:`update`; ``manual_min_thrust``: PX4's MPC_MANTHR_MIN, the
    maybe-landed threshold without climb-rate control (default: ``min_thrust``). Starts
    landed (a vehicle starts on the floor, disarmed). Raises ValueError for thresholds that
    are not finite or a hover thrust not above the minimum.
    """

    def __init__(self, config=None, min_thrust=0.0, hover_thrust=1.0, manual_min_thrust=None):
        self.config = config if config is not None else LandDetectorConfig()
        manual = min_thrust if manual_min_thrust is None else manual_min_thrust
        require_finite('land detector thrusts', min_thrust, hover_thrust, manual)
        require(hover_thrust > min_thrust, f'hover_thrust ({hover_thrust}) must exceed '
                                           f'min_thrust ({min_thrust})')
        self.min_thrust, self.hover_thrust = float(min_thrust), float(hover_thrust)
        self.manual_min_thrust = float(manual)
        stage_s = self.config.trigger_time_s / 3.0
        self._ground_contact = _Hysteresis(stage_s)
        self._maybe_landed = _Hysteresis(stage_s)
        self._landed = _Hysteresis(stage_s)

    def reset(self, landed=True):
        """Set every stage to ``landed`` (False: an in-air start, as after an in-air restart)."""
        for stage in (self._ground_contact, self._maybe_landed, self._landed):
            stage.reset(bool(landed))

    @property
    def state(self):
        """The current :class:`LandState`."""
        return LandState(self._ground_contact.state, self._maybe_landed.state,
                         self._landed.state)

    def low_thrust(self):
        """The ground-contact thrust threshold (the thrust unit)."""
        return self.min_thrust + self.config.low_thrust_fraction * (
            self.hover_thrust - self.min_thrust)

    def minimal_thrust(self, climb_rate_control):
        """The maybe-landed thrust threshold (the thrust unit)."""
        if not climb_rate_control:
            return self.manual_min_thrust + 0.01
        return self.min_thrust + self.config.min_thrust_fraction * (
            self.hover_thrust - self.min_thrust)

    def update(self, time_s, velocity_m_s, body_rates_rad_s, thrust, armed,
               descent_commanded=None):
        """One detector step at ``time_s`` (s) -> :class:`LandState`.

        ``velocity_m_s`` (3,) world (any right-handed frame with z vertical), None if
        unknown (then PX4 counts the vehicle as moving vertically); ``body_rates_rad_s`` (3,)
        FLU or FRD (roll and pitch rates are used); ``thrust``: the commanded collective
        thrust; ``armed``; ``descent_commanded``: None without climb-rate control (offboard
        rates, manual), else whether a descent is commanded (PX4 requires one for ground
        contact until maybe landed). Call it at a steady rate (PX4: at least 20 Hz).
        """
        c = self.config
        if not armed:
            for stage in (self._ground_contact, self._maybe_landed, self._landed):
                stage.reset(True)
            return self.state
        # As PX4's LandDetector::Run: each stage's condition is evaluated after the stage
        # before it was updated; the widened thresholds follow the last maybe-landed state.
        widen = WIDENING_WHEN_MAYBE_LANDED if self._maybe_landed.state else 1.0
        if velocity_m_s is None:
            vertical_movement, horizontal_movement = True, False
        else:
            v = np.asarray(velocity_m_s, dtype=float)
            vertical_movement = abs(v[2]) > c.z_vel_max_m_s * widen
            horizontal_movement = math.hypot(v[0], v[1]) > c.xy_vel_max_m_s
        contact = thrust <= self.low_thrust()
        if descent_commanded is not None and not self._maybe_landed.state \
                and not self._landed.state:
            contact = contact and bool(descent_commanded)
        self._ground_contact.update(
            contact and not horizontal_movement and not vertical_movement, time_s)
        rates = np.asarray(body_rates_rad_s, dtype=float)
        rotating = math.hypot(rates[0], rates[1]) > c.rot_max_rad_s * widen
        self._maybe_landed.update(
            thrust <= self.minimal_thrust(descent_commanded is not None) and not rotating
            and self._ground_contact.state, time_s)
        self._landed.update(self._maybe_landed.state, time_s)
        return self.state
