"""The NMPC controller: measured state and reference in, a bounded command out.

``NmpcController.step`` never raises on bad numbers. Its policy, per call:

1. An invalid state (wrong shape, NaN/inf, quaternion norm off by more than
   ``QUATERNION_NORM_TOLERANCE``) is not solved: status ``invalid_state`` and the
   fallback command below.
2. Otherwise the iterate is warm-started (shifted by the elapsed time), the
   measured state becomes the initial-state constraint, and, with
   ``sqp_mode: rti``, one RTI step runs, or up to ``recovery_sqp_iterations``
   SQP iterations at start-up (from :meth:`NmpcController.interpolated_guess`) and
   when the pose error is large (``start_sqp_*``); with ``large_error_hessian``
   exact_cost (DQ-NMPC's default) these iterations and RTI steps take the cost's exact
   Hessian while the pose error exceeds ``exact_cost_*``, Gauss-Newton's otherwise; with
   ``sqp_mode: sqp``, a full SQP with the line search to ``sqp_tol`` or
   ``sqp_max_iter`` iterations. Statuses ``ok``, ``max_iter`` and
   ``line_search_failed`` come from successful QPs: the command uses the iterate.
3. A failed QP or non-finite step keeps the previous solution (shifted, or the
   last good iterate of this solve) and commands from it (status ``qp_failed`` /
   ``nonfinite``). After
   ``max_consecutive_failures`` in a row the command becomes the safe
   hover/level command (``safe=True``) until a solve succeeds again.

Commands: thrust (N) and torque (N·m) at node 0; body rates (rad/s, FLU) of the
prediction at node 1, as rate-MPC stacks send PX4; all clipped to the bounds.
Why node 1 for the rates: the input is held over the first interval, so the
prediction's node-0 rate is the measured one (the initial-state constraint) and
commanding it would ask for no change; node 1 is the rate the planned torque
reaches one interval (75 ms) later, which a rate loop tracks with its own lag.
Thrust acts on the body at once, so it is taken at node 0, where it is planned.
(The DQ-NMPC authors' code and uzh-rpg's data_driven_mpc do the same.)

Disturbance (``config.disturbance``): with ``enabled``, each step first feeds the
measured state and the previous command (the one applied since) to a
:class:`~dq_nmpc_ros.estimation.disturbance.DisturbanceEstimator` (held while the safe
command is active), and both OCPs predict with its bounded estimate, constant over the
horizon. Disabled, the OCP's disturbance parameters stay zero: the solves are those of
a controller without an estimator. Steps without ``time_s`` do not update the estimate;
steps with ``estimate_disturbance=False`` hold it (the controller node, before takeoff).
With ``disturbance.input_mode`` 'rates_thrust' the torque estimate stays zero (the
autopilot's rate loop, not the OCP's torque, acts) and the commanded body rates are the
prediction's minus the estimator's rate-tracking bias (the offset a moment leaves in the
rate loop), so the vehicle turns at the rates the OCP planned.
"""

import dataclasses
import math
import time

import casadi as ca
import numpy as np

from dq_nmpc_ros.algebra.quaternion import angle_between
from dq_nmpc_ros.algebra.validation import QUATERNION_NORM_TOLERANCE, finite_vector_or_none
from dq_nmpc_ros.controllers.config import REBUILD_FIELDS
from dq_nmpc_ros.controllers.fastcall import BufferedFunction
from dq_nmpc_ros.controllers.ocp import interpolated_states, make_ocp
from dq_nmpc_ros.controllers.ocp_definition import REFERENCE_SIZE
from dq_nmpc_ros.controllers.safe_command import level_command
from dq_nmpc_ros.controllers.sqp import USABLE_STATUSES, SolveStats, SqpSolver
from dq_nmpc_ros.estimation.disturbance import DisturbanceEstimator
from dq_nmpc_ros.vehicles.dynamics import DISTURBANCE_SIZE, NE_STATE_SIZE

STATUS_INVALID_STATE = 'invalid_state'
STATUS_INVALID_REFERENCE = 'invalid_reference'


@dataclasses.dataclass
class ControlCommand:
    """One control output."""

    status: str
    thrust_n: float
    torque_n_m: np.ndarray
    body_rates_rad_s: np.ndarray
    collective_acceleration_m_s2: float
    #: True when this is the safe hover/level command rather than an NMPC solution.
    safe: bool
    stats: SolveStats
    #: Predicted Newton-Euler states (N+1, 13) of the solution the command came from.
    predicted_states: np.ndarray = None
    #: The disturbance estimate the solve used: force (3,) N world ENU, torque (3,) N·m body,
    #: linear drag (3,) N·s/m body axes.
    disturbance_force_n: np.ndarray = None
    disturbance_torque_n_m: np.ndarray = None
    disturbance_drag_n_s_m: np.ndarray = None
    #: The rate-tracking bias (3,) rad/s body FLU subtracted from ``body_rates_rad_s``
    #: (zeros in the safe command, which sends its levelling rates as they are).
    rate_bias_rad_s: np.ndarray = None


def _advance(rows, steps):
    """Rows (K, n) sampled on a uniform grid, resampled ``steps`` (a float >= 0) grid steps later.

    Linear interpolation; past the last row it is held.
    """
    last = len(rows) - 1
    index = np.arange(last + 1)
    query = np.minimum(index + steps, last)
    if steps < 1.0:  # the usual case, less than a stage: each row moves towards the next
        lower, upper = rows, np.concatenate([rows[1:], rows[last:]])
        fraction = query - index
    else:
        floor = query.astype(int)  # query >= 0: truncation is the floor
        lower, upper = rows[floor], rows[np.minimum(floor + 1, last)]
        fraction = query - floor
    return lower + fraction[:, None] * (upper - lower)


class NmpcController:
    """DQ-NMPC or the baseline, by ``config.controller_type``, on an SQP-RTI solver."""

    def __init__(self, config, vehicle, compile_code=None, arena=None):
        self.config = config
        self.vehicle = vehicle
        #: The :class:`~dq_nmpc_ros.mission.arena.Arena` the prediction stays in (soft
        #: position constraints on nodes 1..N), or None. Fixed: a new arena needs a new
        #: controller. ValueError on a QP back end other than the direct HPIPM binding.
        self.arena = arena
        self.ocp = make_ocp(config, vehicle, arena=arena)
        self.solver = SqpSolver(self.ocp, compile_code=compile_code)
        self.N = config.horizon_steps
        self.stage_times_s = np.arange(self.N + 1) * config.step_s
        x_ne = ca.SX.sym('x_ne', NE_STATE_SIZE)
        x = ca.SX.sym('x', self.ocp.nx)
        self._from_ne = BufferedFunction(
            ca.Function('from_ne', [x_ne], [self.ocp.from_ne_state(x_ne)]), rebind_results=False)
        self._to_ne = BufferedFunction(
            ca.Function('to_ne', [x], [self.ocp.to_ne_state(x)]).map(self.N + 1),
            rebind_results=False)
        self.lbu, self.ubu = self.ocp.input_bounds()
        self.rate_limit = np.asarray(vehicle.body_rate_max_rad_s)
        self.estimator = DisturbanceEstimator(config.disturbance, vehicle)
        # Per-stage disturbance parameters (10, N) of the OCP, column-major: a row per stage.
        self._disturbance = self.solver.lin_call.inputs['disturbance'].reshape(
            self.N, DISTURBANCE_SIZE)
        self._estimate = np.zeros(DISTURBANCE_SIZE)
        self._rate_bias = np.zeros(3)
        self._estimator_ms = 0.0
        self.reset()

    def reset(self):
        """Forget the warm start and the failure count (the next step starts with SQP)."""
        self.solver.w = None
        self.failures = 0
        self.last_time_s = None
        self.last_command = None
        self.reset_disturbance()

    def reset_disturbance(self):
        """Zero the disturbance estimate and the OCP's disturbance parameters."""
        self.estimator.reset()
        self._disturbance[:] = 0.0
        self._estimate = np.zeros(DISTURBANCE_SIZE)
        self._rate_bias = np.zeros(3)

    def update_config(self, config):
        """Take new weights/bounds-free settings live; ValueError if a rebuild is needed."""
        for name in REBUILD_FIELDS:
            if getattr(config, name) != getattr(self.config, name):
                raise ValueError(f'{name} cannot change at run time (it needs a rebuild): '
                                 f'{getattr(self.config, name)!r} -> {getattr(config, name)!r}')
        self.solver.set_weights(config)
        self.solver.config = config
        self.estimator.set_config(config.disturbance)
        old, new = self.config.disturbance, config.disturbance
        enabled_changed = (new.enabled, new.input_mode) != (old.enabled, old.input_mode)
        self.config = config
        if enabled_changed:
            self.reset_disturbance()

    # --- the control step -----------------------------------------------------------------
    def step(self, x_ne, refs, time_s=None, predict=True, estimate_disturbance=True):
        """Solve for the command.

        ``x_ne`` (13,): measured ``(p, v, r, ω)``, world ENU / body FLU.
        ``refs`` (N+1, 17): stage references at ``time_s + stage_times_s``
        (see :func:`~.ocp.pack_reference`). ``time_s``: the state's time, used to
        shift the warm start; None means no shift. ``predict``: fill the command's
        ``predicted_states`` (False saves the conversion; :meth:`predicted_states` gives them
        until the next step). ``estimate_disturbance``: False freezes the estimate (the
        estimator takes the sample with ``hold=True``: the estimate is held, the sample
        becomes the previous one); the solve predicts with the held estimate.
        """
        x_ne = self._valid_state(x_ne)
        refs = self._valid_reference(refs)
        if x_ne is None or refs is None:
            status = STATUS_INVALID_STATE if x_ne is None else STATUS_INVALID_REFERENCE
            if self.solver.w is not None:
                self._shift(time_s)
                self.last_time_s = time_s if time_s is not None else self.last_time_s
            return self._fallback(SolveStats(status=status), x_ne, predict)
        if self.config.disturbance.enabled:
            started = time.perf_counter()
            self._update_disturbance(x_ne, time_s, hold=not estimate_disturbance)
            self._estimator_ms = (time.perf_counter() - started) * 1e3
        x0 = self.to_ocp_state(x_ne)
        solver = self.solver
        config = self.config
        recovery = solver.w is None  # start-up or a large error: SQP iterations, not RTI
        errors = None  # x_ne's distance (m) and angle (rad) from refs[0]'s pose, once
        if recovery:
            solver.initialize(x0, states=self.interpolated_guess(x_ne, refs))
        else:
            self._shift(time_s)
            x0 = self.ocp.align_sign(x0, solver.w[:self.ocp.nx])
            errors = self._pose_errors(x_ne, refs[0])
            recovery = (errors[0] > config.start_sqp_position_m
                        or errors[1] > config.start_sqp_angle_rad)
        self.last_time_s = time_s
        if config.sqp_mode == 'sqp':
            stats = solver.solve(x0, refs.T, max_iterations=config.sqp_max_iter,
                                 tolerance=config.sqp_tol, line_search=True)
        else:
            exact_cost = False
            if solver.cost_hessian_call is not None:
                errors = errors or self._pose_errors(x_ne, refs[0])
                exact_cost = (errors[0] > config.exact_cost_position_m
                              or errors[1] > config.exact_cost_angle_rad)
            stats = solver.solve(x0, refs.T, exact_cost=exact_cost, max_iterations=(
                config.recovery_sqp_iterations if recovery else 1))
        if stats.status not in USABLE_STATUSES:
            return self._fallback(stats, x_ne, predict)
        self.failures = 0
        return self._command(stats, predict=predict)

    def _update_disturbance(self, x_ne, time_s, hold=False):
        """Feed the estimator; the OCP predicts with its (clamped, finite) estimate.

        ``hold``: the estimate is held (as while the safe command is active).
        """
        if time_s is None:
            return
        last = self.last_command
        self.estimator.update(
            time_s, x_ne, None if last is None else last.thrust_n,
            None if last is None else last.torque_n_m,
            hold=hold or (last is not None and last.safe),
            rates_rad_s=None if last is None else last.body_rates_rad_s)
        self._estimate = self.estimator.parameters()
        self._disturbance[:] = self._estimate
        self._rate_bias = self.estimator.rate_bias_rad_s

    @property
    def disturbance_estimate(self):
        """The estimate the OCP predicts with (10,), zeros while disabled.

        Force N world, torque N·m body, drag N·s/m body axes, fractional thrust error.
        """
        return self._estimate.copy()

    @property
    def rate_bias_rad_s(self):
        """The rate-tracking bias (3,) rad/s body FLU subtracted from the commanded rates."""
        return self._rate_bias.copy()

    def interpolated_guess(self, x_ne, refs):
        """States (N+1, nx) in the OCP's form from ``x_ne`` (13,) to the pose of ``refs[-1]``.

        :func:`~.ocp.interpolated_states` over the horizon (a constant-twist path). The
        start-up SQP begins there: from holding ``x_ne`` at every node, regulation's worst
        settling under this schedule was 3.04 s for DQ-NMPC (a plan with a loop kept by
        the RTI), from this guess 2.78 s; baseline 2.96 s both ways (600 poses).
        """
        path = interpolated_states(x_ne, refs[-1], self.ocp.config.horizon_s, self.N + 1)
        return np.stack([self.to_ocp_state(x) for x in path])

    def to_ocp_state(self, x_ne):
        """Measured Newton-Euler state (13,) -> this controller's OCP state (nx,), a copy."""
        self._from_ne.inputs['i0'][:] = x_ne
        return self._from_ne()['o0'].copy()

    def _valid_state(self, x_ne):
        x = finite_vector_or_none(x_ne, NE_STATE_SIZE)
        if x is None:
            return None
        quaternion = x[6:10]
        norm = math.sqrt(quaternion @ quaternion)  # np.linalg.norm's value, without its checks
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            return None
        x = x.copy()
        x[6:10] /= norm
        return x

    def _valid_reference(self, refs):
        try:
            refs = np.asarray(refs, dtype=float)
        except (TypeError, ValueError):
            return None
        if refs.shape != (self.N + 1, REFERENCE_SIZE) or not np.isfinite(refs).all():
            return None
        quaternions = refs[:, 6:10]
        # np.linalg.norm(axis=1)'s value, without its checks
        norms = np.sqrt(np.add.reduce(quaternions * quaternions, axis=1))
        if np.abs(norms - 1.0).max() > QUATERNION_NORM_TOLERANCE:
            return None
        refs = refs.copy()
        refs[:, 6:10] /= norms[:, None]
        return refs

    def _shift(self, time_s):
        """Move the warm start forward by the time since the last step.

        Linear interpolation between nodes; the last node is held.
        """
        if time_s is None or self.last_time_s is None:
            return
        elapsed = time_s - self.last_time_s
        if not elapsed > 0.0:
            return
        # One interpolation over the (N+1, nx+nu) stage rows of w, the last row padded with the
        # last input (held past the end, as the inputs are): the same as advancing the states
        # and the inputs separately.
        lin = self.solver.lin
        stages = np.empty((lin.N + 1) * lin.nz)
        stages[:lin.nw] = self.solver.w
        stages[lin.nw:] = self.solver.w[lin.nw - lin.nz:lin.N * lin.nz]
        advanced = _advance(stages.reshape(lin.N + 1, lin.nz), elapsed / self.config.step_s)
        self.solver.w = advanced.reshape(-1)[:lin.nw].copy()

    @staticmethod
    def _pose_errors(x_ne, ref):
        """(distance m, angle rad) of ``x_ne``'s pose (13,) from ``ref``'s (17,)."""
        offset = x_ne[0:3] - ref[0:3]
        return math.sqrt(offset @ offset), angle_between(ref[6:10], x_ne[6:10])

    # --- commands -------------------------------------------------------------------------
    def predicted_states(self):
        """Predicted Newton-Euler states (N+1, 13) of the current iterate."""
        xs, _ = self.solver.trajectory
        self._to_ne.inputs['i0'][:] = xs.reshape(-1)
        return self._to_ne()['o0'].reshape(self.N + 1, -1).copy()

    def _with_estimate(self, stats):
        force, torque, drag = self._estimate[0:3], self._estimate[3:6], self._estimate[6:9]
        stats.disturbance_force_n, stats.disturbance_torque_n_m = force, torque
        stats.disturbance_drag_n_s_m = drag
        stats.estimator_ms, self._estimator_ms = self._estimator_ms, 0.0
        return {'disturbance_force_n': force, 'disturbance_torque_n_m': torque,
                'disturbance_drag_n_s_m': drag, 'rate_bias_rad_s': self._rate_bias.copy()}

    def _command(self, stats, safe=False, predict=True):
        w, nx, nz = self.solver.w, self.ocp.nx, self.solver.lin.nz
        u0 = np.minimum(np.maximum(w[nx:nz], self.lbu), self.ubu)  # u_0 (np.clip: slower)
        rates = np.minimum(np.maximum(  # x_1's
            w[nz:nz + nx][self.ocp.body_rates_slice] - self._rate_bias, -self.rate_limit),
            self.rate_limit)
        command = ControlCommand(
            status=stats.status, thrust_n=float(u0[0]), torque_n_m=u0[1:4].copy(),
            body_rates_rad_s=rates.copy(),
            collective_acceleration_m_s2=float(u0[0]) / self.vehicle.mass_kg, safe=safe,
            stats=stats, predicted_states=self.predicted_states() if predict else None,
            **self._with_estimate(stats))
        self.last_command = command
        return command

    def _fallback(self, stats, x_ne, predict=True):
        self.failures += 1
        if self.failures < self.config.max_consecutive_failures and self.solver.w is not None:
            return self._command(stats, predict=predict)
        return self.safe_command(stats, x_ne)

    def safe_command(self, stats, x_ne=None):
        """The levelling command of :func:`~.safe_command.level_command` (bounded, finite).

        Levels on the full rotation (yaw kept), minimum thrust beyond 90° of tilt; with
        no valid state, zero rates and torque at hover thrust.
        """
        rotation = rates = None
        if x_ne is not None:
            rotation, rates = x_ne[6:10], x_ne[10:13]
        level = level_command(rotation, rates, self.vehicle)
        estimate = dict(self._with_estimate(stats), rate_bias_rad_s=np.zeros(3))
        command = ControlCommand(
            status=stats.status, thrust_n=level.thrust_n, torque_n_m=level.torque_n_m,
            body_rates_rad_s=level.body_rates_rad_s,
            collective_acceleration_m_s2=level.thrust_n / self.vehicle.mass_kg, safe=True,
            stats=stats, predicted_states=None, **estimate)
        self.last_command = command
        return command
