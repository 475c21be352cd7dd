"""QP back ends for the Gauss-Newton step, chosen by name.

All of them solve the same QP in ``Δw`` (see :mod:`.linearization`) and return
the step with multipliers in CasADi's convention, ``H Δw + g + Aᵀ λ_a + λ_x = 0``:

- ``hpipm``: the sparse OCP-structured QP, HPIPM's Riccati interior point, called
  through :mod:`.hpipm_direct` (persistent workspace) or CasADi's conic interface;
- ``daqp``: DAQP (dense active set) on the QP condensed onto the inputs, whose
  Hessian is positive definite; the sparse one is singular for the 8-number
  dual-quaternion state (a 6-number residual) and DAQP diverges on it;
- ``qrqp`` and ``osqp``: CasADi's other sparse plugins, for comparison.
"""

import dataclasses

import logging

import casadi as ca
import numpy as np

from dq_nmpc_ros.controllers import hpipm_direct
from dq_nmpc_ros.controllers.fastcall import BufferedFunction

LOG = logging.getLogger(__name__)
#: QP inputs that are outputs of the linearization (same arrays, no copies).
#: The message of a Newton QP refused by its curvature check, unsolved.
NOT_POSITIVE_DEFINITE = 'refused: a reduced Hessian is not positive definite'
SHARED = {'h': 'H', 'g': 'g', 'a': 'A', 'lba': 'lba', 'uba': 'uba', 'lbx': 'lbx', 'ubx': 'ubx'}


@dataclasses.dataclass
class QpSolution:
    """Result of one QP solve: step (nw,), multipliers, status, iterations (numpy copies)."""

    step: np.ndarray
    lam_a: np.ndarray
    lam_x: np.ndarray
    success: bool
    iterations: int
    message: str


def _failed(linearization, message):
    nan = np.full(linearization.nw, np.nan)
    return QpSolution(nan, np.zeros(linearization.sparsity_a.size1()),
                      np.zeros(linearization.nw), False, 0, message)


class DenseScatter:
    """Dense numpy matrices of one sparsity pattern from its nonzeros (CasADi's order).

    A numpy scatter with the pattern's indices found once: ``ca.DM(...).full()`` costs
    about 2.5 ms per call on the condensed QP's matrices.
    """

    def __init__(self, sparsity):
        rows, cols = sparsity.get_triplet()
        self.shape = (sparsity.size1(), sparsity.size2())
        self.index = (np.asarray(rows, dtype=int), np.asarray(cols, dtype=int))

    def __call__(self, nonzeros):
        """The (size1, size2) matrix whose nonzeros are ``nonzeros`` (nnz,)."""
        matrix = np.zeros(self.shape)
        matrix[self.index] = nonzeros
        return matrix


class _RetriedQp:
    """A QP back end whose failed solve is retried once by a more robust twin.

    HPIPM's fast modes occasionally fail on hard QPs (large errors); the retry in
    ``robust`` mode costs time only when it is needed.
    """

    primary = None
    retry = None
    #: The primary's twin with HPIPM's own (tight) mu0 and tolerance, for full SQP (or None).
    precise = None
    #: The precise twin with hpipm_newton_mu0, for the Newton QPs of sqp_hessian 'exact'.
    newton = None
    #: The BLASFEO build HPIPM runs on ('x64-haswell', 'generic'), or None (not HPIPM).
    blasfeo_build = None

    def solve(self, out, precise=False, newton=False, lam_x=None):
        """Solve the QP whose data the linearization just wrote into ``out`` -> QpSolution.

        ``precise``: use the tight twin (full SQP converges to its tolerance only on QPs
        solved tighter than the RTI's hpipm_tol_comp). ``newton``: the Hessian is the
        Lagrangian's and may be indefinite; a failure is final (the SQP falls back to
        Gauss-Newton), not retried in robust mode. ``lam_x`` (nw,): the iterate's bound
        multipliers; with ``newton``, a back end that can check the QP's curvature first
        (:meth:`newton_curvature_ok`) refuses a QP that fails, without solving it
        (iterations 0, message :data:`NOT_POSITIVE_DEFINITE`).
        """
        chosen = self.precise if precise and self.precise else self.primary
        if newton and self.newton is not None:
            chosen = self.newton
            if lam_x is not None and not self.newton_curvature_ok(lam_x):
                return _failed(self.lin, NOT_POSITIVE_DEFINITE)
        solution = self._solve(chosen)
        if not solution.success and not newton and self.retry is not None:
            retried = self._solve(self.retry)
            retried.iterations += solution.iterations
            retried.message = f'retried in robust mode after: {solution.message}'
            if retried.success:
                return retried
        return solution

    def newton_curvature_ok(self, lam_x):
        """Whether the Newton QP now in the outputs is worth solving (no check here: True)."""
        return True


class SparseQp(_RetriedQp):
    """A CasADi conic plugin on the sparse QP (HPIPM with the OCP structure, qrqp, osqp)."""

    def __init__(self, linearization, plugin, config, lin_outputs):
        self.plugin = plugin
        self.lin = linearization
        shared = {name: lin_outputs[key] for name, key in SHARED.items()}
        self.solver = self._conic(config, config.hpipm_mode)
        self.primary = BufferedFunction(self.solver, shared)
        if plugin == 'hpipm':
            self.blasfeo_build = 'generic'  # CasADi's own HPIPM
            self.precise = BufferedFunction(
                self._conic(config, precise_mode(config.hpipm_mode), True), shared)
            if config.sqp_hessian == 'exact':
                self.newton = BufferedFunction(
                    self._conic(config, precise_mode(config.hpipm_mode), True, True), shared)
            if config.hpipm_mode != 'robust':
                self.retry = BufferedFunction(self._conic(config, 'robust'), shared)

    def _conic(self, config, hpipm_mode, precise=False, newton=False):
        plugin, linearization = self.plugin, self.lin
        options = {'error_on_fail': False}
        if plugin == 'hpipm':
            options.update(linearization.structure())
            options['inf'] = config.qp_inf
            hpipm = hpipm_options(config, hpipm_mode, precise, newton)
            if 'tol_comp' in hpipm:  # CasADi takes HPIPM's struct field names
                hpipm['res_m_max'] = hpipm.pop('tol_comp')
            hpipm.pop('ric_alg', None)  # not among CasADi's options: see make_qp
            options['hpipm'] = {'mode': hpipm_mode, **hpipm}
        elif plugin == 'osqp':
            options['osqp'] = {'verbose': False, 'max_iter': 50 * config.qp_max_iter,
                               'eps_abs': 1e-8, 'eps_rel': 1e-8, 'polish': True}
        elif plugin == 'qrqp':
            options.update({'print_iter': False, 'print_header': False,
                            'max_iter': config.qp_max_iter * 20})
        twin = ('_precise' if precise else '') + ('_newton' if newton else '')
        name = f'qp_{plugin}_{hpipm_mode}{twin}'
        return ca.conic(name, plugin, {
            'h': linearization.sparsity_h, 'a': linearization.sparsity_a}, options)

    def _solve(self, call):
        try:
            call()
        except RuntimeError as error:  # CasADi refuses ill-posed data (NaN or crossed bounds)
            return _failed(self.lin, str(error).splitlines()[-1][:200])
        stats = call.stats()
        result = call.outputs
        step = result['x'].copy()
        success = bool(stats.get('success', False)) and bool(np.all(np.isfinite(step)))
        return QpSolution(step, result['lam_a'].copy(), result['lam_x'].copy(), success,
                          int(stats.get('iter_count', -1) or 0),
                          str(stats.get('return_status', stats.get('unified_return_status', ''))))


#: DAQP with a Newton Hessian: eigenvalue floor of the condensed Hessian, relative to its
#: largest. sqp-iterations, with the augmentation: DQ-NMPC 20/20 at 1e-12; at 1e-8 a pose's
#: last iterations mirrored eigenvalues of -1.4e3 (largest 2.8e8) and converged linearly.
NEWTON_EIGENVALUE_FLOOR = 1e-12
#: DAQP with a Newton Hessian: weights, relative to the largest eigenvalue, tried in turn
#: on the active constraints' curvature (:func:`convexified_newton_qp`).
AUGMENTATION_WEIGHTS = (1e-3, 1e-2, 1e-1, 1.0)


def _mirrored(matrix, relative_floor):
    """Symmetric ``matrix`` with eigenvalues ``max(|λ|, floor · λ_max)``; unchanged if PD."""
    values, vectors = np.linalg.eigh(matrix)
    floor = relative_floor * max(values[-1], 1e-300)
    if values[0] >= floor:
        return matrix
    return (vectors * np.maximum(np.abs(values), floor)) @ vectors.T


def convexified_newton_qp(hessian, gradient, rows, lower, upper, active):
    """A positive definite Newton QP ``(H, g)`` with, where it can, the same solution.

    The QP is ``min ½ xᵀ hessian x + gradientᵀ x`` s.t. ``lower <= rows x <= upper``;
    shapes (n, n), (n,), (m, n), (m,), (m,), and ``active`` (m,) the signs of the last QP's
    multipliers (CasADi's: + upper bound active, - lower, 0 inactive; equalities count as
    active). Returns ``(hessian, gradient)`` themselves when the Hessian's smallest
    eigenvalue is at least :data:`NEWTON_EIGENVALUE_FLOOR` times its largest.

    Where active constraints fix a direction, HPIPM's barrier supplies its curvature; an
    active-set solver needs it in the Hessian. So ``ρ Σ (aᵢᵀx - bᵢ)²`` (rows normalized, bᵢ
    the active side) is added: zero on that face, so the solution is unchanged while the
    active set holds, and Newton's convergence is kept (without it DAQP converged on 12/20
    and 17/20 sqp-iterations poses). ρ takes :data:`AUGMENTATION_WEIGHTS` times the largest
    eigenvalue in turn until the Hessian is positive definite; failing that, its eigenvalues
    are mirrored (:func:`_mirrored`) and the gradient kept.
    """
    values = np.linalg.eigvalsh(hessian)
    scale = max(values[-1], 1e-300)
    floor = NEWTON_EIGENVALUE_FLOOR * scale
    if values[0] >= floor:
        return hessian, gradient
    active = np.where(lower == upper, 1.0, np.sign(active))
    chosen = active != 0
    targets = np.where(active > 0, upper, lower)[chosen]
    if chosen.any() and np.all(np.isfinite(targets)):
        norms = np.maximum(np.linalg.norm(rows[chosen], axis=1), 1e-300)
        normalized, targets = rows[chosen] / norms[:, None], targets / norms
        curvature, pull = normalized.T @ normalized, normalized.T @ targets
        for weight in AUGMENTATION_WEIGHTS:
            augmented = hessian + weight * scale * curvature
            if np.linalg.eigvalsh(augmented)[0] >= floor:
                return augmented, gradient - weight * scale * pull
    return _mirrored(hessian, NEWTON_EIGENVALUE_FLOOR), gradient


def precise_mode(mode):
    """HPIPM mode of the full SQP's tight twin of a QP in ``mode``.

    'speed_abs' stops on the duality measure alone, without computing the residuals, so
    its stationarity can stall: on a sqp-iterations pose it stayed at 7e-4 for 40 SQP
    iterations, where 'speed' (the same algorithm, residuals checked) converged in 9.
    """
    return 'speed' if mode == 'speed_abs' else mode


def hpipm_options(config, mode, precise=False, newton=False):
    """HPIPM options beyond the mode ``mode`` (names of HPIPM's ``d_ocp_qp_ipm_arg_set``).

    comp_dual_sol_eq: the fast modes skip the equality multipliers otherwise, and the KKT
    residuals need them. ric_alg 0 with ``sqp_hessian: exact``. mu0 and tol_comp
    (config.hpipm_mu0, hpipm_tol_comp) apply to the fast modes; the 'robust' retry and the
    ``precise`` twin keep HPIPM's own values, except that ``newton`` (the precise twin of the
    Newton QPs) starts at config.hpipm_newton_mu0. The precise twins stop at
    config.sqp_qp_max_iter iterations, the others at qp_max_iter.
    """
    options = {'iter_max': config.sqp_qp_max_iter if precise else config.qp_max_iter,
               'comp_dual_sol_eq': 1}
    if config.sqp_hessian == 'exact':
        # Classical Riccati: needs only each stage's reduced Hessian R + BᵀPB positive
        # definite, which the Lagrangian's Hessian meets near a strict minimum; the
        # square-root one factorizes P and each full stage block, which it does not.
        options['ric_alg'] = 0
    if mode != 'robust' and not precise:
        options.update(mu0=config.hpipm_mu0, tol_comp=config.hpipm_tol_comp)
    if newton:
        options['mu0'] = config.hpipm_newton_mu0
    return options


class DirectHpipmQp(_RetriedQp):
    """HPIPM through :mod:`.hpipm_direct`: the same QP, without CasADi's per-call set-up.

    Data CasADi's interface would refuse (non-finite numbers, crossed bounds) is refused
    by the binding before HPIPM sees it. 'robust' mode (the retry, or the primary if
    configured) runs on the generic BLASFEO build: the Haswell build's HPIPM (a newer
    version) ends in MAX_ITER or MIN_STEP in robust mode on most recorded flight QPs that
    the generic one solves in 3 iterations.
    """

    def __init__(self, linearization, config, lin_outputs, library):
        self.lin = linearization
        self.out = lin_outputs

        def make(mode, precise=False, newton=False):
            chosen = library
            if mode == 'robust' and library.hpipm_build.name != 'generic':
                chosen = hpipm_direct.load_library('generic') or library
            return hpipm_direct.DirectHpipm(chosen, linearization, lin_outputs, mode,
                                            hpipm_options(config, mode, precise, newton),
                                            config.qp_inf, soft_rates)

        soft_rates = (config.body_rate_slack_l1, config.body_rate_slack_l2)

        self.primary = make(config.hpipm_mode)
        self.precise = make(precise_mode(config.hpipm_mode), precise=True)
        if config.sqp_hessian == 'exact':
            self.newton = make(precise_mode(config.hpipm_mode), precise=True, newton=True)
        self.blasfeo_build = self.primary.build.name
        if config.hpipm_mode != 'robust':
            self.retry = make('robust')

    def _solve(self, solver):
        success, iterations, message = solver.solve()  # refuses non-finite or crossed data
        step = solver.step.copy()
        success = success and bool(np.all(np.isfinite(step)))
        return QpSolution(step, solver.lam_a.copy(), solver.lam_x.copy(), success, iterations,
                          message)

    def newton_curvature_ok(self, lam_x):
        """The binding's Riccati check (hpipm_direct), the bounds active in ``lam_x`` held."""
        return self.newton.reduced_hessians_positive_definite(lam_x)


class CondensedDaqp:
    """DAQP on the QP condensed onto the input steps (Δu_0 ... Δu_{N-1})."""

    def __init__(self, linearization, config):
        self.lin = linearization
        lin = linearization
        self.N, self.nx, self.nu, self.nz, self.nh = lin.N, lin.nx, lin.nu, lin.nz, lin.nh
        self.n_inputs = self.N * self.nu
        self.input_index = np.concatenate(
            [k * self.nz + self.nx + np.arange(self.nu) for k in range(self.N)])
        bounded = np.isfinite(lin.lbs) | np.isfinite(lin.ubs)
        self.state_index = np.concatenate(
            [k * self.nz + np.flatnonzero(bounded) for k in range(1, self.N)]
            + [self.N * self.nz + np.flatnonzero(bounded)]).astype(int)
        n_general = len(self.state_index) + self.N * self.nh
        self.dense = {'H': DenseScatter(lin.sparsity_h), 'A': DenseScatter(lin.sparsity_a),
                      **{name: DenseScatter(lin.function.sparsity_out(name))
                         for name in ('jac_x', 'jac_u')}}
        # Signs of the last QP's multipliers, inputs then general rows (none active at first).
        self._active = np.zeros(self.n_inputs + n_general)
        self.solver = ca.conic('qp_daqp', 'daqp', {
            'h': ca.Sparsity.dense(self.n_inputs, self.n_inputs),
            'a': ca.Sparsity.dense(n_general, self.n_inputs)}, {'error_on_fail': False})

    def _affine_map(self, jac_x, jac_u, gaps, step_x0):
        """``Δw = M Δu + m`` from the linearized dynamics, shapes (nw, N nu), (nw,)."""
        nx, nu, nz, N = self.nx, self.nu, self.nz, self.N
        matrix = np.zeros((self.lin.nw, self.n_inputs))
        offset = np.zeros(self.lin.nw)
        x_matrix = np.zeros((nx, self.n_inputs))
        x_offset = step_x0.copy()
        for k in range(N):
            rows = slice(k * nz, k * nz + nx)
            matrix[rows] = x_matrix
            offset[rows] = x_offset
            matrix[k * nz + nx + np.arange(nu), k * nu + np.arange(nu)] = 1.0
            a_k = jac_x[:, k * nx:(k + 1) * nx]
            b_k = jac_u[:, k * nu:(k + 1) * nu]
            x_matrix = a_k @ x_matrix
            x_matrix[:, k * nu:(k + 1) * nu] += b_k
            x_offset = a_k @ x_offset + gaps[:, k]
        matrix[N * nz:] = x_matrix
        offset[N * nz:] = x_offset
        return matrix, offset

    def solve(self, out, precise=False, newton=False, lam_x=None):
        """Solve from the linearization's outputs (dict of nonzero arrays) -> QpSolution.

        ``precise`` and ``lam_x`` are accepted for the interface; DAQP is always solved to
        its tolerance.
        ``newton`` (an indefinite Hessian is possible): DAQP needs a positive definite
        condensed Hessian, which :func:`convexified_newton_qp` makes, on the active set of
        this solver's last QP.
        """
        lin = self.lin
        hessian = self.dense['H'](out['H'])
        gradient = out['g']
        lbx, ubx = out['lbx'], out['ubx']
        nx, N = self.nx, self.N
        jac_x = self.dense['jac_x'](out['jac_x'])
        jac_u = self.dense['jac_u'](out['jac_u'])
        gaps = out['gaps'].reshape((nx, N), order='F')
        if not (np.all(np.isfinite(hessian)) and np.all(np.isfinite(gradient))):
            return _failed(lin, 'non-finite QP data')
        matrix, offset = self._affine_map(jac_x, jac_u, gaps, lbx[:lin.nx])
        h_c = matrix.T @ hessian @ matrix
        g_c = matrix.T @ (hessian @ offset + gradient)
        rows_a, lower_a, upper_a = [], [], []
        if len(self.state_index):
            rows_a.append(matrix[self.state_index])
            lower_a.append(lbx[self.state_index] - offset[self.state_index])
            upper_a.append(ubx[self.state_index] - offset[self.state_index])
        a_full = self.dense['A'](out['A'])
        lba, uba = out['lba'], out['uba']
        norm_rows = np.asarray(self.lin.norm_rows(), dtype=int)
        if len(norm_rows):
            rows_a.append(a_full[norm_rows] @ matrix)
            shift = a_full[norm_rows] @ offset
            lower_a.append(lba[norm_rows] - shift)
            upper_a.append(uba[norm_rows] - shift)
        a_c = np.vstack(rows_a) if rows_a else np.zeros((0, self.n_inputs))
        lower_c = np.concatenate(lower_a) if lower_a else np.zeros(0)
        upper_c = np.concatenate(upper_a) if upper_a else np.zeros(0)
        h_c = 0.5 * (h_c + h_c.T)
        lower_u, upper_u = lbx[self.input_index], ubx[self.input_index]
        if newton:
            h_c, g_c = convexified_newton_qp(
                h_c, g_c, np.vstack([np.eye(self.n_inputs), a_c]),
                np.concatenate([lower_u, lower_c]), np.concatenate([upper_u, upper_c]),
                self._active)
        try:
            sol = self.solver(h=h_c, g=g_c, a=a_c, lba=lower_c, uba=upper_c,
                              lbx=lower_u, ubx=upper_u)
        except RuntimeError as error:
            return _failed(lin, str(error).splitlines()[-1][:200])
        stats = self.solver.stats()
        du = np.asarray(sol['x'].nonzeros())
        lam_inputs = np.asarray(sol['lam_x'].nonzeros())
        lam_general = np.asarray(sol['lam_a'].nonzeros())
        self._active = np.sign(np.concatenate([lam_inputs, lam_general]))
        step = matrix @ du + offset
        lam_x, lam_a = self._multipliers(hessian, gradient, a_full, step, lam_inputs,
                                         lam_general, norm_rows)
        success = bool(stats.get('success', False)) and bool(np.all(np.isfinite(step)))
        return QpSolution(step, lam_a, lam_x, success, int(stats.get('iter_count', -1) or 0),
                          str(stats.get('return_status', '')))

    def _multipliers(self, hessian, gradient, a_full, step, lam_inputs, lam_general, norm_rows):
        """Recover the sparse QP's multipliers from the condensed ones (backward sweep)."""
        lin, nx, nz, N = self.lin, self.nx, self.nz, self.N
        lam_x = np.zeros(lin.nw)
        lam_x[self.input_index] = lam_inputs
        n_state = len(self.state_index)
        lam_x[self.state_index] = lam_general[:n_state]
        lam_a = np.zeros(a_full.shape[0])
        lam_a[norm_rows] = lam_general[n_state:]
        residual = hessian @ step + gradient + lam_x + a_full.T @ lam_a
        gap_rows = self.lin.gap_rows()
        # Column of x_{k+1} holds -I from gap k and A_{k+1}ᵀ from gap k+1.
        lam_next = np.zeros(nx)
        for k in range(N - 1, -1, -1):
            cols = slice((k + 1) * nz, (k + 1) * nz + nx)
            lam_k = residual[cols] + (a_full[gap_rows[k + 1]][:, cols].T @ lam_next
                                      if k + 1 < N else 0.0)
            lam_a[gap_rows[k]] = lam_k
            lam_next = lam_k
        # x_0 is fixed by its bounds: its multiplier closes stationarity.
        full = hessian @ step + gradient + a_full.T @ lam_a + lam_x
        lam_x[:nx] -= full[:nx]
        return lam_x, lam_a


def make_qp(linearization, config, lin_outputs):
    """The QP back end named by ``config.qp_solver``, reading ``lin_outputs`` in place."""
    backend = _make_qp(linearization, config, lin_outputs)
    if (config.body_rate_slack_l1 > 0.0 or config.body_rate_slack_l2 > 0.0) and \
            not isinstance(backend, DirectHpipmQp):
        LOG.warning('soft body-rate bounds need the direct HPIPM binding; %s keeps them hard',
                    type(backend).__name__)
    if config.sqp_hessian == 'exact' and isinstance(backend, SparseQp) and \
            config.qp_solver == 'hpipm':
        LOG.warning("sqp_hessian 'exact' through CasADi's HPIPM interface runs the square-root "
                    'Riccati recursion (the classical one needs the direct binding): more '
                    'Newton steps fail and fall back to Gauss-Newton')
    return backend


def _make_qp(linearization, config, lin_outputs):
    if config.qp_solver == 'daqp':
        return CondensedDaqp(linearization, config)
    if config.qp_solver == 'hpipm' and config.hpipm_interface == 'direct':
        library = hpipm_direct.load_library(config.hpipm_build)
        if library is not None:
            return DirectHpipmQp(linearization, config, lin_outputs, library)
    return SparseQp(linearization, config.qp_solver, config, lin_outputs)
