"""The Gauss-Newton linearization of a whole horizon, built once, evaluated in one call.

Decision variables ``w = (x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N)``.
One call of :attr:`Linearization.function` evaluates, for every stage at once
(a CasADi ``map`` over a per-stage SX function, compiled to C):

- the gaps ``F(x_k, u_k) - x_{k+1}`` and their Jacobians ``A_k``, ``B_k``;
- the weighted least-squares residual ``r_k`` and its Jacobian ``J_k``, giving
  the Gauss-Newton Hessian ``J_kᵀ J_k`` and the gradient ``J_kᵀ r_k``;
- the unit-norm constraint ``h(x_k) = |P|² - 1`` and its Jacobian ``C_k``;
- with ``sqp_hessian: exact``, also the Lagrangian's Hessian
  ``∇²(½|r_k|² + λ_kᵀ F(x_k, u_k))`` (output ``H_lagrangian``, H's layout; ``λ_k``
  are the gap rows of the input ``lam_a``);
- with ``ControllerConfig.large_error_exact_cost``, H dense per stage; the cost's exact
  Hessian ``∇²(½|r_k|²)`` comes from a second function, :attr:`Linearization.cost_hessian`
  (H's layout, the linearization's inputs less the multipliers), evaluated only when a
  solve from a large error takes it;

- with an arena (:mod:`.arena_constraints`, the input ``arena``): DQ-NMPC's position rows
  and their Jacobians (the baseline's are boxes), the slack penalty in ``cost``, soft KKT
  terms, and the rows' curvature in the Lagrangian's and the exact cost's Hessians;

and assembles them into the sparse QP in the step ``Δw`` that HPIPM's
structure expects: rows ``[gap_0, C_0, gap_1, C_1, ..., C_N]`` with the gap rows
``A_k Δx_k + B_k Δu_k - Δx_{k+1} = -gap_k`` (``C_k``: stage k's general rows, the unit norm's
then the arena's).

It also returns the KKT residuals at ``w`` for given multipliers (CasADi's
convention ``∇f + Aᵀ λ_a + λ_x = 0``), as inf-norms: stationarity, equality
(gaps, initial state, unit-norm equality), inequality (bound and unit-norm
band violations) and complementarity (multiplier times slack, slacks capped at
``qp_inf`` as the QP solver sees them).

The same model and cost, without derivatives, are kept as :attr:`Linearization.stage_model`
and :attr:`Linearization.terminal_model` (SX functions) for a reference NLP solver
(:mod:`~dq_nmpc_ros.controllers.reference_nlp`).

Weights enter as inputs (square roots of the diagonals), so retuning them never
rebuilds or recompiles anything. So does the disturbance (``disturbance``, (9, N): per
stage the external force, world N, torque, body N·m, and linear drag, body N·s/m, that
the dynamics predict with (:func:`~dq_nmpc_ros.vehicles.dynamics.disturbance_loads`) and
the cost's reference is adjusted to (:mod:`~dq_nmpc_ros.controllers.offset_free`).
"""

import casadi as ca
import numpy as np

from dq_nmpc_ros.controllers.arena_constraints import ArenaConstraints
from dq_nmpc_ros.controllers.codegen import compile_function
from dq_nmpc_ros.controllers.ocp_definition import REFERENCE_SIZE
from dq_nmpc_ros.controllers.offset_free import offset_free_reference
from dq_nmpc_ros.controllers.qp_layout import QpLayout
from dq_nmpc_ros.vehicles.dynamics import DISTURBANCE_SIZE

#: Inputs and outputs of the linearization function, in order.
INPUTS = ('w', 'x0', 'refs', 'sqrt_w', 'sqrt_wn', 'bounds', 'norm_bounds', 'lam_a', 'lam_x',
          'disturbance')
OUTPUTS = ('H', 'g', 'A', 'lba', 'uba', 'lbx', 'ubx', 'cost', 'kkt', 'gaps', 'jac_x', 'jac_u')
#: The extra input with an arena (:mod:`.arena_constraints`): its bounds and slack weights.
ARENA_INPUT = 'arena'
#: Outputs of the values function (:meth:`Linearization._values_function`), a subset of OUTPUTS.
VALUE_OUTPUTS = ('lba', 'uba', 'lbx', 'ubx', 'cost')
#: The extra output of ``sqp_hessian: exact``: the Lagrangian's Hessian, H's sparsity.
LAGRANGIAN_HESSIAN = 'H_lagrangian'


def _cost_hessian(residual, variables):
    """The exact Hessian of ``½|residual|²`` in ``variables``, dense (SX)."""
    return ca.densify(ca.hessian(0.5 * ca.sumsqr(residual), variables)[0])


class Linearization(QpLayout):
    """Builds the QP data of one SQP iteration for an OCP definition."""

    def __init__(self, ocp, compile_code=True):
        self.ocp = ocp
        config = ocp.config
        self.N = N = config.horizon_steps
        self.nx = nx = ocp.nx
        self.nu = nu = ocp.nu
        self.nz = nx + nu
        self.nw = N * self.nz + nx
        self.unit_norm = config.unit_norm
        self.hessian = config.sqp_hessian
        # Large errors need the exact cost's Hessian apart only when H is not that already.
        self.large_error_exact_cost = (config.large_error_exact_cost
                                       and self.hessian != 'exact_cost')
        self.nh = 1 if self.unit_norm in ('equality', 'inequality') else 0
        self._init_arena(ocp)
        self.stage_weight_size = len(ocp.stage_weights()) + 1
        self.terminal_weight_size = len(ocp.terminal_weights()) + 1
        stage, terminal = self._stage_functions()
        self.function = self._horizon_function(stage, terminal)
        self.values = self._values_function()
        self.cost_hessian = self._cost_hessian_function() if self.large_error_exact_cost else None
        self.compiled = False
        if compile_code:
            compiled = compile_function(self.function)
            self.compiled = compiled is not self.function
            self.function = compiled
            self.values = compile_function(self.values)
            if self.cost_hessian is not None:
                self.cost_hessian = compile_function(self.cost_hessian)
        lbu, ubu = ocp.input_bounds()
        lbs, ubs = ocp.state_bounds()
        self.lbu, self.ubu, self.lbs, self.ubs = lbu, ubu, lbs, ubs
        self.sparsity_h = self.function.sparsity_out(0)
        self.sparsity_a = self.function.sparsity_out(2)

    def _init_arena(self, ocp):
        """The arena's constraints (:mod:`.arena_constraints`), or none (``arena`` None)."""
        self.arena = (None if ocp.arena is None
                      else ArenaConstraints(ocp, self.N, self.nx, self.nu))
        #: General rows per node 1..N: the unit-norm row, then the arena's (DQ-NMPC).
        self.na = 0 if self.arena is None else self.arena.rows_per_node
        self.ng = self.nh + self.na
        if self.na:
            self.arena.rows = np.concatenate(self.arena_rows())
        self.input_names = INPUTS + ((ARENA_INPUT,) if self.arena is not None else ())

    # --- symbolic construction ------------------------------------------------------
    def _residual(self, error, sqrt_weights, x):
        """Weighted residual, with the soft unit-norm penalty as its last entry."""
        n = error.shape[0]
        penalty = self.ocp.unit_norm_residual(x) - 1.0 if self.unit_norm == 'soft' else 0.0
        return ca.vertcat(sqrt_weights[0:n] * error, sqrt_weights[n] * penalty)

    def _stage_functions(self):
        ocp = self.ocp
        x = ca.SX.sym('x', self.nx)
        u = ca.SX.sym('u', self.nu)
        x_next = ca.SX.sym('x_next', self.nx)
        ref = ca.SX.sym('ref', REFERENCE_SIZE)
        disturbance = ca.SX.sym('disturbance', DISTURBANCE_SIZE)
        sqrt_w = ca.SX.sym('sqrt_w', self.stage_weight_size)
        sqrt_wn = ca.SX.sym('sqrt_wn', self.terminal_weight_size)
        z = ca.vertcat(x, u)
        x_plus = ocp.discrete_dynamics(x, u, disturbance)
        ref_d = offset_free_reference(ref, disturbance)
        residual = self._residual(ocp.stage_residual(x, u, ref_d), sqrt_w, x)
        jac = ca.jacobian(residual, z)
        norm_value = ocp.unit_norm_residual(x) - 1.0
        inputs = [x, u, x_next, ref, sqrt_w, disturbance]
        outputs = [x_plus - x_next, ca.jacobian(x_plus, x), ca.jacobian(x_plus, u),
                   self._hessian(residual, jac, z), ca.mtimes(jac.T, residual), norm_value,
                   ca.jacobian(norm_value, x), 0.5 * ca.sumsqr(residual)]
        if self.hessian == 'exact':
            # The Lagrangian of this stage: the gap row is x_plus - x_next, its multiplier
            # lam_gap (the QP's sign convention: ∇f + Aᵀλ = 0).
            lam_gap = ca.SX.sym('lam_gap', self.nx)
            inputs.append(lam_gap)
            lagrangian = 0.5 * ca.sumsqr(residual) + ca.dot(lam_gap, x_plus)
            outputs.append(ca.densify(ca.hessian(lagrangian, z)[0]))
        stage = ca.Function('stage', inputs, outputs)
        residual_n = self._residual(
            ocp.terminal_residual(x, offset_free_reference(ref, disturbance)), sqrt_wn, x)
        jac_n = ca.jacobian(residual_n, x)
        # The same model and cost, without derivatives, for a reference NLP solver.
        self.stage_model = ca.Function('stage_model', [x, u, ref, sqrt_w, disturbance],
                                       [x_plus, 0.5 * ca.sumsqr(residual), norm_value])
        self.terminal_model = ca.Function('terminal_model', [x, ref, sqrt_wn, disturbance],
                                          [0.5 * ca.sumsqr(residual_n), norm_value])
        # The cost's exact Hessians (dense), for the controller's solves from large errors.
        self._stage_cost_hessian = ca.Function(
            'stage_cost_hessian', [x, u, ref, sqrt_w, disturbance],
            [_cost_hessian(residual, z)])
        self._terminal_cost_hessian = ca.Function(
            'terminal_cost_hessian', [x, ref, sqrt_wn, disturbance],
            [_cost_hessian(residual_n, x)])
        outputs = [self._hessian(residual_n, jac_n, x), ca.mtimes(jac_n.T, residual_n),
                   norm_value, ca.jacobian(norm_value, x), 0.5 * ca.sumsqr(residual_n)]
        if self.hessian == 'exact':
            outputs.append(_cost_hessian(residual_n, x))
        terminal = ca.Function('terminal', [x, ref, sqrt_wn, disturbance], outputs)
        return stage, terminal

    def _hessian(self, residual, jac, variables):
        """Gauss-Newton ``JᵀJ`` (dense per stage with ``exact``), or ``exact_cost``'s Hessian.

        ``exact_cost``'s is dense per stage (the solver convexifies each block) and has no
        dynamics' second-order terms; ``exact`` adds the Lagrangian's as a second output.
        """
        if self.hessian == 'exact_cost':
            return _cost_hessian(residual, variables)
        if self.hessian == 'exact' or self.large_error_exact_cost:
            # dense blocks, the layout of the Lagrangian's and the exact cost's (swapped in)
            return ca.densify(ca.mtimes(jac.T, jac))
        return ca.mtimes(jac.T, jac)

    def _horizon_function(self, stage, terminal):
        N, nx, nu, nz = self.N, self.nx, self.nu, self.nz
        w = ca.MX.sym('w', self.nw)
        x0 = ca.MX.sym('x0', nx)
        refs = ca.MX.sym('refs', REFERENCE_SIZE, N + 1)
        sqrt_w = ca.MX.sym('sqrt_w', self.stage_weight_size)
        sqrt_wn = ca.MX.sym('sqrt_wn', self.terminal_weight_size)
        bounds = ca.MX.sym('bounds', 4, max(nx, nu))  # rows: lbu, ubu, lbs, ubs (padded)
        norm_bounds = ca.MX.sym('norm_bounds', 2)
        n_rows = N * nx + N * self.ng
        lam_a = ca.MX.sym('lam_a', n_rows)
        lam_x = ca.MX.sym('lam_x', self.nw)
        disturbance = ca.MX.sym('disturbance', DISTURBANCE_SIZE, N)
        arena = (ca.MX.sym(ARENA_INPUT, 4, self.arena.count) if self.arena is not None
                 else None)

        z = ca.reshape(w[0:N * nz], nz, N)
        xs, us = z[0:nx, :], z[nx:nz, :]
        x_last = w[N * nz:]
        x_next = ca.horzcat(xs[:, 1:], x_last)
        multipliers = ([ca.horzcat(*[lam_a[rows.tolist()] for rows in self.gap_rows()])]
                       if self.hessian == 'exact' else [])
        gaps, jac_x, jac_u, hess, grad, h, jac_h, costs, *lagrangian = stage.map(N)(
            xs, us, x_next, refs[:, 0:N], sqrt_w, disturbance, *multipliers)
        hess_n, grad_n, h_n, jac_h_n, cost_n, *lagrangian_n = terminal(
            x_last, refs[:, N], sqrt_wn, disturbance[:, N - 1])

        def blocks(stage_blocks, terminal_block):
            return ca.diagcat(*[stage_blocks[:, k * nz:(k + 1) * nz] for k in range(N)],
                              terminal_block)

        hessian = blocks(hess, hess_n)
        nodes = ca.horzcat(xs[:, 1:], x_last)  # the nodes 1..N
        if self.hessian == 'exact_cost' and self.na:
            hessian = self._with_arena_curvature(hessian, nodes, lam_a)
        extra_outputs = [blocks(lagrangian[0], lagrangian_n[0])] if lagrangian else []
        if extra_outputs and self.na:
            extra_outputs[0] = extra_outputs[0] + self.arena.curvature(nodes, lam_a)
        gradient = ca.vertcat(ca.vec(grad), grad_n)

        jac_p = self.arena.jacobians(nodes) if self.na else None
        a_matrix = self._constraint_matrix(jac_x, jac_u, jac_h, jac_h_n, jac_p)
        lba, uba, lower_w, upper_w = self._bounds(w, x0, bounds, norm_bounds, gaps, h, h_n,
                                                  arena, nodes)
        cost = self._with_penalty(ca.sum2(costs) + cost_n, lba, uba, lower_w, upper_w, arena)
        kkt = self._kkt(gradient, a_matrix, lba, uba, lower_w, upper_w, lam_a, lam_x, gaps,
                        arena)
        name = f'lin_{self.ocp.name}_n{N}_{self.unit_norm}_{self.hessian}'
        if self.arena is not None:
            name += f'_arena{"".join(str(a) for a in self.arena.axes)}'
        function = ca.Function(
            name, [w, x0, refs, sqrt_w, sqrt_wn, bounds, norm_bounds, lam_a, lam_x, disturbance,
                   *([arena] if arena is not None else [])],
            [hessian, gradient, a_matrix, lba, uba, lower_w, upper_w, cost, kkt, gaps, jac_x,
             jac_u, *extra_outputs], list(self.input_names),
            list(OUTPUTS) + [LAGRANGIAN_HESSIAN] * len(extra_outputs))
        if extra_outputs and function.sparsity_out(LAGRANGIAN_HESSIAN) != hessian.sparsity():
            raise RuntimeError("H_lagrangian: its layout differs from the linearization's H")
        return function

    def _with_arena_curvature(self, hessian, nodes, lam_a):
        """An exact cost's Hessian plus DQ-NMPC's arena rows' curvature ``Σ λᵀ∇²p`` (MX).

        The rows are bilinear in q̂ and their multipliers reach ~1e4: without their curvature
        the exact-cost SQP iterations diverged from a pose held 2.5 m below a reference above
        the ceiling (the iterates' gaps grew about 1.3x per iteration), with it they stay
        converged (docs/flight.md). ``lam_a``: the last QP's multipliers (``lam_a`` input).
        """
        return hessian + self.arena.curvature(nodes, lam_a)

    def _with_penalty(self, cost, lba, uba, lower_w, upper_w, arena):
        """``cost`` plus the arena's slack penalty at the point (``cost`` itself without one)."""
        if self.arena is None:
            return cost
        return cost + self.arena.penalty(*self.arena.margins(lba, uba, lower_w, upper_w), arena)

    def _stack_constraint_rows(self, jac_x, jac_u, jac_h, jac_h_n, jac_p=None):
        """A from the stage Jacobians, block by block (rows: module docstring).

        Any CasADi matrix type; :meth:`_constraint_matrix` runs it once on numbered DM nonzeros.
        ``jac_p`` (na, N nx): the arena rows' Jacobians of nodes 1..N (DQ-NMPC), or None.
        """
        N, nx, nu, nz, nh, na = self.N, self.nx, self.nu, self.nz, self.nh, self.na
        zeros = type(jac_x)
        minus_eye = -zeros.eye(nx)
        rows = []
        for k in range(N):
            left = zeros(nx, k * nz)
            right = zeros(nx, self.nw - (k + 1) * nz - nx)
            block = ca.horzcat(jac_x[:, k * nx:(k + 1) * nx], jac_u[:, k * nu:(k + 1) * nu])
            rows.append(ca.horzcat(left, block, minus_eye, right))
            if nh and k > 0:
                rows.append(ca.horzcat(zeros(nh, k * nz), jac_h[:, k * nx:(k + 1) * nx],
                                       zeros(nh, self.nw - k * nz - nx)))
            if na and k > 0:
                rows.append(ca.horzcat(zeros(na, k * nz), jac_p[:, (k - 1) * nx:k * nx],
                                       zeros(na, self.nw - k * nz - nx)))
        if nh:
            rows.append(ca.horzcat(zeros(nh, N * nz), jac_h_n))
        if na:
            rows.append(ca.horzcat(zeros(na, N * nz), jac_p[:, (N - 1) * nx:]))
        return ca.vertcat(*rows)

    def _constraint_matrix(self, jac_x, jac_u, jac_h, jac_h_n, jac_p=None):
        """A (MX) as one gather of the stage Jacobians' nonzeros and the constant -1.

        :meth:`_stack_constraint_rows` generated as it is (slices and concatenations) cost
        ~7 µs more of DQ-NMPC's ~100 µs linearization at N = 20 (measured); run once on
        numbered nonzeros (DM), it gives A's sparsity and where each nonzero comes from.
        """
        parts = [jac_x, jac_u, jac_h, jac_h_n] + ([jac_p] if jac_p is not None else [])
        numbered, count = [], 0
        for part in parts:
            nnz = part.sparsity().nnz()
            numbered.append(ca.DM(part.sparsity(), np.arange(count + 1, count + nnz + 1)))
            count += nnz
        traced = self._stack_constraint_rows(*numbered)
        labels = np.asarray(traced.nonzeros())
        # label k > 0: nonzero k - 1 of the stacked Jacobians; -1: the constant (slot count)
        source = np.where(labels > 0, labels - 1, count).astype(int)
        stacked = ca.vertcat(*[ca.vec(part.nz[:]) for part in parts], ca.MX(-1.0))
        return ca.MX(traced.sparsity(), stacked[source.tolist()])

    def _bounds(self, w, x0, bounds, norm_bounds, gaps, h, h_n, arena=None, nodes=None):
        """The QP's row bounds (lba, uba) and step bounds (lbx, ubx) at ``w``.

        Rows: each stage's gap row (``-gap`` on both sides), then its unit-norm row if any
        and its arena rows if any (stages 1..N). The first state's step is pinned to
        ``x0 - x_0``. ``arena``: the arena input (or None), ``nodes`` (nx, N) the states of
        nodes 1..N.
        """
        N, nx, nu, nh, na = self.N, self.nx, self.nu, self.nh, self.na
        positions = self.arena.positions(nodes) if na else None
        lower, upper = [], []
        for k in range(N):
            lower.append(-gaps[:, k])
            upper.append(-gaps[:, k])
            if nh and k > 0:
                lower.append(norm_bounds[0] - h[:, k])
                upper.append(norm_bounds[1] - h[:, k])
            if na and k > 0:
                lower.append(arena[0, :].T - positions[:, k - 1])
                upper.append(arena[1, :].T - positions[:, k - 1])
        if nh:
            lower.append(norm_bounds[0] - h_n)
            upper.append(norm_bounds[1] - h_n)
        if na:
            lower.append(arena[0, :].T - positions[:, N - 1])
            upper.append(arena[1, :].T - positions[:, N - 1])
        lbu, ubu = bounds[0, 0:nu].T, bounds[1, 0:nu].T
        lbs, ubs = bounds[2, 0:nx].T, bounds[3, 0:nx].T
        if self.arena is not None and self.arena.boxes:
            lbs, ubs = self.arena.state_bounds(lbs, ubs, arena)
        lower_w = ca.vertcat(ca.repmat(ca.vertcat(lbs, lbu), N, 1), lbs) - w
        upper_w = ca.vertcat(ca.repmat(ca.vertcat(ubs, ubu), N, 1), ubs) - w
        step_x0 = x0 - w[0:nx]
        lower_w = ca.vertcat(step_x0, lower_w[nx:])
        upper_w = ca.vertcat(step_x0, upper_w[nx:])
        return ca.vertcat(*lower), ca.vertcat(*upper), lower_w, upper_w

    def _values_function(self):
        """The cost and the QP's bounds at ``w``, without derivatives (:data:`VALUE_OUTPUTS`).

        What a line search needs at a trial point, at a fraction of the linearization's cost.
        Inputs: the linearization's, less the multipliers.
        """
        N = self.N
        symbols, xs, us, x_last = self._point_symbols()
        refs, disturbance = symbols['refs'], symbols['disturbance']
        x_plus, costs, h = self.stage_model.map(N)(xs, us, refs[:, 0:N], symbols['sqrt_w'],
                                                   disturbance)
        cost_n, h_n = self.terminal_model(x_last, refs[:, N], symbols['sqrt_wn'],
                                          disturbance[:, N - 1])
        nodes = ca.horzcat(xs[:, 1:], x_last)
        gaps = x_plus - nodes
        arena = symbols.get(ARENA_INPUT)
        bounds = self._bounds(symbols['w'], symbols['x0'], symbols['bounds'],
                              symbols['norm_bounds'], gaps, h, h_n, arena, nodes)
        cost = self._with_penalty(ca.sum2(costs) + cost_n, *bounds, arena)
        return ca.Function(f'values_{self.function.name()}', list(symbols.values()),
                           [*bounds, cost], list(symbols), list(VALUE_OUTPUTS))

    def _cost_hessian_function(self):
        """The cost's exact Hessian of the whole horizon in H's (dense-block) layout.

        Inputs: the values function's (the linearization's, less the multipliers; with DQ-NMPC's
        arena rows also ``lam_a``, for their curvature: :meth:`_with_arena_curvature`); output
        ``H``. For the solves from large errors (its blocks are convexified before the QP).
        """
        N, nz = self.N, self.nz
        symbols, xs, us, x_last = self._point_symbols(lam_a=bool(self.na))
        refs, disturbance = symbols['refs'], symbols['disturbance']
        stages = self._stage_cost_hessian.map(N)(xs, us, refs[:, 0:N], symbols['sqrt_w'],
                                                 disturbance)
        terminal = self._terminal_cost_hessian(x_last, refs[:, N], symbols['sqrt_wn'],
                                               disturbance[:, N - 1])
        hessian = ca.diagcat(*[stages[:, k * nz:(k + 1) * nz] for k in range(N)], terminal)
        if self.na:
            hessian = self._with_arena_curvature(hessian, ca.horzcat(xs[:, 1:], x_last),
                                                 symbols['lam_a'])
        if hessian.sparsity() != self.function.sparsity_out('H'):
            raise RuntimeError("cost_hessian: its layout differs from the linearization's H")
        return ca.Function(f'cost_hessian_{self.function.name()}', list(symbols.values()),
                           [hessian], list(symbols), ['H'])

    def _point_symbols(self, lam_a=False):
        """Symbols of the inputs less the multipliers (but ``lam_a`` if asked), w's parts.

        -> (symbols by name, states (nx, N), inputs (nu, N), last state (nx,)).
        """
        N, nx, nz = self.N, self.nx, self.nz
        left_out = ('lam_x',) if lam_a else ('lam_a', 'lam_x')
        symbols = {name: ca.MX.sym(name, self.function.sparsity_in(name))
                   for name in self.input_names if name not in left_out}
        z = ca.reshape(symbols['w'][0:N * nz], nz, N)
        return symbols, z[0:nx, :], z[nx:nz, :], symbols['w'][N * nz:]

    def _kkt(self, gradient, a_matrix, lba, uba, lower_w, upper_w, lam_a, lam_x, gaps,
             arena=None):
        """KKT residuals (4,) at Δw = 0: see the module docstring (arena: its own module's)."""
        nx, nh = self.nx, self.nh
        cap = self.ocp.config.qp_inf

        def inf_norm(v):
            return ca.mmax(ca.fabs(v)) if v.numel() else ca.MX(0)

        # λᵀA, not Aᵀλ: the same sums in the same order, without transposing A (~10 µs)
        stationarity = inf_norm(gradient + ca.mtimes(lam_a.T, a_matrix).T + lam_x)
        equality = ca.fmax(inf_norm(gaps), inf_norm(lower_w[0:nx]))
        # The bounds after x_0's; the arena's boxes (soft) apart.
        hard = slice(nx, None) if self.arena is None else self.hard_entries().tolist()
        inequality = ca.fmax(ca.mmax(ca.vertcat(lower_w[hard], -upper_w[hard])), 0)
        slack_up = ca.fmin(upper_w[hard], cap)
        slack_low = ca.fmin(-lower_w[hard], cap)
        complementarity = ca.fmax(ca.mmax(ca.fmax(lam_x[hard], 0) * slack_up),
                                  ca.mmax(ca.fmax(-lam_x[hard], 0) * slack_low))
        if self.arena is not None:
            soft_stationarity, soft_complementarity = self.arena.kkt_terms(
                *self.arena.margins(lba, uba, lower_w, upper_w),
                self.arena.multipliers(lam_a, lam_x), arena, cap)
            stationarity = ca.fmax(stationarity, soft_stationarity)
            complementarity = ca.fmax(complementarity, soft_complementarity)
        if nh:
            rows = self.norm_rows()
            norm_low, norm_up = lba[rows], uba[rows]
            if self.unit_norm == 'equality':
                equality = ca.fmax(equality, inf_norm(norm_low))
            else:
                inequality = ca.fmax(inequality, ca.fmax(ca.mmax(ca.fmax(norm_low, 0)),
                                                         ca.mmax(ca.fmax(-norm_up, 0))))
                lam_rows = lam_a[rows]
                complementarity = ca.fmax(complementarity, ca.fmax(
                    ca.mmax(ca.fmax(lam_rows, 0) * ca.fmin(norm_up, cap)),
                    ca.mmax(ca.fmax(-lam_rows, 0) * ca.fmin(-norm_low, cap))))
        return ca.vertcat(stationarity, equality, inequality, complementarity)
