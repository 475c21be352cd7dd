"""Simulator configuration: plant rate, rate loop, ground, mismatch, disturbances, noise."""

import dataclasses

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite

INPUT_MODES = ('rates_thrust', 'wrench')


@dataclasses.dataclass(frozen=True)
class RateLoopConfig(ConfigBase):
    """PX4-like body-rate PID, gains in angular-acceleration units (1/s, 1/s², 1).

    ``τ = J (kp e - kd ω̇) + τ_max ⊙ u_I + ω × J ω`` with ``e = ω_sp - ω``, clipped to
    the vehicle's torque bounds ``τ_max``. As PX4's ``RateControl::updateIntegral``
    (src/lib/rate_control/rate_control.cpp), the integrator holds the I term itself in
    normalized torque (the rate controller's output, msg/VehicleTorqueSetpoint.msg:
    "normalized"): ``u_I += J ki e dt / τ_max`` (``τ_max`` the full torque authority),
    clamped to ``±integrator_limit``, a fraction of it as ``MC_RR_INT_LIM``,
    ``MC_PR_INT_LIM``, ``MC_YR_INT_LIM`` (default 0.3), not integrating further into a
    torque saturation, with PX4's I-gain fade for errors near 400 deg/s. (It used to
    clamp ``∫e`` to 0.3 rad: ``J ki 0.3`` = 1.5 rad/s², 1 % of the paper vehicle's
    torque authority instead of PX4's 30 %.)
    """

    kp: tuple[float, ...] = (25.0, 25.0, 12.0)
    ki: tuple[float, ...] = (5.0, 5.0, 2.0)
    kd: tuple[float, ...] = (0.0, 0.0, 0.0)
    integrator_limit: tuple[float, ...] = (0.3, 0.3, 0.3)

    def validate(self):
        """Three non-negative gains per axis, kp positive."""
        for name in ('kp', 'ki', 'kd', 'integrator_limit'):
            values = getattr(self, name)
            require(len(values) == 3, f'rate_loop.{name} needs 3 numbers, got {list(values)}')
            require_finite(f'rate_loop.{name}', *values)
            require(all(v >= 0 for v in values), f'rate_loop.{name} must be >= 0, got {values}')
        require(all(v > 0 for v in self.kp), f'rate_loop.kp must be positive, got {self.kp}')


@dataclasses.dataclass(frozen=True)
class GroundConfig(ConfigBase):
    """A flat floor the vehicle rests on (see :class:`~dq_nmpc_ros.simulation.plant.Plant`).

    - ``enabled``: off by default, so the offline experiments fly without it, with the
      plant's step built exactly as without a ground model;
    - ``height_m``: world ENU z of the vehicle's origin when it rests on the floor (the
      floor plus the landing gear);
    - ``hard_landing_speed_m_s``: a touchdown faster than this (vertical speed, m/s) counts
      as a hard landing.
    """

    enabled: bool = False
    height_m: float = 0.0
    hard_landing_speed_m_s: float = 1.0

    def validate(self):
        """Raise ValueError for a non-finite height or a non-positive speed, naming it."""
        require_finite('ground.height_m', self.height_m)
        require_finite('ground.hard_landing_speed_m_s', self.hard_landing_speed_m_s)
        require(self.hard_landing_speed_m_s > 0.0,
                f'ground.hard_landing_speed_m_s must be positive, got '
                f'{self.hard_landing_speed_m_s}')


@dataclasses.dataclass(frozen=True)
class PlantConfig(ConfigBase):
    """How the simulated vehicle differs from the controller's model, and what it measures.

    The plant is the vehicle file's rigid body scaled by the ``*_factor`` fields
    (mismatch), with linear rotor drag, a first-order motor lag, constant
    external loads, and mocap-like measurements (noise, latency).
    """

    #: Integration rate of the plant (Hz), RK4.
    rate_hz: float = 1000.0
    #: 'rates_thrust': body-rate setpoint + thrust through the rate loop (as on PX4);
    #: 'wrench': thrust and torque applied directly.
    input_mode: str = 'rates_thrust'
    rate_loop: RateLoopConfig = dataclasses.field(default_factory=RateLoopConfig)
    #: The floor (off by default).
    ground: GroundConfig = dataclasses.field(default_factory=GroundConfig)
    #: Mismatch between plant and model: multipliers of mass, inertia and drag.
    mass_factor: float = 1.0
    inertia_factor: float = 1.0
    drag_factor: float = 1.0
    #: Extra linear drag added to the vehicle's (N·s/m, body axes), before drag_factor.
    extra_drag_n_s_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    #: Motor time constant (s); negative = use the vehicle's.
    motor_time_constant_s: float = -1.0
    #: Constant external force (N, world ENU) and moment (N·m, body FLU).
    external_force_n: tuple[float, ...] = (0.0, 0.0, 0.0)
    external_moment_n_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    #: Measurement noise (standard deviations) and latency (s).
    position_noise_m: float = 0.0
    velocity_noise_m_s: float = 0.0
    attitude_noise_rad: float = 0.0
    rate_noise_rad_s: float = 0.0
    latency_s: float = 0.0
    #: Seed of the noise generator.
    seed: int = 0

    def validate(self):
        """Raise ValueError for a value out of range, naming it."""
        require_finite('rate_hz', self.rate_hz)
        require(50.0 <= self.rate_hz <= 20000.0,
                f'rate_hz must be in [50, 20000], got {self.rate_hz}')
        require(self.input_mode in INPUT_MODES,
                f'input_mode must be one of {INPUT_MODES}, got {self.input_mode!r}')
        for name in ('mass_factor', 'inertia_factor'):
            value = getattr(self, name)
            require_finite(name, value)
            require(value > 0.0, f'{name} must be positive, got {value}')
        require(self.drag_factor >= 0.0, f'drag_factor must be >= 0, got {self.drag_factor}')
        for name in ('extra_drag_n_s_m', 'external_force_n', 'external_moment_n_m'):
            values = getattr(self, name)
            require(len(values) == 3, f'{name} needs 3 numbers, got {list(values)}')
            require_finite(name, *values)
        require(all(v >= 0 for v in self.extra_drag_n_s_m),
                f'extra_drag_n_s_m must be >= 0, got {list(self.extra_drag_n_s_m)}')
        for name in ('position_noise_m', 'velocity_noise_m_s', 'attitude_noise_rad',
                     'rate_noise_rad_s', 'latency_s'):
            value = getattr(self, name)
            require_finite(name, value)
            require(value >= 0.0, f'{name} must be >= 0, got {value}')
        require(self.latency_s <= 1.0, f'latency_s must be <= 1 s, got {self.latency_s}')
