"""Vehicle configurations and rigid-body dynamics (dual-quaternion and Newton-Euler)."""

from dq_nmpc_ros.vehicles.config import VehicleConfig, load_vehicle  # noqa: F401
from dq_nmpc_ros.vehicles.dynamics import (  # noqa: F401
    dq_dynamics, dq_to_ne_state, ne_to_dq_state, newton_euler_dynamics, rk4_step,
)
