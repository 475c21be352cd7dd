"""A small autopilot for the simulated vehicles: position hold and vertical-speed modes.

Used by px4_sim's Position and AUTO modes (its stand-in for PX4's position controller) and by
the sim node's failsafe descent. All functions map the true or estimated state (13,) (world
ENU, body FLU, ``(p, v, r, ω)``) to a body-rate setpoint (3,) rad/s FLU and a collective
thrust (N), the plant's ``command_rates_thrust`` input:

- :func:`hold_command`: hold a position and a heading (PD on position);
- :class:`VerticalSpeedHold`: climb or descend at a vertical speed (PI on it, PX4's gains
  ``MPC_Z_VEL_P_ACC`` 4 /s and ``MPC_Z_VEL_I_ACC`` 2 /s²), either level (no horizontal
  control: PX4's Descend) or holding a horizontal position (PX4's Land and Takeoff).

The thrust direction follows the desired acceleration (tilt limited to
:data:`HOLD_MAX_TILT_RAD`), the heading is held, and the rate command is proportional to the
attitude error (body rotation vector).
"""

import numpy as np

from dq_nmpc_ros.algebra import quat_from_matrix, rotate, rotation_between

#: Position-hold gains: position (1/s²), velocity (1/s), attitude (rad/s per rad).
HOLD_KP, HOLD_KD, HOLD_K_ATTITUDE = 4.0, 4.0, 6.0
#: Position hold tilt limit (rad).
HOLD_MAX_TILT_RAD = 0.5
#: PX4's vertical velocity gains MPC_Z_VEL_P_ACC (1/s) and MPC_Z_VEL_I_ACC (1/s²).
VERTICAL_SPEED_P, VERTICAL_SPEED_I = 4.0, 2.0
#: Bound of the vertical-speed integrator (m/s², a fraction of g).
VERTICAL_INTEGRAL_LIMIT_G = 0.5


def attitude_command(state, accel, yaw, mass_kg, gravity_m_s2, rate_limits):
    """Desired world acceleration (3,) m/s² (gravity excluded) -> (rates (3,), thrust N).

    The thrust's vertical share is at least 0.2 g and the tilt at most
    :data:`HOLD_MAX_TILT_RAD`; ``yaw`` (rad) is the heading held; rates are clipped to
    ``rate_limits`` (3,) rad/s.
    """
    r = state[6:10]
    accel = np.asarray(accel, dtype=float) + np.array([0.0, 0.0, gravity_m_s2])
    accel[2] = max(accel[2], 0.2 * gravity_m_s2)
    horizontal = np.linalg.norm(accel[:2])
    max_horizontal = accel[2] * np.tan(HOLD_MAX_TILT_RAD)
    if horizontal > max_horizontal:
        accel[:2] *= max_horizontal / horizontal
    z_axis = accel / np.linalg.norm(accel)
    heading = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    y_axis = np.cross(z_axis, heading)
    y_axis /= np.linalg.norm(y_axis)
    x_axis = np.cross(y_axis, z_axis)
    q_desired = quat_from_matrix(np.column_stack([x_axis, y_axis, z_axis]))
    error = rotation_between(r, q_desired)
    rates = np.clip(HOLD_K_ATTITUDE * error, -np.asarray(rate_limits), np.asarray(rate_limits))
    thrust = mass_kg * float(np.dot(accel, rotate(r, [0.0, 0.0, 1.0])))
    return rates, max(thrust, 0.0)


def hold_command(state, hold_position, hold_yaw, mass_kg, gravity_m_s2, rate_limits):
    """Position + yaw hold: state (13,) ENU/FLU -> (body rates (3,) rad/s FLU, thrust N).

    A PD law on position (m, world ENU) gives the desired acceleration
    (:func:`attitude_command` turns it into rates and thrust).
    """
    p, v = state[0:3], state[3:6]
    accel = HOLD_KP * (np.asarray(hold_position) - p) - HOLD_KD * v
    return attitude_command(state, accel, hold_yaw, mass_kg, gravity_m_s2, rate_limits)


class VerticalSpeedHold:
    """Climb or descend at a vertical speed, level or over a horizontal position.

    ``VerticalSpeedHold(mass_kg, gravity_m_s2, rate_limits)``; :meth:`command` once per
    control period. The integrator (m/s², bounded to ±``VERTICAL_INTEGRAL_LIMIT_G`` g) lets
    the thrust fall on the floor while a descent is commanded (how PX4's land detector sees
    low thrust); :meth:`reset` clears it.
    """

    def __init__(self, mass_kg, gravity_m_s2, rate_limits):
        self.mass_kg, self.gravity_m_s2 = float(mass_kg), float(gravity_m_s2)
        self.rate_limits = np.asarray(rate_limits, dtype=float)
        self.integral = 0.0

    def reset(self):
        """Clear the integrator."""
        self.integral = 0.0

    def command(self, state, climb_m_s, yaw, dt_s, hold_xy=None):
        """-> (rates (3,) rad/s FLU, thrust N) for vertical speed ``climb_m_s`` (up > 0).

        ``hold_xy`` (2,) m world ENU: also hold that horizontal position (PD, as
        :func:`hold_command`); None: no horizontal control (level). ``dt_s``: the time
        since the last call (the integrator's step).
        """
        v = state[3:6]
        error = float(climb_m_s) - float(v[2])
        limit = VERTICAL_INTEGRAL_LIMIT_G * self.gravity_m_s2
        self.integral = float(np.clip(self.integral + VERTICAL_SPEED_I * error * dt_s,
                                      -limit, limit))
        accel = np.array([0.0, 0.0, VERTICAL_SPEED_P * error + self.integral])
        if hold_xy is not None:
            accel[:2] = HOLD_KP * (np.asarray(hold_xy, dtype=float) - state[0:2]) \
                - HOLD_KD * v[:2]
        return attitude_command(state, accel, yaw, self.mass_kg, self.gravity_m_s2,
                                self.rate_limits)
