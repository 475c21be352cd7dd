"""Offline closed loop: an NMPC controller flying the simulated plant along a trajectory.

Time is simulated, not wall-clock: the controller runs every
``1 / control_rate_hz`` seconds on the latest (noisy, delayed) measurement, and
the plant integrates at its own rate in between. The command is applied as the
plant's input mode says: ``rates_thrust`` (predicted body rates at node 1 and
thrust, through the rate loop) or ``wrench`` (thrust and torque at node 0).
"""

import dataclasses

import numpy as np

from dq_nmpc_ros.controllers.ocp import references_from_samples
from dq_nmpc_ros.simulation.metrics import (
    orientation_errors, percentiles, position_errors, rmse, total_variation,
)
from dq_nmpc_ros.trajectories.flatness import sample_reference

#: A run counts as diverged if the position error ever exceeds this (m).
DIVERGED_POSITION_ERROR_M = 5.0


@dataclasses.dataclass
class ClosedLoopResult:
    """Time series at the control rate, plus per-step solver statistics."""

    time_s: np.ndarray
    states: np.ndarray
    reference_position: np.ndarray
    reference_rotation: np.ndarray
    thrust_n: np.ndarray
    body_rates_cmd: np.ndarray
    torque_cmd: np.ndarray
    step_ms: np.ndarray
    linearization_ms: np.ndarray
    qp_ms: np.ndarray
    kkt: np.ndarray
    sqp_iterations: np.ndarray
    statuses: list
    diverged: bool
    #: The disturbance estimator's time per step (ms) and its estimate per step (K, 10):
    #: force N world, torque N·m body, drag N·s/m, thrust error.
    estimator_ms: np.ndarray = None
    disturbance: np.ndarray = None
    #: The rate-tracking bias (K, 3) rad/s subtracted from the commanded body rates.
    rate_bias: np.ndarray = None
    #: QP solver iterations per step (summed over the SQP iterations of the step).
    qp_iterations: np.ndarray = None
    #: QPs per step solved by the Riccati recursion alone (SolveStats.riccati_qps).
    riccati_qps: np.ndarray = None

    @property
    def position_errors(self):
        """(K,) m."""
        return position_errors(self.reference_position, self.states[:, 0:3])

    @property
    def orientation_errors(self):
        """(K,) rad."""
        return orientation_errors(self.reference_rotation, self.states[:, 6:10])

    def metrics(self, after_s=0.0):
        """Tracking and timing metrics over ``time_s >= after_s``."""
        mask = self.time_s >= after_s
        ok = [s == 'ok' for s in self.statuses]
        return {
            'pos_rmse_m': rmse(self.position_errors[mask]),
            'ori_rmse_rad': rmse(self.orientation_errors[mask]),
            'final_pos_err_m': float(self.position_errors[-1]),
            'final_ori_err_rad': float(self.orientation_errors[-1]),
            'du_rate': [total_variation(self.thrust_n[mask]),
                        total_variation(self.body_rates_cmd[mask])],
            'step_ms': percentiles(self.step_ms),
            'linearization_ms': percentiles(self.linearization_ms),
            'qp_ms': percentiles(self.qp_ms),
            'estimator_ms': percentiles(self.estimator_ms if self.estimator_ms is not None
                                        else []),
            'solver_ok_fraction': float(np.mean(ok)) if ok else float('nan'),
            'converged': bool(not self.diverged and np.all(ok)),
        }


def run_closed_loop(controller, source, plant, duration_s, control_rate_hz=100.0,
                    initial_state=None, progress=None):
    """Fly ``controller`` (an NmpcController) along ``source`` on ``plant``.

    ``initial_state`` (13,) defaults to the reference's state at t = 0. Returns
    a :class:`ClosedLoopResult`; never raises on a diverging flight (the run
    stops early and ``diverged`` is True).
    """
    vehicle = controller.vehicle
    if initial_state is None:
        start = sample_reference(source, [0.0], vehicle)
        initial_state = np.concatenate([start.position[0], start.velocity[0],
                                        start.rotation[0], start.body_rates[0]])
    plant.reset(initial_state)
    controller.reset()
    period = 1.0 / control_rate_hz
    steps = int(round(duration_s * control_rate_hz))
    wrench_mode = plant.config.input_mode == 'wrench'
    log = {key: [] for key in ('t', 'x', 'p_ref', 'r_ref', 'f', 'w', 'tau', 'ms', 'lin', 'qp',
                               'kkt', 'it', 'qp_it', 'riccati', 'status', 'est_ms', 'dist',
                               'bias')}
    diverged = False
    for k in range(steps):
        t = k * period
        _, measured = plant.measured_state()
        samples = sample_reference(source, t + controller.stage_times_s, vehicle)
        command = controller.step(measured, references_from_samples(samples), time_s=t)
        if wrench_mode:
            plant.command_wrench(command.thrust_n, command.torque_n_m)
        else:
            plant.command_rates_thrust(command.body_rates_rad_s, command.thrust_n)
        stats = command.stats
        log['t'].append(t)
        log['x'].append(plant.state.copy())
        log['p_ref'].append(samples.position[0])
        log['r_ref'].append(samples.rotation[0])
        log['f'].append(command.thrust_n)
        log['w'].append(command.body_rates_rad_s)
        log['tau'].append(command.torque_n_m)
        log['ms'].append(stats.step_ms)
        log['lin'].append(stats.linearization_ms)
        log['qp'].append(stats.qp_ms)
        log['est_ms'].append(stats.estimator_ms)
        log['dist'].append(controller.disturbance_estimate)
        log['bias'].append(command.rate_bias_rad_s)
        log['kkt'].append(stats.kkt_max)
        log['it'].append(stats.sqp_iterations)
        log['qp_it'].append(stats.qp_iterations)
        log['riccati'].append(stats.riccati_qps)
        log['status'].append('safe' if command.safe else stats.status)
        try:
            plant.advance(period)
        except FloatingPointError:
            diverged = True
            break
        if np.linalg.norm(plant.state[0:3] - samples.position[0]) > DIVERGED_POSITION_ERROR_M:
            diverged = True
            break
        if progress is not None:
            progress(k + 1, steps)
    return ClosedLoopResult(
        time_s=np.asarray(log['t']), states=np.asarray(log['x']),
        reference_position=np.asarray(log['p_ref']), reference_rotation=np.asarray(log['r_ref']),
        thrust_n=np.asarray(log['f']), body_rates_cmd=np.asarray(log['w']),
        torque_cmd=np.asarray(log['tau']), step_ms=np.asarray(log['ms']),
        linearization_ms=np.asarray(log['lin']), qp_ms=np.asarray(log['qp']),
        estimator_ms=np.asarray(log['est_ms']), disturbance=np.asarray(log['dist']),
        rate_bias=np.asarray(log['bias']),
        kkt=np.asarray(log['kkt']), sqp_iterations=np.asarray(log['it']),
        statuses=log['status'], diverged=diverged, qp_iterations=np.asarray(log['qp_it']),
        riccati_qps=np.asarray(log['riccati']))
