"""Vehicle configuration: mass, inertia, limits and the simulator's extra parameters."""

import dataclasses

import numpy as np

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite
from dq_nmpc_ros.common.paths import shipped_file


@dataclasses.dataclass(frozen=True)
class VehicleConfig(ConfigBase):
    """A quadrotor's physical parameters, in SI units.

    Frames: body FLU (x forward, z up through the rotors), world ENU; gravity
    acts along -z of the world. Thrust is the collective force along body +z.
    """

    name: str = 'paper_quad'
    #: Mass (kg).
    mass_kg: float = 1.0
    #: Inertia about the centre of mass in body axes (kg·m²): 3 numbers for a
    #: diagonal tensor or 9 numbers (row-major) for a full one.
    inertia_kg_m2: tuple[float, ...] = (0.00305587, 0.00159695, 0.00159687)
    #: Gravitational acceleration (m/s²), positive.
    gravity_m_s2: float = 9.81
    #: Collective thrust bounds (N).
    thrust_min_n: float = 0.2
    thrust_max_n: float = 42.0
    #: Symmetric body torque bounds (N·m): |τ_i| <= torque_max_n_m[i].
    torque_max_n_m: tuple[float, ...] = (0.45, 0.45, 0.45)
    #: Symmetric body-rate bounds (rad/s), as the autopilot's rate limits.
    body_rate_max_rad_s: tuple[float, ...] = (10.0, 10.0, 4.0)
    #: Simulator only: first-order motor (thrust and torque) time constant (s); 0 = none.
    motor_time_constant_s: float = 0.0
    #: Simulator only: linear rotor drag, body-frame force -d_i * v_body_i (N·s/m).
    drag_coefficients_n_s_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    #: Simulator only: arm length (m), rotor thrust constant (N/(rad/s)²) and
    #: rotor drag-torque constant (N·m/(rad/s)²). Informational for mixers.
    arm_length_m: float = 0.17
    rotor_thrust_constant: float = 8.54858e-06
    rotor_torque_constant: float = 1.3677728e-07

    def validate(self):
        """Raise ValueError for a non-physical value, naming it."""
        require_finite('mass_kg', self.mass_kg)
        require(self.mass_kg > 0.0, f'mass_kg must be positive, got {self.mass_kg}')
        require(len(self.inertia_kg_m2) in (3, 9),
                f'inertia_kg_m2 needs 3 (diagonal) or 9 (full) numbers, '
                f'got {len(self.inertia_kg_m2)}: {list(self.inertia_kg_m2)}')
        inertia = self.inertia_matrix
        require(np.all(np.isfinite(inertia)), f'inertia_kg_m2 must be finite, got {inertia}')
        require(np.allclose(inertia, inertia.T, atol=1e-12),
                f'inertia_kg_m2 must be symmetric, got {inertia.tolist()}')
        require(np.min(np.linalg.eigvalsh(inertia)) > 0.0,
                f'inertia_kg_m2 must be positive definite, got {inertia.tolist()}')
        require_finite('gravity_m_s2', self.gravity_m_s2)
        require(self.gravity_m_s2 > 0.0, f'gravity_m_s2 must be positive, got {self.gravity_m_s2}')
        require_finite('thrust bounds', self.thrust_min_n, self.thrust_max_n)
        require(0.0 <= self.thrust_min_n < self.thrust_max_n,
                f'need 0 <= thrust_min_n < thrust_max_n, got '
                f'[{self.thrust_min_n}, {self.thrust_max_n}]')
        for name in ('torque_max_n_m', 'body_rate_max_rad_s', 'drag_coefficients_n_s_m'):
            values = getattr(self, name)
            require(len(values) == 3, f'{name} needs 3 numbers, got {list(values)}')
            require_finite(name, *values)
        require(all(v > 0 for v in self.torque_max_n_m),
                f'torque_max_n_m must be positive, got {list(self.torque_max_n_m)}')
        require(all(v > 0 for v in self.body_rate_max_rad_s),
                f'body_rate_max_rad_s must be positive, got {list(self.body_rate_max_rad_s)}')
        require(all(v >= 0 for v in self.drag_coefficients_n_s_m),
                f'drag_coefficients_n_s_m must be >= 0, got {list(self.drag_coefficients_n_s_m)}')
        require_finite('motor_time_constant_s', self.motor_time_constant_s)
        require(self.motor_time_constant_s >= 0.0,
                f'motor_time_constant_s must be >= 0, got {self.motor_time_constant_s}')
        for name in ('arm_length_m', 'rotor_thrust_constant', 'rotor_torque_constant'):
            value = getattr(self, name)
            require_finite(name, value)
            require(value > 0.0, f'{name} must be positive, got {value}')
        require(self.thrust_max_n > self.mass_kg * self.gravity_m_s2,
                f'thrust_max_n = {self.thrust_max_n} N cannot hold mass_kg = {self.mass_kg} '
                f'against gravity')

    @property
    def inertia_matrix(self):
        """Inertia tensor (3, 3) in kg·m²."""
        values = np.asarray(self.inertia_kg_m2, dtype=float)
        return np.diag(values) if values.size == 3 else values.reshape(3, 3)

    @property
    def hover_thrust_n(self):
        """Thrust (N) that balances gravity: m g."""
        return self.mass_kg * self.gravity_m_s2

    def scaled(self, mass_factor=1.0, inertia_factor=1.0, drag_factor=1.0):
        """Copy with mass, inertia and drag multiplied (for model-mismatch studies)."""
        return self.replace(
            mass_kg=self.mass_kg * mass_factor,
            inertia_kg_m2=[v * inertia_factor for v in self.inertia_kg_m2],
            drag_coefficients_n_s_m=[v * drag_factor for v in self.drag_coefficients_n_s_m])


def load_vehicle(name_or_path):
    """Load a vehicle by file path or by the name of a shipped file in config/vehicles/.

    Raises ValueError with the list of shipped vehicles if neither exists.
    """
    path = shipped_file(name_or_path, 'vehicles', 'vehicle')
    return VehicleConfig.from_yaml(path)
