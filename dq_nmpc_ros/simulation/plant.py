"""The simulated quadrotor: rigid body, rate loop, motor lag, drag, loads, floor, mocap.

Integrates the Newton-Euler model (:mod:`dq_nmpc_ros.vehicles.dynamics`) with
RK4 at ``PlantConfig.rate_hz``. One step, built once as a CasADi function and
accumulated over the steps of an ``advance`` (one call per control period):

1. rates_thrust mode: the rate PID, tuned for the nominal (model) inertia, turns the
   body-rate setpoint into a torque;
   wrench mode: the commanded torque is used as is. Both are clipped to the
   vehicle's bounds (thrust too). Motors stopped (:meth:`Plant.set_motors`): the
   target wrench is zero, below the thrust bound, and the rate loop's I term is reset
   (PX4 resets it while disarmed).
2. The applied wrench follows the target through a first-order motor lag (a stopped
   motor spins down with it).
3. RK4 over one step with drag ``-R D R* v`` and the external loads.
4. With ``ground.enabled``, the floor at ``ground.height_m`` (module ``Contact rules``).

Contact rules (inside the CasADi step, so the chunked ``mapaccum`` keeps its speed):

- a step that would end below the floor is a touchdown: the vehicle is put on the floor
  (no penetration), at rest (velocity and rates zero: no bounce, no sliding) and level at
  its heading at touchdown (:func:`~dq_nmpc_ros.algebra.quaternion.level_rotation`); its
  vertical speed at the end of that step is recorded;
- resting, it stays exactly where it is (no sliding under tilt commands, wind or torque)
  until the vertical force ``T (R e_z)_z + F_ext,z`` exceeds the weight ``m g``; then that
  step is a free step from rest;
- while resting the rate loop's I term is not integrated (PX4's ``RateControl::update``
  integrates only when not landed).

State convention: ``(p, v, r, ω)`` (13,), world ENU, body FLU, r scalar-first.
"""

import collections

import casadi as ca
import numpy as np

from dq_nmpc_ros.algebra.quaternion import (
    cross, level_rotation, quat_exp, quat_multiply, rotate,
)
from dq_nmpc_ros.simulation.config import PlantConfig
from dq_nmpc_ros.vehicles.dynamics import (
    NE_STATE_SIZE, angular_acceleration, newton_euler_dynamics, rk4_step,
)


#: PX4 RateControl::updateIntegral: the I gain fades as (1 - (e / 400 deg/s)²).
PX4_I_FACTOR_RATE_RAD_S = np.radians(400.0)
#: advance() integrates in chunks of 1, 2, 4, ... 2**(CHUNK_POWERS-1) steps, built at start-up.
CHUNK_POWERS = 7
#: The step's extended state: state (13), applied wrench (4), I term (3); with a ground
#: also the resting flag (1 = on the floor) and the touchdown speed of the step (m/s).
LOOP_SIZE = NE_STATE_SIZE + 7
RESTING, TOUCHDOWN_SPEED = LOOP_SIZE, LOOP_SIZE + 1
#: A flight ending in a touchdown must have risen this high above the floor (m).
MIN_FLIGHT_HEIGHT_M = 1e-3


def hover_state(position=(0.0, 0.0, 0.0)):
    """A state at rest, level, at ``position`` (m)."""
    return np.concatenate([np.asarray(position, dtype=float), np.zeros(3),
                           [1.0, 0.0, 0.0, 0.0], np.zeros(3)])


class Plant:
    """A simulated vehicle advanced in fixed steps; see the module docstring.

    Ground contact (``config.ground.enabled``): :attr:`on_ground`, :attr:`touchdowns`
    (``[(time_s, vertical speed m/s)]``, every touchdown after a flight higher than
    :data:`MIN_FLIGHT_HEIGHT_M`), :attr:`hard_landings` (those
    faster than ``ground.hard_landing_speed_m_s``) and :attr:`max_penetration_m` (the
    deepest any step ended below the floor: 0 by construction, kept as a check).
    """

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
        self.ground = c.ground.enabled
        self.motors_running = True
        self._rk4 = None
        # Building takes too long for a real-time tick: with a ground both motor states are
        # built now (sharing one RK4 function); without one (the offline experiments) the
        # stopped-motor step is built on the first set_motors(False) (~0.2 s, once).
        self._steps = {True: self._build_step(True)}
        self._step = self._steps[True]
        self._accumulated_steps = {}
        for running in (True, False) if self.ground else (True,):
            for power in range(CHUNK_POWERS):
                self._accumulated(2 ** power, running)
        self.reset(hover_state())

    def _build_step(self, motors_running=True):
        """One plant step as a CasADi function ``(z, command) -> z``.

        ``z`` (20,): state (13), applied wrench (4), the rate loop's I term (3, a fraction
        of the torque bound); with a ground (22,): also the resting flag and the touchdown
        speed (:data:`RESTING`, :data:`TOUCHDOWN_SPEED`). ``command`` (8,): thrust (N),
        rate setpoint (3) rad/s, torque (3) N·m, rate-loop flag (1 = rates).
        ``motors_running`` False: the target wrench is zero and the I term reset.
        """
        v, c = self.vehicle, self.config
        gains = c.rate_loop
        z = ca.SX.sym('z', LOOP_SIZE + (2 if self.ground else 0))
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
        if motors_running:
            wrench = ca.vertcat(ca.fmin(ca.fmax(thrust, v.thrust_min_n), v.thrust_max_n),
                                ca.fmin(ca.fmax(torque, -torque_max), torque_max))
        else:
            wrench, integral_next = ca.DM.zeros(4), ca.DM.zeros(3)
        applied_next = applied + self.motor_alpha * (wrench - applied)

        if self.ground or not motors_running:
            x_next = self._rk4_function()(x, applied_next)
        else:  # exactly the graph of the plant before the ground model
            x_next = rk4_step(self._dynamics, x, applied_next, self.dt)
        r = x_next[6:10]
        x_next = ca.vertcat(x_next[0:6], r / ca.sqrt(ca.sumsqr(r)), x_next[10:13])
        if not self.ground:
            return ca.Function('plant_step', [z, command], [ca.vertcat(x_next, applied_next,
                                                                       integral_next)])
        return self._contact_step(z, command, x_next, applied_next, integral_next,
                                  motors_running)

    def _dynamics(self, state, u):
        """Newton-Euler dynamics with the plant's drag and constant external loads."""
        v, c = self.vehicle, self.config
        return newton_euler_dynamics(state, u, v.mass_kg, self.inertia, v.gravity_m_s2,
                                     force_world=ca.DM(c.external_force_n),
                                     moment_body=ca.DM(c.external_moment_n_m),
                                     drag_body=ca.DM(self.drag))

    def _rk4_function(self):
        """One RK4 step ``(x (13), wrench (4)) -> x`` as a CasADi function (built once)."""
        if self._rk4 is None:
            x, u = ca.SX.sym('x', NE_STATE_SIZE), ca.SX.sym('u', 4)
            self._rk4 = ca.Function('plant_rk4', [x, u], [rk4_step(self._dynamics, x, u,
                                                                   self.dt)])
        return self._rk4

    def _contact_step(self, z, command, x_free, applied_next, integral_next, motors_running):
        """The ground-contact part of the step (the module docstring's contact rules)."""
        v, c = self.vehicle, self.config
        x, resting = z[0:NE_STATE_SIZE], z[RESTING] > 0.5
        floor = c.ground.height_m
        up = rotate(x[6:10], ca.DM([0.0, 0.0, 1.0]))[2]
        lifts = applied_next[0] * up + c.external_force_n[2] > v.mass_kg * v.gravity_m_s2
        crossed = ca.logic_and(ca.logic_not(resting), x_free[2] < floor)
        on_floor = ca.vertcat(x_free[0], x_free[1], floor, ca.DM.zeros(3),
                              level_rotation(x_free[6:10]), ca.DM.zeros(3))
        x_next = ca.if_else(resting, ca.if_else(lifts, x_free, x),
                            ca.if_else(crossed, on_floor, x_free))
        resting_next = ca.if_else(resting, ca.logic_not(lifts), crossed)
        touchdown_speed = ca.if_else(crossed, ca.fmax(-x_free[5], 0.0), 0.0)
        if motors_running:
            integral_next = ca.if_else(resting, z[17:20], integral_next)
        return ca.Function('plant_step', [z, command], [ca.vertcat(
            x_next, applied_next, integral_next, resting_next, touchdown_speed)])

    def _accumulated(self, steps, motors_running=True):
        """``steps`` (a power of two) plant steps in one call: (z, command) -> z (n, steps).

        Built once per chunk size and motor state (building a CasADi function takes
        milliseconds, too long to do inside a real-time tick).
        """
        key = (steps, motors_running)
        function = self._accumulated_steps.get(key)
        if function is None:
            if motors_running not in self._steps:
                self._steps[motors_running] = self._build_step(motors_running)
            function = self._steps[motors_running].mapaccum(steps)
            self._accumulated_steps[key] = function
        return function

    def reset(self, state, time_s=0.0):
        """Set the true state (13,) and clear the loop, motor, contact and measurement history.

        The applied wrench starts at hover thrust (zero with the motors stopped). With a
        ground, a state at or below the floor starts resting on it: on the floor, at rest,
        level at its heading.
        """
        self.state = np.asarray(state, dtype=float).reshape(NE_STATE_SIZE).copy()
        self.time_s = float(time_s)
        thrust = self.vehicle.hover_thrust_n if self.motors_running else 0.0
        self.applied = np.array([thrust, 0.0, 0.0, 0.0])
        self.command_wrench_n = np.array([self.vehicle.hover_thrust_n, 0.0, 0.0, 0.0])
        self.rate_setpoint = None
        self.rate_integral = np.zeros(3)
        self.on_ground = False
        self._flight_peak_m = 0.0  # the current flight's highest point above the floor (m)
        self.touchdowns = []
        self.hard_landings = 0
        self.max_penetration_m = 0.0
        if self.ground and self.state[2] <= self.config.ground.height_m:
            self.state = np.concatenate([self.state[0:2], [self.config.ground.height_m],
                                         np.zeros(3), level_rotation(self.state[6:10]),
                                         np.zeros(3)])
            self.on_ground = True
        latency_steps = int(round(self.config.latency_s / self.dt))
        self.history = collections.deque(maxlen=latency_steps + 1)
        self.history.append((self.time_s, self.state.copy()))

    def continue_from(self, other):
        """Take over another plant's state, time, commands, motors and contact records.

        For a plant rebuilt with new settings mid-run (the sim node's live parameters).
        """
        self.set_motors(other.motors_running)
        self.reset(other.state, other.time_s)
        self.command_wrench_n = other.command_wrench_n.copy()
        self.rate_setpoint = None if other.rate_setpoint is None else other.rate_setpoint.copy()
        self.applied = other.applied.copy()
        self.rate_integral = other.rate_integral.copy()
        self.touchdowns = list(other.touchdowns)
        self.hard_landings = other.hard_landings
        self.max_penetration_m = other.max_penetration_m
        self.on_ground = self.on_ground and other.on_ground

    def set_motors(self, running):
        """Run (True) or stop (False) the motors: stopped, the target wrench is zero.

        A stopped motor spins down through the motor lag; the commands stay stored and act
        again once the motors run.
        """
        self.motors_running = bool(running)

    @property
    def last_touchdown(self):
        """The latest ``(time_s, vertical speed m/s)`` touchdown, or None."""
        return self.touchdowns[-1] if self.touchdowns else None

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
        if self.ground:
            z = np.concatenate([z, [1.0 if self.on_ground else 0.0, 0.0]])
        chunks, remaining = [], steps
        while remaining:
            size = min(2 ** (remaining.bit_length() - 1), 2 ** (CHUNK_POWERS - 1))
            chunk = np.asarray(self._accumulated(size, self.motors_running)(z, command))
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
        if self.ground:
            self._record_contact(trajectory)
        final = trajectory[:, -1]
        self.state = final[0:NE_STATE_SIZE].copy()
        self.applied = final[13:17].copy()
        self.rate_integral = final[17:20].copy()
        self.time_s += steps * self.dt
        return self.state

    def _record_contact(self, trajectory):
        """Touchdowns, hard landings, penetration and resting of an advance's trajectory.

        A touchdown counts after a flight that rose :data:`MIN_FLIGHT_HEIGHT_M` above the
        floor: thrust just above the weight at contact makes hops of micrometres, no flights.
        """
        ground = self.config.ground
        resting = trajectory[RESTING] > 0.5
        height = trajectory[2] - ground.height_m
        before = np.concatenate([[self.on_ground], resting[:-1]])
        start = 0
        for k in np.flatnonzero(resting != before):
            if not resting[k]:  # lift-off: a flight starts
                start, self._flight_peak_m = k, 0.0
                continue
            peak = max(self._flight_peak_m, float(np.max(height[start:k], initial=0.0)))
            self._flight_peak_m = 0.0
            if peak < MIN_FLIGHT_HEIGHT_M:
                continue
            speed = float(trajectory[TOUCHDOWN_SPEED, k])
            self.touchdowns.append((float(self.time_s + (k + 1) * self.dt), speed))
            if speed > ground.hard_landing_speed_m_s:
                self.hard_landings += 1
        if not resting[-1]:
            self._flight_peak_m = max(self._flight_peak_m, float(np.max(height[start:])))
        depth = float(np.max(-height))
        self.max_penetration_m = max(self.max_penetration_m, depth)
        self.on_ground = bool(resting[-1])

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
