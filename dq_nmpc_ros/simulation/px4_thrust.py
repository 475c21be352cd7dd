"""px4_sim's own motors: PX4's normalized thrust -> motor command -> newtons.

Independent of the bridge's :class:`~dq_nmpc_ros.mavlink.thrust_map.ThrustMap`, so a wrong
bridge map shows up end to end. Two curves of the same PX4 form
``rel_thrust = f u² + (1 - f) u`` (u the motor command in [0, 1]):

- PX4's control allocation inverts the curve with its parameter ``THR_MDL_FAC`` (``thr_mdl_fac``):
  the normalized collective thrust ``n`` of SET_ATTITUDE_TARGET becomes the command ``u`` with
  ``thr_mdl_fac u² + (1 - thr_mdl_fac) u = n``;
- the motors produce ``max_thrust_to_weight · m g · (motor_curve_factor u² + (1 -
  motor_curve_factor) u)`` newtons.

With ``thr_mdl_fac == motor_curve_factor`` (a calibrated PX4) thrust is linear in ``n``:
``T = n · T_max``; a mis-set ``THR_MDL_FAC`` bends it.
"""

import dataclasses
import math

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite


@dataclasses.dataclass(frozen=True)
class Px4ThrustConfig(ConfigBase):
    """px4_sim's thrust chain (see the module docstring); factors in [0, 1]."""

    #: PX4 parameter THR_MDL_FAC as set on the simulated autopilot.
    thr_mdl_fac: float = 0.3
    #: The simulated motors' true curve factor (equal to thr_mdl_fac when calibrated).
    motor_curve_factor: float = 0.3
    #: All motors at full command lift this many times the vehicle's weight m·g.
    max_thrust_to_weight: float = 2.0

    def validate(self):
        """Raise ValueError naming a factor outside [0, 1] or a ratio that cannot hover."""
        require_finite('thrust.thr_mdl_fac', self.thr_mdl_fac, self.motor_curve_factor,
                       self.max_thrust_to_weight)
        for name in ('thr_mdl_fac', 'motor_curve_factor'):
            value = getattr(self, name)
            require(0.0 <= value <= 1.0, f'thrust.{name} must be in [0, 1], got {value}')
        require(self.max_thrust_to_weight > 1.0,
                f'thrust.max_thrust_to_weight must exceed 1 (hover), got '
                f'{self.max_thrust_to_weight}')


def thrust_curve(u, factor):
    """PX4's relative thrust of a motor command ``u`` in [0, 1]: ``f u² + (1 - f) u``."""
    return factor * u * u + (1.0 - factor) * u


def inverse_thrust_curve(rel_thrust, factor):
    """The motor command u in [0, 1] with ``thrust_curve(u, factor) == rel_thrust`` (clamped)."""
    n = min(max(float(rel_thrust), 0.0), 1.0)
    if factor <= 1e-9:
        return n
    b = 1.0 - factor
    return (-b + math.sqrt(b * b + 4.0 * factor * n)) / (2.0 * factor)


class Px4Thrust:
    """``Px4Thrust(config, mass_kg, gravity_m_s2)``: normalized thrust -> newtons."""

    def __init__(self, config, mass_kg, gravity_m_s2):
        self.config = config if config is not None else Px4ThrustConfig()
        require_finite('mass_kg', mass_kg, gravity_m_s2)
        self.max_thrust_n = self.config.max_thrust_to_weight * float(mass_kg) * \
            float(gravity_m_s2)

    def to_newtons(self, normalized):
        """SET_ATTITUDE_TARGET thrust (clamped to [0, 1]) -> collective thrust (N).

        Raises ValueError for a non-finite value.
        """
        n = float(normalized)
        if not math.isfinite(n):
            raise ValueError(f'normalized thrust must be finite, got {normalized!r}')
        u = inverse_thrust_curve(n, self.config.thr_mdl_fac)
        return self.max_thrust_n * thrust_curve(u, self.config.motor_curve_factor)
