"""SQP with a Gauss-Newton Hessian: real-time iterations (RTI) and a globalized full SQP.

The full SQP can also take Newton steps (``sqp_hessian: exact``, below).

One RTI step = one linearization (compiled, all stages in one call) + one QP. Before every
iteration the references pass through :meth:`SqpSolver.oriented_references` (DQ-NMPC's
optional pose-error branch; as given otherwise).
The iterate is warm-started from the previous solution shifted by one stage;
the measured state enters as the initial-state constraint ``Δx_0 = x_0 - w_x0``.

The full SQP repeats the step until every KKT residual is below the tolerance.
Its globalization (``line_search=True``) is a backtracking line search with the
Armijo condition on the l1 merit ``φ(w) = f(w) + ν c(w)``, where ``c`` sums
every constraint violation: the dynamics gaps, the initial-state residual, the
variable bounds and the unit-norm rows. ``ν`` follows the QP multipliers of the
violated constraints (Powell's rule: at least 1.1 times the largest, otherwise
halfway down from the previous value, so it also decreases). A rejected full
step is retried once with a second-order correction (the QP again, its
constraints shifted by their values at the trial point, which cures the
Maratos effect; only from iterates whose violation is below
:data:`~.line_search.SOC_MAX_VIOLATION`); then the step halves down to
:data:`ALPHA_MIN`. When no step passes, the solve stops with status
``line_search_failed`` at the last accepted iterate. ``sqp_hessian: exact_cost``
replaces the Gauss-Newton Hessian by the cost's exact Hessian, without the
dynamics' second-order terms, with each stage block convexified (negative
eigenvalues set to zero), as the authors' acados set-up does (EXTERNAL cost,
GAUSS_NEWTON, convexified). A solve can take that Hessian in place of Gauss-Newton's alone
(``solve(..., exact_cost=True)``, built with ``ControllerConfig.large_error_exact_cost``;
the controller asks for it from large pose errors): a second compiled function evaluates it
only then.

``sqp_hessian: exact`` (full SQP only) first tries the Lagrangian's exact Hessian
with the multipliers of the last QP: Newton steps, which converge where
Gauss-Newton is repelled (its dropped terms outweigh ``JᵀJ`` at large errors).
That Hessian is indefinite away from a minimum, so when its QP fails, its step is
not finite, or the line search cuts it below :data:`~.newton_step.EXACT_MIN_STEP`, the
iteration is tried again with rising Levenberg-Marquardt terms
(:data:`~.newton_step.NEWTON_REGULARIZATIONS`), and then taken with the Gauss-Newton Hessian, as
is the next one (:data:`~.newton_step.NEWTON_PAUSE`). HPIPM's direct binding refuses a rung whose
reduced Hessians (bounds active at the iterate held) are not positive definite before
solving it (:meth:`~.qp.DirectHpipmQp.newton_curvature_ok`; the first rung that passes is
searched from the one the last Newton step passed at). ``SolveStats.exact_steps`` counts the
Newton steps taken; refused attempts' QP iterations and line-search evaluations
count as work done. HPIPM solves these
QPs with its classical Riccati recursion, which needs only the reduced Hessians
positive definite; DAQP gets the condensed Hessian with curvature added along the
last QP's active constraints (same solution on their face), mirrored where that does
not make it positive definite (:func:`~.condensed_qp.convexified_newton_qp`).

Statuses (:class:`SolveStats`.status) mean what they say:

- ``ok``: every QP succeeded, and with a tolerance the KKT residuals are below it;
- ``max_iter``: every QP and line search succeeded, tolerance not reached in the
  iterations allowed (the iterate is the last one);
- ``line_search_failed``: no step length passed the Armijo test (the iterate is the
  last accepted one);
- ``qp_failed`` / ``nonfinite``: a QP failed or gave a non-finite step; the iterate
  is the last good one (the start if it was the first iteration; ``qp_message``
  says after how many good iterations).

Nothing here raises in the control path.
"""

import dataclasses
import time

import casadi as ca
import numpy as np

from dq_nmpc_ros.controllers.fastcall import BufferedFunction
from dq_nmpc_ros.controllers.line_search import LineSearch
from dq_nmpc_ros.controllers.linearization import Linearization
from dq_nmpc_ros.controllers.newton_step import NewtonStep
from dq_nmpc_ros.controllers.qp import CONDENSED_KKT_FLOOR, make_qp, require_arena_backend
from dq_nmpc_ros.controllers.qp_solution import RICCATI_FIRST_MESSAGE

KKT_NAMES = ('stationarity', 'equality', 'inequality', 'complementarity')

STATUS_OK = 'ok'
STATUS_QP_FAILED = 'qp_failed'
STATUS_NONFINITE = 'nonfinite'
STATUS_MAX_ITER = 'max_iter'
STATUS_LINE_SEARCH_FAILED = 'line_search_failed'
#: Statuses whose iterate came from successful QPs only (commands may use it).
USABLE_STATUSES = (STATUS_OK, STATUS_MAX_ITER, STATUS_LINE_SEARCH_FAILED)


@dataclasses.dataclass
class SolveStats:
    """Statistics of one solve (one RTI step, or a whole full-SQP run)."""

    status: str = STATUS_OK
    sqp_iterations: int = 0
    #: HPIPM's (or the QP solver's) iterations, summed over the SQP iterations; riccati_qps:
    #: the QPs solved without them (hpipm_riccati_first: no inequality active).
    qp_iterations: int = 0
    riccati_qps: int = 0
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
    #: Full SQP with the line search: merit evaluations and accepted second-order corrections.
    line_search_evaluations: int = 0
    second_order_corrections: int = 0
    #: ``sqp_hessian: exact``: iterations taken with the Lagrangian's Hessian.
    exact_steps: int = 0
    #: Its Gauss-Newton QPs took the cost's exact Hessian (ControllerConfig.large_error_hessian).
    exact_cost: bool = False

    @property
    def kkt_max(self):
        """The largest of the KKT residuals."""
        return max(self.kkt.values()) if self.kkt else float('nan')


class SqpSolver(LineSearch, NewtonStep):
    """Gauss-Newton SQP (Newton steps on request) on an :class:`~.ocp_definition.OcpDefinition`."""

    def __init__(self, ocp, compile_code=None):
        config = ocp.config
        self.ocp = ocp
        self.config = config
        compile_code = config.compile if compile_code is None else compile_code
        if ocp.arena is not None:
            require_arena_backend(config)  # before the (slow) build
        self.lin = Linearization(ocp, compile_code=compile_code)
        self.lin_call = BufferedFunction(self.lin.function, rebind_results=False)
        # The line search's trial points: the same inputs (shared arrays), no derivatives.
        self.values_call = BufferedFunction(self.lin.values, shared_inputs=self.lin_call.inputs,
                                            rebind_results=False)
        # The exact cost's Hessian for solves from large errors (large_error_exact_cost), on
        # request only.
        self.cost_hessian_call = (
            None if self.lin.cost_hessian is None else BufferedFunction(
                self.lin.cost_hessian, shared_inputs=self.lin_call.inputs, rebind_results=False))
        self.qp = make_qp(self.lin, config, self.lin_call.outputs)
        inputs = self.lin_call.inputs
        inputs['bounds'][:] = self.lin.bounds_matrix().reshape(-1, order='F')
        inputs['norm_bounds'][:] = self.lin.norm_bounds()
        arena = self.lin.arena_input(config)
        if arena is not None:
            inputs['arena'][:] = arena.reshape(-1, order='F')
        # The arena's sides (A rows, w entries): in the cost, not in a line search's violation.
        self._soft_rows = (np.concatenate(self.lin.arena_rows()) if self.lin.arena_rows()
                           else np.zeros(0, dtype=int))
        self._soft_entries = (self.lin.arena.soft_entries() if self.lin.arena is not None
                              else np.zeros(0, dtype=int))
        # Nonzero indices of the Hessian's diagonal, for Levenberg-Marquardt damping in place.
        self._hessian_diagonal = np.flatnonzero(
            ca.project(ca.DM.eye(self.lin.nw), self.lin.sparsity_h).nonzeros())
        self.set_weights(config)
        self.w = None
        self.lam_a = None
        self.lam_x = None
        self._merit_penalty = 0.0
        self._filter, self._theta_max, self._theta_min = [], None, None
        rows, cols = self.lin.sparsity_a.get_triplet()
        self._a_rows, self._a_cols = np.asarray(rows, dtype=int), np.asarray(cols, dtype=int)
        self._a_size = self.lin.sparsity_a.size1()
        self._gap_rows = np.concatenate(self.lin.gap_rows())
        self._newton_pause = 0  # iterations left without a Newton attempt
        self._newton_rung = 0  # the ladder's rung the last curvature check passed at
        self._exact_cost = False  # this solve's Gauss-Newton QPs take the exact-cost Hessian
        self.step_length = 1.0  # of the last iteration's step (the line search's alpha)
        self._signs = None  # each node's pose-error branch in the last solve (DQ-NMPC)
        # w's entries of each node's rotation (the state's first four), for the branch choice
        self._rotation_index = self.lin.split(np.arange(self.lin.nw))[0][:, 0:4]

    # --- set-up ---------------------------------------------------------------------------
    def set_weights(self, config):
        """Take the weights of ``config`` (same formulation); no rebuild, no recompile."""
        ocp_weights = type(self.ocp)(config, self.ocp.vehicle)
        norm_weight = config.unit_norm_weight
        inputs = self.lin_call.inputs
        inputs['sqrt_w'][:] = np.sqrt(np.append(ocp_weights.stage_weights(), norm_weight))
        inputs['sqrt_wn'][:] = np.sqrt(np.append(ocp_weights.terminal_weights(), norm_weight))

    def initialize(self, x0, inputs=None, states=None):
        """Set the iterate to a guess and the multipliers to zero.

        States: ``states`` (N+1, nx, this OCP's form) or ``x0`` at every node; inputs: the
        given (N, 4) or hover.
        """
        N = self.lin.N
        xs = (np.tile(np.asarray(x0, dtype=float), (N + 1, 1)) if states is None
              else np.asarray(states, dtype=float).reshape(N + 1, self.lin.nx))
        us = np.tile(self.ocp.hover_input(), (N, 1)) if inputs is None else np.asarray(inputs)
        self.w = self.lin.join(xs, us)
        self.lam_a = np.zeros(self.lin.sparsity_a.size1())
        self.lam_x = np.zeros(self.lin.nw)
        self._signs = None

    def shift(self):
        """Warm start: move the iterate one stage forward, repeating the last node."""
        xs, us = self.lin.split(self.w)
        xs = np.vstack([xs[1:], xs[-1:]])
        us = np.vstack([us[1:], us[-1:]])
        self.w = self.lin.join(xs, us)
        if self._signs is not None:
            self._signs = np.append(self._signs[1:], self._signs[-1])

    @property
    def trajectory(self):
        """Predicted states (N+1, nx) and inputs (N, 4) of the current iterate."""
        return self.lin.split(self.w)

    def oriented_references(self, refs):
        """``refs`` (17, N+1) or (N+1, 17) -> (17, N+1), each node's pose-error branch set.

        DQ-NMPC with ``pose_error_branch: hysteresis``: its residual takes the branch of the
        reference rotation's sign, and the signs are chosen here from the current iterate
        (:meth:`.DqOcp.pose_error_signs`): a node keeps the last branch until the other is
        shorter by ``attitude_hysteresis`` (:meth:`solve` clears that history before each
        iteration of a full SQP, which so takes the short way). Otherwise (the short way,
        or the baseline, whose error is smooth at π), and when every sign is +1, the
        references are returned as they are (``refs`` or its transpose, not a copy).
        """
        refs = np.asarray(refs, dtype=float)
        columns = refs if refs.shape[0] != self.lin.N + 1 else refs.T
        if not self.ocp.branched_pose_error:
            return columns
        # Only the nodes' rotations (w[_rotation_index], (N+1, 4)); still ~20 µs of an RTI step.
        signs = self.ocp.pose_error_signs(self.w[self._rotation_index], columns, self._signs,
                                          self.config.attitude_hysteresis)
        self._signs = signs
        if signs.min() > 0.0:  # every node on its reference's own sign: nothing to flip
            return columns
        oriented = columns.copy(order='K')  # keeps refs.T's layout: _set_point copies no more
        oriented[6:10] *= signs
        return oriented

    # --- one iteration ------------------------------------------------------------------
    def _set_point(self, w, x0, refs):
        """Write ``w``, ``x0`` and ``refs`` into the linearization's (shared) input arrays.

        ``refs`` (17, N+1) column per node, or (N+1, 17) row per node.
        """
        inputs = self.lin_call.inputs
        inputs['w'][:] = w
        inputs['x0'][:] = x0
        refs = np.asarray(refs)
        inputs['refs'][:] = (refs.reshape(-1, order='F') if refs.shape[0] != self.lin.N + 1
                             else refs.reshape(-1))

    def _linearize(self, w, x0, refs):
        """Evaluate the linearization at ``w``; returns its outputs (overwritten next call)."""
        self._set_point(w, x0, refs)
        self.lin_call.inputs['lam_a'][:] = self.lam_a
        self.lin_call.inputs['lam_x'][:] = self.lam_x
        return self.lin_call()

    def _trial_values(self, w, x0, refs):
        """Cost and QP bounds at ``w`` (VALUE_OUTPUTS, no derivatives; overwritten next call)."""
        self._set_point(w, x0, refs)
        return self.values_call()

    def _evaluate(self, x0, refs, stats):
        """Linearize at the iterate (timed); ``stats`` takes its KKT residuals and cost."""
        t0 = time.perf_counter()
        out = self._linearize(self.w, x0, refs)
        stats.linearization_ms += (time.perf_counter() - t0) * 1e3
        stats.kkt = self.kkt_residuals(out)
        stats.cost = float(out['cost'][0])
        return out

    @staticmethod
    def kkt_residuals(out):
        """KKT residuals of a linearization's outputs, as a dict of floats."""
        return dict(zip(KKT_NAMES, out['kkt'].tolist()))

    @staticmethod
    def _finite_data(out):
        """Whether the QP data are finite: H, g, A finite, bounds free of NaN.

        Squares that overflow count as not finite; infinite bounds are unbounded variables.
        A failed QP is ``nonfinite`` when they are not, ``qp_failed`` otherwise.
        """
        with np.errstate(over='ignore', invalid='ignore'):
            return (all(np.isfinite(out[name] @ out[name]) for name in ('H', 'g', 'A'))
                    and not any(np.isnan(out[name]).any()
                                for name in ('lba', 'uba', 'lbx', 'ubx')))

    def _convexify(self, hessian, target):
        """Project each stage block of ``hessian`` onto the positive semidefinite cone.

        ``hessian``: H's dense-block nonzeros (the exact cost's); the result, each block
        with its negative eigenvalues clipped to zero, goes to ``target`` (may be
        ``hessian``). About 0.3 ms at N = 20 (numpy's batched eigh). Non-finite data is
        copied as it is (eigh may raise on it), for the QP to refuse (status ``nonfinite``).
        """
        if not np.all(np.isfinite(hessian)):
            target[:] = hessian
            return
        lin = self.lin
        stage_size = lin.N * lin.nz * lin.nz
        blocks = hessian[:stage_size].reshape(lin.N, lin.nz, lin.nz)
        terminal = hessian[stage_size:].reshape(1, lin.nx, lin.nx)
        for part, start in ((blocks, 0), (terminal, stage_size)):
            values, vectors = np.linalg.eigh(0.5 * (part + np.swapaxes(part, 1, 2)))
            clipped = (vectors * np.maximum(values, 0.0)[:, None, :]) @ np.swapaxes(vectors, 1, 2)
            target[start:start + part.size] = clipped.reshape(-1)

    def _prepare(self, out, damping, exact_cost=False):
        """Turn the linearization into the QP's Hessian (exact-cost options, damping).

        ``exact_cost``: this QP takes the cost's exact Hessian, convexified.
        """
        if self.config.sqp_hessian == 'exact_cost':
            self._convexify(out['H'], out['H'])
        elif exact_cost:
            self._convexify(self.cost_hessian_call()['H'], out['H'])
        if damping > 0.0:
            out['H'][self._hessian_diagonal] += damping

    def iterate(self, x0, refs, stats, damping=0.0, line_search=False, precise=False,
                linearized=None, gauss_newton=False):
        """One SQP iteration from the current iterate; updates ``stats`` and the iterate.

        ``precise``: solve the QP to HPIPM's tight default tolerance (full SQP); with
        ``sqp_hessian: exact`` a Newton step first (module docstring), unless
        ``gauss_newton``. ``linearized``: the
        outputs of the last linearization if it was at this iterate, ``x0`` and ``refs``
        (saves evaluating it again). Returns the QP solution (None if the QP failed, or the
        line search found no step: see ``stats.status``). On failure the iterate is unchanged.
        """
        out = self._evaluate(x0, refs, stats) if linearized is None else linearized
        if precise and self.config.sqp_hessian == 'exact' and not gauss_newton:
            if self._newton_pause == 0:
                return self._newton_step(out, x0, refs, stats, damping, line_search)
            self._newton_pause -= 1
        return self._step(out, x0, refs, stats, damping, line_search, precise, False)

    def _step(self, out, x0, refs, stats, damping, line_search, precise, newton):
        """QP step from the linearization ``out``, line search, update (see :meth:`iterate`)."""
        t1 = time.perf_counter()
        self._prepare(out, damping, self._exact_cost and not newton)
        solution = self.qp.solve(out, precise, newton=newton)  # Newton: checked already
        stats.qp_ms += (time.perf_counter() - t1) * 1e3
        stats.qp_iterations += max(solution.iterations, 0)
        stats.riccati_qps += solution.message == RICCATI_FIRST_MESSAGE
        stats.sqp_iterations += 1
        stats.qp_message = solution.message
        if not solution.success:
            # A refused Newton attempt is retried (the ladder, then Gauss-Newton), so its
            # status never stands: the data check is skipped (it costs ~50 µs).
            finite = newton or self._finite_data(out)
            stats.status = STATUS_QP_FAILED if finite else STATUS_NONFINITE
            return None
        if not np.isfinite(solution.step).all():
            stats.status = STATUS_NONFINITE
            return None
        step, alpha = solution.step, 1.0
        if line_search:
            found = self._line_search(out, solution, x0, refs, stats)
            if found is None:
                stats.status = STATUS_LINE_SEARCH_FAILED
                return None
            step, alpha = found
        self.w = self.w + step if alpha == 1.0 else self.w + alpha * step
        self.step_length = alpha
        if alpha == 1.0:
            self.lam_a, self.lam_x = solution.lam_a, solution.lam_x
        else:
            self.lam_a = (1.0 - alpha) * self.lam_a + alpha * solution.lam_a
            self.lam_x = (1.0 - alpha) * self.lam_x + alpha * solution.lam_x
        stats.status = STATUS_OK
        return solution

    # --- solves ---------------------------------------------------------------------------
    def solve(self, x0, refs, max_iterations=1, tolerance=None, line_search=None,
              exact_cost=False):
        """Run up to ``max_iterations`` SQP iterations (1 = RTI) and return SolveStats.

        ``x0`` (nx,) is the measured state in this OCP's form; ``refs`` (17, N+1)
        the stage references. With ``tolerance``, stop once the KKT residuals at
        the current iterate are all below it (checked after each step); if they
        never are, the status is ``max_iter``. ``line_search`` (default off): the
        globalization of the module docstring. ``exact_cost``: the QPs that would take
        Gauss-Newton's Hessian (not the Newton steps of ``sqp_hessian: exact``) take the
        cost's exact Hessian, each stage block convexified; ValueError unless the config's
        ``large_error_exact_cost`` built it. See the module docstring for the statuses; on a
        failure the iterate is the last good one.
        """
        start = time.perf_counter()
        stats = SolveStats()
        x0 = np.asarray(x0, dtype=float)
        if self.w is None:
            self.initialize(x0)
        full_sqp = max_iterations > 1
        if exact_cost and self.cost_hessian_call is None and \
                self.config.sqp_hessian != 'exact_cost':
            raise ValueError('exact_cost solves need config.large_error_hessian exact_cost (or '
                             'auto with DQ-NMPC); this solver was built without it')
        self._exact_cost = stats.exact_cost = bool(exact_cost) and \
            self.cost_hessian_call is not None
        line_search = False if line_search is None else line_search
        damping = self.config.sqp_levenberg_marquardt if full_sqp else 0.0
        # No copies: w and the multipliers are replaced by each iteration, never written in place.
        saved = (self.w, self.lam_a, self.lam_x)
        successes = 0
        self._merit_penalty = 0.0  # Powell's rule starts from the first QP's multipliers
        self._filter, self._theta_max, self._theta_min = [], None, None
        self._newton_pause = self._newton_rung = 0
        linearized = None
        given = refs
        for _ in range(max_iterations):
            signs = self._signs
            if full_sqp:
                # One NLP per full SQP: each iterate's branches the short way (the history,
                # hysteresis, is for the RTI steps that follow). Measured: sqp-iterations
                # DAQP pose 16 stalled at max_iter with the history kept (0.02), converged in 19.
                self._signs = None
            refs = self.oriented_references(given)
            if signs is not None and self._signs is not None and \
                    signs.tobytes() != self._signs.tobytes():
                linearized = None  # a node's branch changed: linearize again
            # Near a tight tolerance the condensed QPs are not accurate enough (qp.py).
            self.qp.on_stages = (tolerance is not None and bool(stats.kkt)
                                 and stats.kkt_max < CONDENSED_KKT_FLOOR)
            solution = self.iterate(x0, refs, stats, damping, line_search, full_sqp, linearized)
            if solution is not None and not np.isfinite(self.w).all():
                stats.status = STATUS_NONFINITE
                solution = None
            if solution is None:
                # Keep the last good iterate: the iterations before the failure stand, but
                # the status says that this solve failed.
                self.w, self.lam_a, self.lam_x = saved
                if successes:
                    stats.qp_message = (f'{stats.status} after {successes} good iterations: '
                                        f'{stats.qp_message}')
                break
            successes += 1
            saved = (self.w, self.lam_a, self.lam_x)
            if tolerance is not None:
                linearized = self._evaluate(x0, refs, stats)  # at the new iterate
                if stats.kkt_max < tolerance:
                    break
        else:
            if tolerance is not None:
                stats.status = STATUS_MAX_ITER
        self.qp.on_stages = False
        stats.step_ms = (time.perf_counter() - start) * 1e3
        return stats
