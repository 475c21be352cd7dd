"""External force, torque and linear drag from measured states and applied commands.

Method: a discrete **momentum-based disturbance observer** (a first-order filter
of the momentum residual), with a normalized-LMS estimate of a linear drag on top.
Between two measurements ``k-1, k`` (``dt`` apart), with the command applied in between:

- momentum residual (world ENU, N): ``F_raw = m (v_k - v_{k-1}) / dt - f R̄ e_z + m g e_z``
  (``R̄ e_z`` the mean of the two measured thrust axes);
- its prediction: ``F̂ - R_k (D̂ ⊙ v_b)``, ``v_b = R_k* v_k`` the body velocity; the
  prediction error ``e``;
- ``F̂ += α e`` with ``α = 1 - exp(-dt / force_time_constant_s)``;
- ``D̂_i += -β (R_k* e)_i v_b,i / (v_b,i² + 1 m²/s²)``, ``β = 1 - exp(-dt /
  drag_time_constant_s)``, clamped to ``[0, drag_max_n_s_m]`` (body axes);
- torque (body FLU, N·m): ``τ̂ += α_τ (J (ω_k - ω_{k-1}) / dt + ω̄ × J ω̄ - τ_cmd - τ̂)``.

The first filter is the steady-state Kalman filter of the momentum with a random-walk
force, its gain set by one time constant instead of covariances (one number to tune, no
matrix algebra per step). The drag term is there because a force held constant over
the 1.5 s horizon cannot predict drag, which turns with the velocity: measured on the
Lissajous at 4.68 m/s with +78 % drag (seed 0, rates_thrust), even the true drag force
of the current velocity held constant over the horizon leaves 0.041 m RMSE, the true
drag predicted per stage 0.019 m; the constant-force filter alone 0.054-0.073 m
(T = 0.03-0.1 s). Both OCPs take ``(F̂, τ̂, D̂)`` as per-stage parameters, so their
predictions apply the drag to each predicted velocity. Cost: plain Python floats, no
numpy in :meth:`DisturbanceEstimator.update` (a numpy call costs about 1 µs); the
numbers are in docs/results.md (``estimator_cost``).

Failure behaviour (never raises in the control path):

- a non-finite or wrongly sized state or command: the sample is rejected (counted in
  ``rejected``), the estimate held;
- ``hold=True`` (the safe command is active) or the applied thrust at a bound: the
  estimate is held (counted in ``held``); the sample still becomes the previous one;
- a gap longer than ``reset_gap_s`` (or time going backwards): the estimate resets to
  zero (counted in ``resets``);
- the estimate is clamped to ``|F| <= force_limit_weight_fraction · m g`` (norm),
  ``|τ_i| <= torque_limit_fraction · τ_max,i`` and the drag range; a non-finite value
  becomes zero (counted in ``clamps``).
"""

import dataclasses
import math

import numpy as np

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite

#: Samples closer than this (s) carry no usable finite difference: skipped, not rejected.
MIN_DT_S = 1.0e-4
#: Speed (m/s) below which the drag estimate learns slowly (the NLMS regularization).
DRAG_SPEED_M_S = 1.0


@dataclasses.dataclass(frozen=True)
class DisturbanceConfig(ConfigBase):
    """The disturbance estimator (``nmpc.disturbance`` in config/controller.yaml).

    ``enabled: false`` makes the controller predict with zero disturbance, as without
    an estimator (bit for bit). All fields can change at run time; a change of
    ``enabled`` resets the estimate.
    """

    enabled: bool = True
    #: Filter time constants (s) of the force and torque estimates.
    force_time_constant_s: float = 0.2
    torque_time_constant_s: float = 0.2
    #: Learning time constants (s) of the linear drag and the thrust error estimates.
    drag_time_constant_s: float = 0.2
    thrust_time_constant_s: float = 0.1
    #: Clamp of the force estimate's norm, as a fraction of the model's weight m·g
    #: (0.8: Table 3's 7.07 N force on the 1 kg vehicle is 0.72 m·g).
    force_limit_weight_fraction: float = 0.8
    #: Clamp of each torque component, as a fraction of the vehicle's torque bound.
    torque_limit_fraction: float = 0.3
    #: Upper clamp of each drag coefficient (N·s/m, body axes).
    drag_max_n_s_m: float = 2.0
    #: Clamp of the fractional thrust error |c| (the motors give (1 + c) f).
    thrust_error_max: float = 0.5
    #: Estimate the torque / the drag / the thrust error at all (false: stays zero).
    estimate_torque: bool = True
    estimate_drag: bool = True
    estimate_thrust: bool = True
    #: A gap between samples longer than this (s) resets the estimate (the controller
    #: node's warm_start_reset_gap_s default).
    reset_gap_s: float = 0.5

    def validate(self):
        """Positive time constants and gap, clamp fractions in (0, 1]."""
        for name in ('force_time_constant_s', 'torque_time_constant_s',
                     'drag_time_constant_s', 'thrust_time_constant_s', 'reset_gap_s'):
            value = getattr(self, name)
            require_finite(f'disturbance.{name}', value)
            require(0.0 < value <= 100.0, f'disturbance.{name} must be in (0, 100] s, '
                                          f'got {value}')
        for name in ('force_limit_weight_fraction', 'torque_limit_fraction'):
            value = getattr(self, name)
            require_finite(f'disturbance.{name}', value)
            require(0.0 < value <= 1.0, f'disturbance.{name} must be in (0, 1], got {value}')
        require_finite('disturbance.thrust_error_max', self.thrust_error_max)
        require(0.0 <= self.thrust_error_max < 1.0,
                f'disturbance.thrust_error_max must be in [0, 1), got {self.thrust_error_max}')
        require_finite('disturbance.drag_max_n_s_m', self.drag_max_n_s_m)
        require(0.0 <= self.drag_max_n_s_m <= 100.0,
                f'disturbance.drag_max_n_s_m must be in [0, 100], got {self.drag_max_n_s_m}')


def _finite(values, size):
    return len(values) == size and all(math.isfinite(v) for v in values)


def _rotation_rows(x):
    """Rotation matrix rows of the state's quaternion ``x[6:10]`` (scalar-first, unit)."""
    w, a, b, c = x[6], x[7], x[8], x[9]
    return ((1.0 - 2.0 * (b * b + c * c), 2.0 * (a * b - w * c), 2.0 * (a * c + w * b)),
            (2.0 * (a * b + w * c), 1.0 - 2.0 * (a * a + c * c), 2.0 * (b * c - w * a)),
            (2.0 * (a * c - w * b), 2.0 * (b * c + w * a), 1.0 - 2.0 * (a * a + b * b)))


class DisturbanceEstimator:
    """The observer of the module docstring for one vehicle model.

    ``vehicle``: the controller's :class:`~dq_nmpc_ros.vehicles.config.VehicleConfig`
    (the model, not the plant). After :meth:`update`, read :attr:`force_world_n` (3,)
    N world ENU, :attr:`torque_body_n_m` (3,) N·m body FLU, :attr:`drag_n_s_m` (3,)
    N·s/m body axes, or :meth:`parameters` (9,) in that order.
    """

    def __init__(self, config, vehicle):
        self.vehicle = vehicle
        self.mass = float(vehicle.mass_kg)
        self.weight = self.mass * float(vehicle.gravity_m_s2)
        self.inertia = [[float(v) for v in row] for row in np.asarray(vehicle.inertia_matrix)]
        self.thrust_bounds = (float(vehicle.thrust_min_n), float(vehicle.thrust_max_n))
        self.torque_max = [float(v) for v in vehicle.torque_max_n_m]
        self.rejected = self.held = self.resets = self.clamps = 0
        self.set_config(config)
        self.reset()

    def set_config(self, config):
        """Take new gains and clamps (no reset; the controller resets on ``enabled``)."""
        self.config = config
        self.force_limit = config.force_limit_weight_fraction * self.weight
        self.torque_limit = [config.torque_limit_fraction * t for t in self.torque_max]

    def reset(self):
        """Zero estimate, no previous sample (counters are kept)."""
        self._force = [0.0, 0.0, 0.0]
        self._torque = [0.0, 0.0, 0.0]
        self._drag = [0.0, 0.0, 0.0]
        self._thrust_error = 0.0
        self._previous = None

    @property
    def force_world_n(self):
        """Force estimate (3,) N, world ENU (without the drag part)."""
        return np.array(self._force)

    @property
    def torque_body_n_m(self):
        """Torque estimate (3,) N·m, body FLU."""
        return np.array(self._torque)

    @property
    def drag_n_s_m(self):
        """Linear drag estimate (3,) N·s/m, body axes."""
        return np.array(self._drag)

    @property
    def thrust_error(self):
        """Fractional thrust error estimate ĉ: the motors give ``(1 + ĉ) f``."""
        return self._thrust_error

    def parameters(self):
        """``(F̂, τ̂, D̂, ĉ)`` (10,): the OCP's disturbance parameters."""
        return np.array(self._force + self._torque + self._drag + [self._thrust_error])

    def update(self, time_s, state, thrust_n, torque_n_m, hold=False):
        """Take the measured state (13,) at ``time_s`` (s) and the command applied since.

        ``state``: ``(p, v, r, ω)`` world ENU / body FLU (a sequence of floats);
        ``thrust_n`` (N) and ``torque_n_m`` (3,) N·m: the command applied since the
        previous sample (None on the first). Returns True if the estimate moved.
        """
        try:
            t = float(time_s)
            x = [float(v) for v in state]
            f = float(thrust_n) if thrust_n is not None else 0.0
            tau = [float(v) for v in torque_n_m] if torque_n_m is not None else [0.0] * 3
        except (TypeError, ValueError):
            self.rejected += 1
            return False
        if not (math.isfinite(t) and math.isfinite(f) and _finite(x, 13) and _finite(tau, 3)):
            self.rejected += 1
            return False
        previous, self._previous = self._previous, (t, x)
        if previous is None or thrust_n is None:
            return False
        dt = t - previous[0]
        if dt > self.config.reset_gap_s or dt < 0.0:
            self.resets += 1
            self.reset()
            self._previous = (t, x)
            return False
        if dt < MIN_DT_S:
            self._previous = previous
            return False
        low, high = self.thrust_bounds
        if hold or f <= low or f >= high:
            self.held += 1
            return False
        self._update_force(previous[1], x, f, dt)
        if self.config.estimate_torque:
            self._update_torque(previous[1], x, tau, dt)
        return True

    def _update_force(self, x0, x1, thrust, dt):
        rows0, rows = _rotation_rows(x0), _rotation_rows(x1)
        v = x1[3:6]
        # Body velocity R* v and the predicted drag force R (-D̂ ⊙ v_b), world.
        v_body = [rows[0][i] * v[0] + rows[1][i] * v[1] + rows[2][i] * v[2] for i in range(3)]
        drag_body = [-d * vb for d, vb in zip(self._drag, v_body)]
        drag_body[2] += self._thrust_error * thrust  # the thrust error acts along body z
        scale = self.mass / dt
        force = self._force
        error = []
        for i in range(3):
            raw = (scale * (x1[3 + i] - x0[3 + i])
                   - 0.5 * thrust * (rows0[i][2] + rows[i][2]))
            if i == 2:
                raw += self.weight
            predicted = force[i] + (rows[i][0] * drag_body[0] + rows[i][1] * drag_body[1]
                                    + rows[i][2] * drag_body[2])
            error.append(raw - predicted)
        alpha = 1.0 - math.exp(-dt / self.config.force_time_constant_s)
        for i in range(3):
            force[i] += alpha * error[i]
        norm = math.sqrt(force[0] ** 2 + force[1] ** 2 + force[2] ** 2)
        if not norm <= self.force_limit:  # also NaN/inf (from absurd but finite inputs)
            self.clamps += 1
            shrink = self.force_limit / norm if math.isfinite(norm) else 0.0
            self._force = [value * shrink for value in force]
        if self.config.estimate_drag:
            self._update_drag(rows, error, v_body, dt)
        if self.config.estimate_thrust:
            self._update_thrust(rows, error, thrust, dt)

    def _update_thrust(self, rows, error, thrust, dt):
        beta = 1.0 - math.exp(-dt / self.config.thrust_time_constant_s)
        along = rows[0][2] * error[0] + rows[1][2] * error[1] + rows[2][2] * error[2]
        value = self._thrust_error + beta * along * thrust / (thrust * thrust + self.weight ** 2)
        high = self.config.thrust_error_max
        if not abs(value) <= high:
            self.clamps += 1
            value = math.copysign(high, value) if math.isfinite(value) else 0.0
        self._thrust_error = value

    def _update_drag(self, rows, error, v_body, dt):
        beta = 1.0 - math.exp(-dt / self.config.drag_time_constant_s)
        high = self.config.drag_max_n_s_m
        for i in range(3):
            error_body = rows[0][i] * error[0] + rows[1][i] * error[1] + rows[2][i] * error[2]
            vb = v_body[i]
            value = self._drag[i] - beta * error_body * vb / (vb * vb + DRAG_SPEED_M_S ** 2)
            if not value <= high:  # the upper clamp or NaN (0 is the physical lower end)
                self.clamps += 1
                value = high if math.isfinite(value) else 0.0
            value = max(value, 0.0)
            self._drag[i] = value

    def _update_torque(self, x0, x1, torque, dt):
        j = self.inertia
        w = [0.5 * (x0[10 + i] + x1[10 + i]) for i in range(3)]
        jw = [j[i][0] * w[0] + j[i][1] * w[1] + j[i][2] * w[2] for i in range(3)]
        gyro = (w[1] * jw[2] - w[2] * jw[1], w[2] * jw[0] - w[0] * jw[2],
                w[0] * jw[1] - w[1] * jw[0])
        rate = [(x1[10 + i] - x0[10 + i]) / dt for i in range(3)]
        alpha = 1.0 - math.exp(-dt / self.config.torque_time_constant_s)
        estimate = self._torque
        clamped = False
        for i in range(3):
            raw = (j[i][0] * rate[0] + j[i][1] * rate[1] + j[i][2] * rate[2] + gyro[i]
                   - torque[i])
            value = estimate[i] + alpha * (raw - estimate[i])
            limit = self.torque_limit[i]
            if not abs(value) <= limit:
                clamped = True
                value = math.copysign(limit, value) if not math.isnan(value) else 0.0
            estimate[i] = value
        self.clamps += clamped

    def counters(self):
        """``{'rejected', 'held', 'resets', 'clamps'}``: counts since construction."""
        return {'rejected': self.rejected, 'held': self.held, 'resets': self.resets,
                'clamps': self.clamps}
