"""The simulated quadrotor: rigid body, rate loop, motor lag, drag, loads, mocap.

Integrates the Newton-Euler model (:mod:`dq_nmpc_ros.vehicles.dynamics`) with
RK4 at ``PlantConfig.rate_hz``. One step, built once as a CasADi function and
accumulated over the steps of an ``advance`` (one call per control period):

1. rates_thrust mode: the rate PID, tuned for the nominal (model) inertia, turns the
   body-rate setpoint into a torque;
   wrench mode: the commanded torque is used as is. Both are clipped to the
   vehicle's bounds (thrust too).
2. The applied wrench follows the command through a first-order motor lag.
3. RK4 over one step with drag ``-R D R* v`` and the external loads.

State convention: ``(p, v, r, ω)`` (13,), world ENU, body FLU, r scalar-first.
"""

import collections

import casadi as ca
import numpy as np

from dq_nmpc_ros.algebra.quaternion import cross, quat_exp, quat_multiply
from dq_nmpc_ros.simulation.config import PlantConfig
from dq_nmpc_ros.vehicles.dynamics import (
    NE_STATE_SIZE, angular_acceleration, newton_euler_dynamics, rk4_step,
)


#: PX4 RateControl::updateIntegral: the I gain fades as (1 - (e / 400 deg/s)²).
PX4_I_FACTOR_RATE_RAD_S = np.radians(400.0)
#: advance() integrates in chunks of 1, 2, 4, ... 2**(CHUNK_POWERS-1) steps, built at start-up.
CHUNK_POWERS = 7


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
        self._accumulated_steps = {}
        for power in range(CHUNK_POWERS):
            self._accumulated(2 ** power)
        self.reset(hover_state())

    def _build_step(self):
        """One plant step as a CasADi function ``(z, command) -> z``.

        ``z`` (20,): state (13), applied wrench (4), the rate loop's I term (3, a fraction
        of the torque bound); ``command`` (8,):
        thrust (N), rate setpoint (3) rad/s, torque (3) N·m, rate-loop flag (1 = rates).
        """
        v, c = self.vehicle, self.config
        gains = c.rate_loop
        z = ca.SX.sym('z', NE_STATE_SIZE + 7)
        command = ca.SX.sym('command', 8)
        x, applied, integral = z[0:NE_STATE_SIZE], z[13:17], z[17:20]
        thrust, rate_setpoint, torque_command, rate_mode = (
            command[0], command[1:4], command[4:7], command[7])
        rates = x[10:13]
        # The rate loop is tuned for the nominal vehicle (a real autopilot knows the model,
        # not the flying vehicle): its inertia is the model's, not the scaled plant's.
        inertia = ca.DM(self.model_vehicle.inertia_matrix)
        torque_max = ca.DM(self.torque_max)
        # PX4-like rate PID (kd acts on the measured angular acceleration of the last step).
        # As PX4's RateControl, the integrator holds the I term itself in normalized torque
        # (a fraction of the torque bound) and is clamped to ``integrator_limit`` of it.
        error = rate_setpoint - rates
        rate_dot = angular_acceleration(rates, applied[1:4] + ca.DM(c.external_moment_n_m),
                                        self.inertia)
        demand = ca.DM(gains.kp) * error - ca.DM(gains.kd) * rate_dot
        pid_torque = (ca.mtimes(inertia, demand) + torque_max * integral
                      + cross(rates, ca.mtimes(inertia, rates)))
        clipped = ca.fmin(ca.fmax(pid_torque, -torque_max), torque_max)
        # Anti-windup as PX4's updateIntegral: no integration further into a saturation,
        # and the I gain reduced for large errors (i_factor, 400 deg/s).
        error_i = ca.if_else(pid_torque > torque_max, ca.fmin(error, 0.0),
                             ca.if_else(pid_torque < -torque_max, ca.fmax(error, 0.0), error))
        i_factor = ca.fmax(0.0, 1.0 - (error_i / PX4_I_FACTOR_RATE_RAD_S) ** 2)
        increment = ca.mtimes(inertia, ca.DM(gains.ki) * i_factor * error_i) * self.dt
        limit = ca.DM(gains.integrator_limit)
        integral_next = ca.if_else(
            rate_mode > 0.5,
            ca.fmin(ca.fmax(integral + increment / torque_max, -limit), limit), integral)
        torque = ca.if_else(rate_mode > 0.5, clipped, torque_command)
        wrench = ca.vertcat(ca.fmin(ca.fmax(thrust, v.thrust_min_n), v.thrust_max_n),
                            ca.fmin(ca.fmax(torque, -torque_max), torque_max))
        applied_next = applied + self.motor_alpha * (wrench - applied)

        force = ca.DM(c.external_force_n)
        moment = ca.DM(c.external_moment_n_m)
        drag = ca.DM(self.drag)

        def dynamics(state, u):
            return newton_euler_dynamics(state, u, v.mass_kg, self.inertia, v.gravity_m_s2,
                                         force_world=force, moment_body=moment, drag_body=drag)

        x_next = rk4_step(dynamics, x, applied_next, self.dt)
        r = x_next[6:10]
        x_next = ca.vertcat(x_next[0:6], r / ca.sqrt(ca.sumsqr(r)), x_next[10:13])
        return ca.Function('plant_step', [z, command], [ca.vertcat(x_next, applied_next,
                                                                   integral_next)])

    def _accumulated(self, steps):
        """``steps`` (a power of two) plant steps in one call: (z, command) -> z (20, steps).

        Built once per chunk size (building a CasADi function takes milliseconds, too long
        to do inside a real-time tick).
        """
        function = self._accumulated_steps.get(steps)
        if function is None:
            function = self._step.mapaccum(steps)
            self._accumulated_steps[steps] = function
        return function

    def reset(self, state, time_s=0.0):
        """Set the true state (13,) and clear the loop, motor and measurement history."""
        self.state = np.asarray(state, dtype=float).reshape(NE_STATE_SIZE).copy()
        self.time_s = float(time_s)
        self.applied = np.array([self.vehicle.hover_thrust_n, 0.0, 0.0, 0.0])
        self.command_wrench_n = self.applied.copy()
        self.rate_setpoint = None
        self.rate_integral = np.zeros(3)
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

    # --- simulation --------------------------------------------------------------------
    def advance(self, duration_s):
        """Integrate for ``duration_s`` (rounded to whole steps); returns the true state.

        Raises FloatingPointError for a non-finite command or if the state becomes
        non-finite (the offline closed loop stops a diverging run on it).
        """
        steps = max(int(round(duration_s / self.dt)), 0)
        if steps == 0:
            return self.state
        rate_mode = self.rate_setpoint is not None
        command = np.concatenate([[self.command_wrench_n[0]],
                                  self.rate_setpoint if rate_mode else np.zeros(3),
                                  self.command_wrench_n[1:4], [1.0 if rate_mode else 0.0]])
        if not np.all(np.isfinite(command)):
            raise FloatingPointError(f'non-finite plant command {command.tolist()} at '
                                     f't={self.time_s}')
        z = np.concatenate([self.state, self.applied, self.rate_integral])
        chunks, remaining = [], steps
        while remaining:
            size = min(2 ** (remaining.bit_length() - 1), 2 ** (CHUNK_POWERS - 1))
            chunk = np.asarray(self._accumulated(size)(z, command))
            chunks.append(chunk)
            z = chunk[:, -1]
            remaining -= size
        trajectory = np.hstack(chunks)
        if not np.all(np.isfinite(trajectory)):
            raise FloatingPointError(f'plant state became non-finite after t={self.time_s}')
        keep = min(steps, self.history.maxlen)
        for k in range(steps - keep, steps):
            self.history.append((self.time_s + (k + 1) * self.dt,
                                 trajectory[0:NE_STATE_SIZE, k].copy()))
        final = trajectory[:, -1]
        self.state = final[0:NE_STATE_SIZE].copy()
        self.applied = final[13:17].copy()
        self.rate_integral = final[17:20].copy()
        self.time_s += steps * self.dt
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
