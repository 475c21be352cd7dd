"""The safe levelling command: one law for the NMPC's fallback and any other hold.

:func:`level_command` turns an attitude (and, optionally, the body rates) into a
bounded command that rotates the vehicle back to level with its yaw kept:

- **tilt**: the rotation that takes the body z axis to world up by the shortest
  way (its axis is horizontal, so the yaw, the twist about body z, is kept),
  as a body-frame rotation vector ``φ = θ a``, ``θ`` in [0, π]. At exactly
  θ = π (upside down) every horizontal axis is as short; the law picks body x
  (roll), so the command is defined and nonzero there too;
- **rates** (rad/s, body FLU): ``LEVEL_RATE_GAIN · φ``, clipped to the rate
  limits: they always turn the vehicle toward level, at any tilt;
- **torque** (N·m, body): ``J · LEVEL_TORQUE_GAIN · (rates - ω)``, clipped to
  the torque bounds (zero when ``ω`` is unknown);
- **thrust** (N): hover thrust while θ <= 90°, the minimum thrust beyond (never
  thrust toward the ground when inverted), clipped to the thrust bounds.

Bad input never raises: a missing, non-finite or zero rotation gives zero rates
and torque with hover thrust (the attitude is unknown, so nothing is turned); a
non-unit rotation is normalized. Every output is finite and inside the bounds.
Pure numpy; no ROS.
"""

import dataclasses

import numpy as np

from dq_nmpc_ros.algebra.validation import finite_vector_or_none

#: Commanded rate per radian of tilt (1/s).
LEVEL_RATE_GAIN = 4.0
#: Rate-tracking gain of the torque (1/s): torque = J · gain · (rates - ω).
LEVEL_TORQUE_GAIN = 20.0
#: Beyond this tilt (rad) the thrust is the minimum.
INVERTED_TILT_RAD = 0.5 * np.pi


@dataclasses.dataclass
class LevelCommand:
    """Output of :func:`level_command` (SI, body FLU)."""

    thrust_n: float
    body_rates_rad_s: np.ndarray
    torque_n_m: np.ndarray
    #: Tilt from level (rad, in [0, π]); NaN when the attitude is unknown.
    tilt_rad: float


def tilt_vector(rotation):
    """Body-frame rotation vector (3,) that takes body z to world up the short way.

    ``rotation`` (4,) body to world, scalar-first, unit. Its norm is the tilt
    angle in [0, π]; at exactly π the axis is body x.
    """
    w, x, y, z = rotation
    # World up in body coordinates: the third row of the rotation matrix.
    up = np.array([2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)])
    axis = np.array([-up[1], up[0], 0.0])  # e_z × up
    sine = float(np.linalg.norm(axis))
    angle = float(np.arctan2(sine, up[2]))
    if sine < 1e-12:
        return np.array([angle, 0.0, 0.0])  # level (angle 0) or upside down: body x
    return angle * axis / sine


def level_command(rotation, body_rates, vehicle):
    """Bounded command that levels the vehicle (see the module docstring) -> LevelCommand.

    ``rotation`` (4,) body to world or None; ``body_rates`` (3,) rad/s body FLU or
    None; ``vehicle`` a :class:`~dq_nmpc_ros.vehicles.VehicleConfig` (bounds, inertia).
    """
    thrust_bounds = (vehicle.thrust_min_n, vehicle.thrust_max_n)
    torque_max = np.asarray(vehicle.torque_max_n_m, dtype=float)
    rate_max = np.asarray(vehicle.body_rate_max_rad_s, dtype=float)
    hover = float(np.clip(vehicle.hover_thrust_n, *thrust_bounds))
    r = finite_vector_or_none(rotation, 4)
    if r is None or not np.linalg.norm(r) > 1e-9:
        return LevelCommand(hover, np.zeros(3), np.zeros(3), float('nan'))
    tilt = tilt_vector(r / np.linalg.norm(r))
    angle = float(np.linalg.norm(tilt))
    rates = np.clip(LEVEL_RATE_GAIN * tilt, -rate_max, rate_max)
    omega = finite_vector_or_none(body_rates, 3)
    torque = np.zeros(3)
    if omega is not None:
        torque = vehicle.inertia_matrix @ (LEVEL_TORQUE_GAIN * (rates - omega))
        torque = np.clip(torque, -torque_max, torque_max)
    thrust = hover if angle <= INVERTED_TILT_RAD else float(thrust_bounds[0])
    return LevelCommand(thrust, rates, torque, angle)
