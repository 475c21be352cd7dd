"""The simulated quadrotor: rigid body, rate loop, motor lag, drag, loads, mocap.

Integrates the Newton-Euler model (:mod:`dq_nmpc_ros.vehicles.dynamics`) with
RK4 at ``PlantConfig.rate_hz``. One step, compiled once into a CasADi function:

1. rates_thrust mode: the rate PID turns the body-rate setpoint into a torque;
   wrench mode: the commanded torque is used as is. Both are clipped to the
   vehicle's bounds (thrust too).
2. The applied wrench follows the command through a first-order motor lag.
3. RK4 over one step with drag ``-R D R* v`` and the external loads.

State convention: ``(p, v, r, ω)`` (13,), world ENU, body FLU, r scalar-first.
"""

import collections

import casadi as ca
import numpy as np

from dq_nmpc_ros.algebra.quaternion import quat_exp, quat_multiply, rotate, rotate_inverse
from dq_nmpc_ros.simulation.config import PlantConfig
from dq_nmpc_ros.vehicles.dynamics import NE_STATE_SIZE, newton_euler_dynamics, rk4_step


def hover_state(position=(0.0, 0.0, 0.0)):
    """A state at rest, level, at ``position`` (m)."""
    return np.concatenate([np.asarray(position, dtype=float), np.zeros(3),
                           [1.0, 0.0, 0.0, 0.0], np.zeros(3)])


class Plant:
    """A simulated vehicle advanced in fixed steps; see the module docstring."""

    def __init__(self, vehicle, config=None, seed=None):
        self.config = config or PlantConfig()
        self.model_vehicle = vehicle
        c = self.config
        self.vehicle = vehicle.scaled(c.mass_factor, c.inertia_factor, c.drag_factor)
        self.dt = 1.0 / c.rate_hz
        tau_m = vehicle.motor_time_constant_s if c.motor_time_constant_s < 0 else \
            c.motor_time_constant_s
        self.motor_alpha = 1.0 if tau_m <= 0.0 else 1.0 - np.exp(-self.dt / tau_m)
        v = self.vehicle
        self.inertia = v.inertia_matrix
        self.torque_max = np.asarray(v.torque_max_n_m)
        self.drag = (np.asarray(v.drag_coefficients_n_s_m)
                     + c.drag_factor * np.asarray(c.extra_drag_n_s_m))
        self.rng = np.random.default_rng(c.seed if seed is None else seed)
        self._step = self._build_step()
        self.reset(hover_state())

    def _build_step(self):
        v, c = self.vehicle, self.config
        x = ca.SX.sym('x', NE_STATE_SIZE)
        u = ca.SX.sym('u', 4)
        force = ca.DM(c.external_force_n)
        moment = ca.DM(c.external_moment_n_m)
        drag = ca.DM(self.drag)

        def dynamics(state, wrench):
            drag_world = rotate(state[6:10], -drag * rotate_inverse(state[6:10], state[3:6]))
            return newton_euler_dynamics(state, wrench, v.mass_kg, self.inertia, v.gravity_m_s2,
                                         force_world=force + drag_world, moment_body=moment)

        x_next = rk4_step(dynamics, x, u, self.dt)
        return ca.Function('plant_step', [x, u], [x_next])

    def reset(self, state, time_s=0.0):
        """Set the true state (13,) and clear the loop, motor and measurement history."""
        self.state = np.asarray(state, dtype=float).reshape(NE_STATE_SIZE).copy()
        self.time_s = float(time_s)
        self.applied = np.array([self.vehicle.hover_thrust_n, 0.0, 0.0, 0.0])
        self.command_wrench_n = self.applied.copy()
        self.rate_setpoint = None
        self.rate_integral = np.zeros(3)
        self.previous_rates = self.state[10:13].copy()
        latency_steps = int(round(self.config.latency_s / self.dt))
        self.history = collections.deque(maxlen=latency_steps + 1)
        self.history.append((self.time_s, self.state.copy()))

    # --- commands ----------------------------------------------------------------------
    def command_rates_thrust(self, body_rates_rad_s, thrust_n):
        """Body-rate setpoint (3,) FLU rad/s and collective thrust (N), via the rate loop."""
        self.rate_setpoint = np.asarray(body_rates_rad_s, dtype=float).reshape(3).copy()
        self.command_wrench_n[0] = float(thrust_n)

    def command_wrench(self, thrust_n, torque_n_m):
        """Thrust (N) and body torque (3,) N·m applied directly (through the motor lag)."""
        self.rate_setpoint = None
        self.command_wrench_n = np.concatenate([[float(thrust_n)],
                                                np.asarray(torque_n_m, dtype=float).reshape(3)])

    def _rate_loop_torque(self):
        gains = self.config.rate_loop
        rates = self.state[10:13]
        error = self.rate_setpoint - rates
        rate_dot = (rates - self.previous_rates) / self.dt
        demand = (np.asarray(gains.kp) * error + np.asarray(gains.ki) * self.rate_integral
                  - np.asarray(gains.kd) * rate_dot)
        torque = self.inertia @ demand + np.cross(rates, self.inertia @ rates)
        clipped = np.clip(torque, -self.torque_max, self.torque_max)
        saturated = np.abs(clipped - torque) > 1e-12
        limit = np.asarray(gains.integrator_limit)
        self.rate_integral = np.where(
            saturated, self.rate_integral,
            np.clip(self.rate_integral + error * self.dt, -limit, limit))
        return clipped

    # --- simulation --------------------------------------------------------------------
    def advance(self, duration_s):
        """Integrate for ``duration_s`` (rounded to whole steps); returns the true state."""
        steps = max(int(round(duration_s / self.dt)), 0)
        v = self.vehicle
        for _ in range(steps):
            wrench = self.command_wrench_n.copy()
            if self.rate_setpoint is not None:
                wrench[1:4] = self._rate_loop_torque()
            wrench[0] = np.clip(wrench[0], v.thrust_min_n, v.thrust_max_n)
            wrench[1:4] = np.clip(wrench[1:4], -self.torque_max, self.torque_max)
            self.applied = self.applied + self.motor_alpha * (wrench - self.applied)
            self.previous_rates = self.state[10:13].copy()
            state = np.asarray(self._step(self.state, self.applied)).reshape(-1)
            if not np.all(np.isfinite(state)):
                raise FloatingPointError(f'plant state became non-finite at t={self.time_s}')
            state[6:10] /= np.linalg.norm(state[6:10])
            self.state = state
            self.time_s += self.dt
            self.history.append((self.time_s, self.state.copy()))
        return self.state

    def measured_state(self):
        """The mocap measurement (13,): the state ``latency_s`` ago, plus noise.

        Returns ``(time_s, state)`` where ``time_s`` is the time the state was true.
        """
        c = self.config
        time_s, state = self.history[0]
        state = state.copy()
        rng = self.rng
        if c.position_noise_m:
            state[0:3] += rng.normal(0.0, c.position_noise_m, 3)
        if c.velocity_noise_m_s:
            state[3:6] += rng.normal(0.0, c.velocity_noise_m_s, 3)
        if c.attitude_noise_rad:
            state[6:10] = quat_multiply(state[6:10],
                                        quat_exp(rng.normal(0.0, c.attitude_noise_rad, 3)))
        if c.rate_noise_rad_s:
            state[10:13] += rng.normal(0.0, c.rate_noise_rad_s, 3)
        return time_s, state
