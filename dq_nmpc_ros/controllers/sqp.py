"""SQP with a Gauss-Newton Hessian: real-time iterations (RTI) and a full-SQP mode.

One RTI step = one linearization (compiled, all stages in one call) + one QP.
The iterate is warm-started from the previous solution shifted by one stage;
the measured state enters as the initial-state constraint ``Δx_0 = x_0 - w_x0``.
The full-SQP mode repeats the step with a backtracking line search on an l1
merit function until the KKT residuals fall below ``sqp_tol``.

Nothing here raises in the control path: a failed or non-finite QP keeps the
previous iterate and reports the status.
"""

import dataclasses
import time

import casadi as ca
import numpy as np

from dq_nmpc_ros.controllers.fastcall import BufferedFunction
from dq_nmpc_ros.controllers.linearization import Linearization
from dq_nmpc_ros.controllers.qp import make_qp

KKT_NAMES = ('stationarity', 'equality', 'inequality', 'complementarity')

STATUS_OK = 'ok'
#: Smallest l1-merit penalty on constraint violations; raised to 1.1 x the QP multipliers.
MERIT_PENALTY_MIN = 100.0
STATUS_QP_FAILED = 'qp_failed'
STATUS_NONFINITE = 'nonfinite'
STATUS_MAX_ITER = 'max_iter'


@dataclasses.dataclass
class SolveStats:
    """Statistics of one solve (one RTI step, or a whole full-SQP run)."""

    status: str = STATUS_OK
    sqp_iterations: int = 0
    qp_iterations: int = 0
    #: KKT residuals (inf-norms) at the last linearization point, with the multipliers of the
    #: QP before it: stationarity, equality, inequality, complementarity.
    kkt: dict = dataclasses.field(default_factory=dict)
    cost: float = float('nan')
    linearization_ms: float = 0.0
    qp_ms: float = 0.0
    step_ms: float = 0.0
    qp_message: str = ''
    #: The disturbance estimate the solve predicted with (set by NmpcController): force
    #: (3,) N world, torque (3,) N·m body, drag (3,) N·s/m; zeros when it is disabled.
    disturbance_force_n: object = (0.0, 0.0, 0.0)
    disturbance_torque_n_m: object = (0.0, 0.0, 0.0)
    disturbance_drag_n_s_m: object = (0.0, 0.0, 0.0)
    #: Wall time of the estimator's update plus writing the OCP's parameters (ms).
    estimator_ms: float = 0.0

    @property
    def kkt_max(self):
        """The largest of the KKT residuals."""
        return max(self.kkt.values()) if self.kkt else float('nan')


class SqpSolver:
    """Gauss-Newton SQP on an :class:`~.ocp_definition.OcpDefinition`."""

    def __init__(self, ocp, compile_code=None):
        config = ocp.config
        self.ocp = ocp
        self.config = config
        compile_code = config.compile if compile_code is None else compile_code
        self.lin = Linearization(ocp, compile_code=compile_code)
        self.lin_call = BufferedFunction(self.lin.function, rebind_results=False)
        self.qp = make_qp(self.lin, config, self.lin_call.outputs)
        inputs = self.lin_call.inputs
        inputs['bounds'][:] = self.lin.bounds_matrix().reshape(-1, order='F')
        inputs['norm_bounds'][:] = self.lin.norm_bounds()
        # Nonzero indices of the Hessian's diagonal, for Levenberg-Marquardt damping in place.
        self._hessian_diagonal = np.flatnonzero(
            ca.project(ca.DM.eye(self.lin.nw), self.lin.sparsity_h).nonzeros())
        self.set_weights(config)
        self.w = None
        self.lam_a = None
        self.lam_x = None
        self._merit_penalty = MERIT_PENALTY_MIN

    # --- set-up ---------------------------------------------------------------------------
    def set_weights(self, config):
        """Take the weights of ``config`` (same formulation); no rebuild, no recompile."""
        ocp_weights = type(self.ocp)(config, self.ocp.vehicle)
        norm_weight = config.unit_norm_weight
        inputs = self.lin_call.inputs
        inputs['sqrt_w'][:] = np.sqrt(np.append(ocp_weights.stage_weights(), norm_weight))
        inputs['sqrt_wn'][:] = np.sqrt(np.append(ocp_weights.terminal_weights(), norm_weight))

    def initialize(self, x0, inputs=None):
        """Guess: ``x0`` at every node, the given inputs (N, 4) or hover."""
        N = self.lin.N
        xs = np.tile(np.asarray(x0, dtype=float), (N + 1, 1))
        us = np.tile(self.ocp.hover_input(), (N, 1)) if inputs is None else np.asarray(inputs)
        self.w = self.lin.join(xs, us)
        self.lam_a = np.zeros(self.lin.sparsity_a.size1())
        self.lam_x = np.zeros(self.lin.nw)

    def shift(self):
        """Warm start: move the iterate one stage forward, repeating the last node."""
        xs, us = self.lin.split(self.w)
        xs = np.vstack([xs[1:], xs[-1:]])
        us = np.vstack([us[1:], us[-1:]])
        self.w = self.lin.join(xs, us)

    @property
    def trajectory(self):
        """Predicted states (N+1, nx) and inputs (N, 4) of the current iterate."""
        return self.lin.split(self.w)

    # --- one iteration ------------------------------------------------------------------
    def _linearize(self, w, x0, refs):
        """Evaluate the linearization at ``w``; returns its output arrays (overwritten next call).

        ``refs`` (17, N+1) column per node, or (N+1, 17) row per node.
        """
        inputs = self.lin_call.inputs
        inputs['w'][:] = w
        inputs['x0'][:] = x0
        refs = np.asarray(refs)
        inputs['refs'][:] = (refs.reshape(-1, order='F') if refs.shape[0] != self.lin.N + 1
                             else refs.reshape(-1))
        inputs['lam_a'][:] = self.lam_a
        inputs['lam_x'][:] = self.lam_x
        return self.lin_call()

    @staticmethod
    def kkt_residuals(out):
        """KKT residuals of a linearization's outputs, as a dict of floats."""
        return dict(zip(KKT_NAMES, (float(v) for v in out['kkt'])))

    @staticmethod
    def _merit(out, penalty):
        """l1 merit: cost + penalty * (gap and constraint violations)."""
        lba, uba = out['lba'], out['uba']
        violation = np.sum(np.maximum(lba, 0.0)) + np.sum(np.maximum(-uba, 0.0))
        return float(out['cost'][0]) + penalty * violation

    def iterate(self, x0, refs, stats, damping=0.0, line_search=False, precise=False):
        """One Gauss-Newton SQP iteration from the current iterate; updates ``stats``.

        ``precise``: solve the QP to HPIPM's tight default tolerance (full SQP).

        Returns the QP solution and the linearization, or None for the QP if it failed.
        """
        t0 = time.perf_counter()
        out = self._linearize(self.w, x0, refs)
        t1 = time.perf_counter()
        stats.linearization_ms += (t1 - t0) * 1e3
        stats.kkt = self.kkt_residuals(out)
        stats.cost = float(out['cost'][0])
        if damping > 0.0:
            out['H'][self._hessian_diagonal] += damping
        solution = self.qp.solve(out, precise)
        stats.qp_ms += (time.perf_counter() - t1) * 1e3
        stats.qp_iterations += max(solution.iterations, 0)
        stats.sqp_iterations += 1
        stats.qp_message = solution.message
        if not solution.success:
            stats.status = (STATUS_NONFINITE if not np.all(np.isfinite(solution.step))
                            else STATUS_QP_FAILED)
            return None, out
        alpha = 1.0
        if line_search:
            # The l1 merit is exact only with a penalty above the multipliers: a smaller one
            # has minima at infeasible points, where the search stalls (gaps ~1 m for good).
            self._merit_penalty = max(self._merit_penalty,
                                      1.1 * float(np.max(np.abs(solution.lam_a), initial=0.0)))
            penalty = self._merit_penalty
            merit0 = self._merit(out, penalty)
            saved_out = {name: value.copy() for name, value in out.items()}
            while alpha > 1e-3:
                trial = self._linearize(self.w + alpha * solution.step, x0, refs)
                if self._merit(trial, penalty) <= merit0 or not np.isfinite(merit0):
                    break
                alpha *= 0.5
            for name, value in saved_out.items():
                out[name][:] = value
        self.w = self.w + alpha * solution.step
        if alpha == 1.0:
            self.lam_a, self.lam_x = solution.lam_a, solution.lam_x
        else:
            self.lam_a = (1.0 - alpha) * self.lam_a + alpha * solution.lam_a
            self.lam_x = (1.0 - alpha) * self.lam_x + alpha * solution.lam_x
        stats.status = STATUS_OK
        return solution, out

    # --- solves ---------------------------------------------------------------------------
    def solve(self, x0, refs, max_iterations=1, tolerance=None, line_search=None):
        """Run up to ``max_iterations`` SQP iterations (1 = RTI) and return SolveStats.

        ``x0`` (nx,) is the measured state in this OCP's form; ``refs`` (17, N+1)
        the stage references. With ``tolerance``, stop once the KKT residuals at
        the current iterate are all below it (checked before each QP).
        """
        start = time.perf_counter()
        stats = SolveStats()
        x0 = np.asarray(x0, dtype=float)
        if self.w is None:
            self.initialize(x0)
        full_sqp = max_iterations > 1
        line_search = False if line_search is None else line_search
        damping = self.config.sqp_levenberg_marquardt if full_sqp else 0.0
        saved = (self.w.copy(), self.lam_a, self.lam_x)
        successes = 0
        self._merit_penalty = MERIT_PENALTY_MIN  # non-decreasing within one solve
        for _ in range(max_iterations):
            solution, out = self.iterate(x0, refs, stats, damping, line_search, full_sqp)
            if solution is None or not np.all(np.isfinite(self.w)):
                if solution is not None:
                    stats.status = STATUS_NONFINITE
                # Keep the last good iterate: a failure late in a full SQP run must not throw
                # away the iterations before it.
                self.w, self.lam_a, self.lam_x = saved
                if successes:
                    stats.qp_message = f'{stats.status} after {successes} good iterations'
                    stats.status = STATUS_OK
                break
            successes += 1
            saved = (self.w.copy(), self.lam_a, self.lam_x)
            if tolerance is not None and self._converged(x0, refs, stats, tolerance):
                break
        else:
            if tolerance is not None and full_sqp:
                stats.status = STATUS_MAX_ITER
        stats.step_ms = (time.perf_counter() - start) * 1e3
        return stats

    def _converged(self, x0, refs, stats, tolerance):
        out = self._linearize(self.w, x0, refs)
        stats.kkt = self.kkt_residuals(out)
        stats.cost = float(out['cost'][0])
        return stats.kkt_max < tolerance
