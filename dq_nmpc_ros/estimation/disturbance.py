"""External force, torque, linear drag and thrust error from measured states and commands.

Method: a discrete **momentum-based disturbance observer** (a first-order filter of the
momentum residual), with normalized-LMS estimates of a linear drag and a thrust error on
top. Between two measurements ``k-1, k`` (``dt`` apart), with the command applied between:

- momentum residual (world ENU, N): ``F_raw = m (v_k - v_{k-1}) / dt - f R̄ e_z + m g e_z``
  (``R̄ e_z`` the mean of the two measured thrust axes);
- its prediction ``F̂ + R_k (-D̂ ⊙ v_b + ĉ f e_z)``, ``v_b = R_k* v_k`` the body velocity;
  the prediction error ``e``;
- ``F̂ += α e`` with ``α = dt / (force_time_constant_s + dt)`` (a first-order filter);
- ``D̂_i += -β (R_k* e)_i v_b,i / (v_b,i² + 1 m²/s²)``, ``β = dt / (drag_time_constant_s +
  dt)``, clamped to ``[0, drag_max_n_s_m]`` (body axes);
- ``ĉ += β_c (R_k e_z · e) f / (f² + (m g)²)``, clamped to ``±thrust_error_max``;
- torque (body FLU, N·m), ``input_mode`` 'wrench' only:
  ``τ̂ += α_τ (J (ω_k - ω_{k-1}) / dt + ω̄ × J ω̄ - τ_cmd - τ̂)``;
- rate-tracking bias (body FLU, rad/s), ``input_mode`` 'rates_thrust' only (the torque
  estimate stays zero): ``b̂ += α_b (ω_k - ω_sp - b̂)``, ``ω_sp`` the rate setpoint sent
  over the period, ``α_b = dt / (rate_bias_time_constant_s + dt)``; the controller sends
  its planned rates minus ``b̂`` shrunk by ``rate_bias_deadband_rad_s`` per axis.
  ``ω_sp`` already holds the previous ``-b̂``, so ``b̂`` is a direct (low-passed)
  measurement of the rate loop's offset, not an integrator.

Why: the first filter is the steady-state Kalman filter of the momentum with a
random-walk force, its gain set by one time constant instead of covariances (one number
to tune, no matrix algebra per step; a 7-state Kalman filter costs more than the 20 µs
budget in Python). Measured on the Lissajous at 4.68 m/s (seed 0, rates_thrust, DQ):

- a force held constant over the 1.5 s horizon cannot predict drag, which turns with the
  velocity: with +78 % drag, even the true drag of the current velocity held constant
  leaves 0.041 m RMSE (the true drag per stage: 0.019 m); the force filter alone
  0.054-0.073 m (T = 0.03-0.1 s); with the drag term 0.029 m;
- +20 % mass is a thrust shortfall proportional to the thrust: the force filter alone
  0.030-0.047 m, with the thrust error 0.024 m;
- the parallel filters split a constant force and a thrust error (or drag) with a bias
  when the thrust (velocity) varies little; the sum, which the prediction uses, is right;
- the cost's reference must be made consistent with the force (controllers/offset_free.py):
  with the force predicted but the flatness reference's thrust and tilt kept, a 7.07 N
  force still leaves 0.062 m, with the adjusted reference 0.017-0.029 m;
- in ``rates_thrust`` mode a torque estimate has no effect on the commanded rates (the
  autopilot's rate loop applies the torque, not the OCP's ``τ``): computed from the OCP's
  ``τ`` as if applied, it wound up to its clamp under a constant moment (0.17 N·m for
  0.02 N·m) and the moment row stayed at 0.037 m; it is right in ``wrench`` mode (0.0142
  of 0.0141 N·m, 0.0089 m). What the moment leaves in that mode is an offset of the rate
  loop, ``M / (J kp)`` for a P-only loop, until its (bounded) I term catches up. The
  rate-tracking bias removes it: Table 3's moment (0.01414, 0.01414, 0) N·m, Lissajous,
  seed 0, DQ, estimator on, with the PX4-convention rate loop of simulation/plant.py:
  0.0226 m without the bias; with it (no deadband) 0.0157 / 0.0131 / 0.0107 m for
  T_b = 0.1 / 0.3 / 1.0 s, and the ideal row 0.0157 / 0.0129 / 0.0090 m (0.0087
  without): the setpoint sent leads the state (node 1 of the prediction) and the loop
  lags, so a short T_b also learns that periodic lead-lag, which averages out over a
  Lissajous period only with a long one. Even at T_b = 1 s it leaves ±0.03 rad/s (std,
  x axis) without any moment and costs the drag/force rows 0.0013/0.0004 m (2 seeds).
  The deadband (0.05 rad/s) feeds forward only a real offset, and T_b = 2 s keeps the
  aggressive Lissajous (13.7 m/s) at 0.1272 m (0.1274 without the bias; 0.1281 with
  T_b = 1 s): the drag, force, mass and ideal rows then equal those without the bias
  (0.0288, 0.0297, 0.0242, 0.0086 m, 2 seeds), the moment row 0.0147 m (0.0126 with
  T_b = 1 s).
  Hovering with a P-only rate loop and (0.01, -0.01, 0) N·m: 0.032 m -> 0.002 m without
  a deadband (T_b = 1 s, after 4 s; the bias 0.128/-0.246 rad/s for M / (J kp) =
  0.131/-0.250 rad/s), 0.009 m with it (T_b = 2 s, after 8 s; the deadband's 0.05
  rad/s is left to the feedback).

Cost: plain Python floats, no numpy in :meth:`DisturbanceEstimator.update` (a numpy call
costs about 1 µs): 12-17 µs per update on this 2-core Xeon under load (``solve-time``
reports it as ``estimator_us``). In ``rates_thrust`` mode the rate bias (unrolled; no
array while inside the deadband) replaces the torque filter: ``update`` + ``parameters``
+ the bias 5.6 µs vs 10.4 µs before (timeit, best of 5); ``solve-time`` p50 19.6-20.6
µs vs 20.3-21.1 µs before (back to back, loaded).

Failure behaviour (never raises in the control path):

- a non-finite or wrongly sized state or command: the sample is rejected (counted in
  ``rejected``), the estimate held;
- ``hold=True`` (the safe command is active) or the applied thrust at a bound: the
  estimate is held (counted in ``held``); the sample still becomes the previous one;
- a gap longer than ``reset_gap_s`` (or time going backwards): the estimate resets to
  zero (counted in ``resets``);
- the estimate is clamped to ``|F| <= force_limit_weight_fraction · m g`` (norm),
  ``|τ_i| <= torque_limit_fraction · τ_max,i``, ``|b_i| <= rate_bias_max_rad_s`` and the
  drag range; a non-finite value becomes zero (counted in ``clamps``).
"""

import dataclasses
import math

import numpy as np

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite
from dq_nmpc_ros.simulation.config import INPUT_MODES

#: Samples closer than this (s) carry no usable finite difference: skipped, not rejected.
MIN_DT_S = 1.0e-4
#: The fed-forward rate bias inside the deadband (read-only: shared).
ZERO_RATES = np.zeros(3)
ZERO_RATES.flags.writeable = False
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
    #: What the vehicle applies: 'rates_thrust' (body rates through the autopilot's rate
    #: loop: the torque estimate is replaced by the rate-tracking bias) or 'wrench'.
    input_mode: str = 'rates_thrust'
    #: Low-pass time constant (s) and clamp (rad/s, each axis) of the rate-tracking bias.
    rate_bias_time_constant_s: float = 2.0
    rate_bias_max_rad_s: float = 1.0
    #: Only the bias beyond this (rad/s, each axis) is fed forward (the rate loop's
    #: lead/lag on a fast trajectory leaves about ±0.03 rad/s in the low-passed error).
    rate_bias_deadband_rad_s: float = 0.05

    def validate(self):
        """Positive time constants and gap, clamp fractions in (0, 1]."""
        require(self.input_mode in INPUT_MODES,
                f'disturbance.input_mode must be one of {INPUT_MODES}, got {self.input_mode!r}')
        for name in ('force_time_constant_s', 'torque_time_constant_s',
                     'drag_time_constant_s', 'thrust_time_constant_s', 'reset_gap_s',
                     'rate_bias_time_constant_s'):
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
        require_finite('disturbance.rate_bias_max_rad_s', self.rate_bias_max_rad_s)
        require(0.0 <= self.rate_bias_max_rad_s <= 10.0,
                f'disturbance.rate_bias_max_rad_s must be in [0, 10], got '
                f'{self.rate_bias_max_rad_s}')
        require_finite('disturbance.rate_bias_deadband_rad_s', self.rate_bias_deadband_rad_s)
        require(0.0 <= self.rate_bias_deadband_rad_s <= 1.0,
                f'disturbance.rate_bias_deadband_rad_s must be in [0, 1], got '
                f'{self.rate_bias_deadband_rad_s}')
        require_finite('disturbance.drag_max_n_s_m', self.drag_max_n_s_m)
        require(0.0 <= self.drag_max_n_s_m <= 100.0,
                f'disturbance.drag_max_n_s_m must be in [0, 100], got {self.drag_max_n_s_m}')


def _triple(values):
    """A (3,) sequence (or None: zeros) as a list of floats."""
    if values is None:
        return [0.0, 0.0, 0.0]
    return values.tolist() if hasattr(values, 'tolist') else [float(v) for v in values]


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
        self.reset()
        self.set_config(config)

    def set_config(self, config):
        """Take new gains and clamps (no reset; the controller resets on ``enabled``)."""
        self.config = config
        self.force_limit = config.force_limit_weight_fraction * self.weight
        self.torque_limit = [config.torque_limit_fraction * t for t in self.torque_max]
        self._feed_rate_bias()

    def reset(self):
        """Zero estimate, no previous sample (counters are kept)."""
        self._force = [0.0, 0.0, 0.0]
        self._torque = [0.0, 0.0, 0.0]
        self._drag = [0.0, 0.0, 0.0]
        self._thrust_error = 0.0
        self._rate_bias = [0.0, 0.0, 0.0]
        self._rate_bias_fed = ZERO_RATES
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

    @property
    def rate_bias_rad_s(self):
        """Rate-tracking bias to feed forward (3,) rad/s, body FLU.

        The low-passed measured minus commanded body rates, shrunk towards zero by
        ``rate_bias_deadband_rad_s`` per axis. Zero unless ``input_mode`` is
        'rates_thrust'; the controller sends its planned rates minus it.
        """
        return self._rate_bias_fed.copy()

    def parameters(self):
        """``(F̂, τ̂, D̂, ĉ)`` (10,): the OCP's disturbance parameters."""
        return np.array(self._force + self._torque + self._drag + [self._thrust_error])

    def update(self, time_s, state, thrust_n, torque_n_m, hold=False, rates_rad_s=None):
        """Take the measured state (13,) at ``time_s`` (s) and the command applied since.

        ``state``: ``(p, v, r, ω)`` world ENU / body FLU (a numpy array or sequence);
        ``thrust_n`` (N), ``torque_n_m`` (3,) N·m and ``rates_rad_s`` (3,) rad/s body FLU
        (the rate setpoint sent, None: no bias update): the command applied since the
        previous sample (None on the first). Returns True if the estimate moved.
        """
        try:
            t = float(time_s)
            x = state.tolist() if hasattr(state, 'tolist') else [float(v) for v in state]
            f = float(thrust_n) if thrust_n is not None else 0.0
            # Only the part of the command this input mode applies is used (and checked).
            rates_mode = self.config.input_mode == 'rates_thrust'
            applied = _triple(rates_rad_s if rates_mode else torque_n_m)
            # One sum: non-finite if any entry is (or if huge entries overflow: also refused).
            finite = (len(x) == 13 and len(applied) == 3
                      and math.isfinite(t + f + sum(x) + sum(applied)))
        except (TypeError, ValueError):
            finite = False
        if not finite:
            self.rejected += 1
            return False
        previous = self._previous
        self._previous = (t, x, _rotation_rows(x))
        if previous is None or thrust_n is None:
            return False
        dt = t - previous[0]
        if dt > self.config.reset_gap_s or dt < 0.0:
            self.resets += 1
            current = self._previous
            self.reset()
            self._previous = current
            return False
        if dt < MIN_DT_S:
            self._previous = previous
            return False
        low, high = self.thrust_bounds
        if hold or f <= low or f >= high:
            self.held += 1
            return False
        self._update_force(previous, self._previous, f, dt)
        if rates_mode:
            if rates_rad_s is not None:
                self._update_rate_bias(x, applied, dt)
        elif self.config.estimate_torque:
            self._update_torque(previous[1], x, applied, dt)
        return True

    def _update_rate_bias(self, x, rates, dt):
        # The rate loop's tracking offset over the last period, low-passed: it does not
        # depend on the bias already subtracted from the setpoint (a direct estimate).
        # Unrolled: this runs every control step (a loop over zip costs microseconds here).
        config = self.config
        alpha = dt / (config.rate_bias_time_constant_s + dt)
        bx, by, bz = self._rate_bias
        bx += alpha * (x[10] - rates[0] - bx)
        by += alpha * (x[11] - rates[1] - by)
        bz += alpha * (x[12] - rates[2] - bz)
        limit = config.rate_bias_max_rad_s
        if not (abs(bx) <= limit and abs(by) <= limit and abs(bz) <= limit):
            bx, by, bz = self._filtered((bx, by, bz), (bx, by, bz), 0.0, (limit,) * 3)
        self._rate_bias = [bx, by, bz]
        self._feed_rate_bias()

    def _feed_rate_bias(self):
        """The bias beyond the deadband, as fed forward."""
        dead = self.config.rate_bias_deadband_rad_s
        bx, by, bz = self._rate_bias
        if abs(bx) <= dead and abs(by) <= dead and abs(bz) <= dead:
            self._rate_bias_fed = ZERO_RATES  # the usual case without a moment: no array
        else:
            self._rate_bias_fed = np.array([math.copysign(max(abs(b) - dead, 0.0), b)
                                            for b in (bx, by, bz)])

    def _filtered(self, values, targets, alpha, limits):
        """First-order filter of ``values`` towards ``targets``, clamped to ``±limits``."""
        estimate = []
        clamped = False
        for value, target, limit in zip(values, targets, limits):
            value += alpha * (target - value)
            if not abs(value) <= limit:
                clamped = True
                value = math.copysign(limit, value) if not math.isnan(value) else 0.0
            estimate.append(value)
        self.clamps += clamped
        return estimate

    def _update_force(self, sample0, sample1, thrust, dt):
        _, x0, r0 = sample0
        _, x1, r = sample1
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
        vx, vy, vz = x1[3], x1[4], x1[5]
        # Body velocity R* v; the predicted drag and thrust-error force R (-D̂ ⊙ v_b + ĉ f e_z).
        bx = r00 * vx + r10 * vy + r20 * vz
        by = r01 * vx + r11 * vy + r21 * vz
        bz = r02 * vx + r12 * vy + r22 * vz
        d = self._drag
        c = self._thrust_error
        lx, ly, lz = -d[0] * bx, -d[1] * by, -d[2] * bz + c * thrust
        scale = self.mass / dt
        half = 0.5 * thrust
        force = self._force
        ex = (scale * (vx - x0[3]) - half * (r0[0][2] + r02)
              - force[0] - (r00 * lx + r01 * ly + r02 * lz))
        ey = (scale * (vy - x0[4]) - half * (r0[1][2] + r12)
              - force[1] - (r10 * lx + r11 * ly + r12 * lz))
        ez = (scale * (vz - x0[5]) - half * (r0[2][2] + r22) + self.weight
              - force[2] - (r20 * lx + r21 * ly + r22 * lz))
        config = self.config
        alpha = dt / (config.force_time_constant_s + dt)
        fx, fy, fz = force[0] + alpha * ex, force[1] + alpha * ey, force[2] + alpha * ez
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if not norm <= self.force_limit:  # also NaN/inf (from absurd but finite inputs)
            self.clamps += 1
            shrink = self.force_limit / norm if math.isfinite(norm) else 0.0
            fx, fy, fz = fx * shrink, fy * shrink, fz * shrink
        self._force = [fx, fy, fz]
        if config.estimate_drag:
            # NLMS per body axis on the prediction error in body axes.
            beta = dt / (config.drag_time_constant_s + dt)
            high = config.drag_max_n_s_m
            speed2 = DRAG_SPEED_M_S * DRAG_SPEED_M_S
            drag = []
            for value, error, vb in ((d[0], r00 * ex + r10 * ey + r20 * ez, bx),
                                     (d[1], r01 * ex + r11 * ey + r21 * ez, by),
                                     (d[2], r02 * ex + r12 * ey + r22 * ez, bz)):
                value -= beta * error * vb / (vb * vb + speed2)
                if not value <= high:  # the upper clamp or NaN (0 is the physical lower end)
                    self.clamps += 1
                    value = high if math.isfinite(value) else 0.0
                drag.append(value if value > 0.0 else 0.0)
            self._drag = drag
        if config.estimate_thrust:
            beta = dt / (config.thrust_time_constant_s + dt)
            along = r02 * ex + r12 * ey + r22 * ez
            value = c + beta * along * thrust / (thrust * thrust + self.weight * self.weight)
            high = config.thrust_error_max
            if not abs(value) <= high:
                self.clamps += 1
                value = math.copysign(high, value) if math.isfinite(value) else 0.0
            self._thrust_error = value

    def _update_torque(self, x0, x1, torque, dt):
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self.inertia
        wx, wy, wz = 0.5 * (x0[10] + x1[10]), 0.5 * (x0[11] + x1[11]), 0.5 * (x0[12] + x1[12])
        jx = j00 * wx + j01 * wy + j02 * wz
        jy = j10 * wx + j11 * wy + j12 * wz
        jz = j20 * wx + j21 * wy + j22 * wz
        ax, ay, az = (x1[10] - x0[10]) / dt, (x1[11] - x0[11]) / dt, (x1[12] - x0[12]) / dt
        raw = (j00 * ax + j01 * ay + j02 * az + wy * jz - wz * jy - torque[0],
               j10 * ax + j11 * ay + j12 * az + wz * jx - wx * jz - torque[1],
               j20 * ax + j21 * ay + j22 * az + wx * jy - wy * jx - torque[2])
        alpha = dt / (self.config.torque_time_constant_s + dt)
        self._torque = self._filtered(self._torque, raw, alpha, self.torque_limit)

    def counters(self):
        """``{'rejected', 'held', 'resets', 'clamps'}``: counts since construction."""
        return {'rejected': self.rejected, 'held': self.held, 'resets': self.resets,
                'clamps': self.clamps}
