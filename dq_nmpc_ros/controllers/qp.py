"""QP back ends for the Gauss-Newton step, chosen by name.

All of them solve the same QP in ``Δw`` (see :mod:`.linearization`) and return
the step with multipliers in CasADi's convention, ``H Δw + g + Aᵀ λ_a + λ_x = 0``:

- ``hpipm``: the sparse OCP-structured QP, HPIPM's Riccati interior point, called
  through :mod:`.hpipm_direct` (persistent workspace) or CasADi's conic interface;
- ``daqp``: DAQP on the QP condensed onto the inputs (:mod:`.condensed_qp`);
- ``qrqp`` and ``osqp``: CasADi's other sparse plugins, for comparison.
"""

import functools
import logging

import casadi as ca
import numpy as np

from dq_nmpc_ros.controllers import hpipm_direct
from dq_nmpc_ros.controllers.condensed_qp import CondensedDaqp
from dq_nmpc_ros.controllers.fastcall import BufferedFunction
from dq_nmpc_ros.controllers.qp_solution import QpBackend, QpSolution, failed_solution

LOG = logging.getLogger(__name__)
#: The message of a Newton QP refused by its curvature check, unsolved.
NOT_POSITIVE_DEFINITE = 'refused: a reduced Hessian is not positive definite'
#: The full SQP's HPIPM twins (precise, Newton) add this times (1 + |H_ii|) to the Hessian's
#: diagonal on x_0. Its box is pinned, so the QP's solution does not change (the binding takes
#: the term out of x_0's multipliers), but HPIPM's path does: the Lagrangian's x_0 block is
#: often indefinite (28 of 30 Newton QPs inspected that failed without it). On the same Newton
#: QPs (past the curvature check; sqp-iterations seeds 0-2), with / without: DQ-NMPC solved
#: 1194 / 1071 of 1403 (170 only with, 47 only without), in 10687 / 16864 iterations on the
#: 1024 both solved; baseline 718 / 695 of 919, 6900 / 9786. In the SQP, seeds 0-9 (200
#: poses), HPIPM iterations DQ-NMPC 105671 -> 77656 (199 -> 198/200 converged), baseline 62616
#: -> 48491 (199/200); seeds 10-19: 129281 -> 91013 (195 -> 198/200), 64280 -> 51052 (196 ->
#: 199/200). A factor of 10: 85131 / 52845, 1000: 86827 / 51691, 1e4: 92087 / 58627. The RTI's
#: QPs (Gauss-Newton) gain nothing: there it took 3 HPIPM iterations instead of 2.
FULL_SQP_X0_CURVATURE = 100.0
#: A full SQP with a tolerance: its iterations from an iterate whose KKT residuals are all
#: below this take their QPs on the N stages (:attr:`~.qp_solution.QpBackend.on_stages`),
#: not partially condensed (hpipm_sqp_blocks): the condensed QPs' solutions, expanded, are
#: accurate to about 1e-8 in
#: the N-stage KKT conditions, where a full SQP to 1e-8 stalled at 1.8e-8 and 4.3e-8 (100
#: iterations, max_iter) on two of test_exact_cost_hessian's poses that converge in 17 and 11
#: on the N stages. Solves to tolerances >= this stop before they switch.
CONDENSED_KKT_FLOOR = 1e-6
#: QP inputs that are outputs of the linearization (same arrays, no copies).
SHARED = {'h': 'H', 'g': 'g', 'a': 'A', 'lba': 'lba', 'uba': 'uba', 'lbx': 'lbx', 'ubx': 'ubx'}


class _RetriedQp(QpBackend):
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
    #: The precise and Newton twins on the N stages where those are partially condensed
    #: (else None), for the iterations with ``on_stages``.
    precise_stages = None
    newton_stages = None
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
        (iterations 0, message :data:`NOT_POSITIVE_DEFINITE`). With :attr:`on_stages`, the
        precise and Newton twins' N-stage versions solve where those are condensed.
        """
        chosen = self.precise if precise and self.precise else self.primary
        if precise and self.on_stages and self.precise_stages is not None:
            chosen = self.precise_stages
        if newton and self.newton is not None:
            on_stages = self.on_stages and self.newton_stages is not None
            chosen = self.newton_stages if on_stages else self.newton
            if lam_x is not None and not self.newton_curvature_ok(lam_x):
                return failed_solution(self.lin, NOT_POSITIVE_DEFINITE)
        solution = self._solve(chosen)
        if not solution.success and not newton and self.retry is not None:
            retried = self._solve(self.retry)
            retried.iterations += solution.iterations
            retried.message = f'retried in robust mode after: {solution.message}'
            if retried.success:
                return retried
        return solution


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
            return failed_solution(self.lin, str(error).splitlines()[-1][:200])
        stats = call.stats()
        result = call.outputs
        step = result['x'].copy()
        success = bool(stats.get('success', False)) and bool(np.all(np.isfinite(step)))
        return QpSolution(step, result['lam_a'].copy(), result['lam_x'].copy(), success,
                          int(stats.get('iter_count', -1) or 0),
                          str(stats.get('return_status', stats.get('unified_return_status', ''))))


#: HPIPM's own initial barrier parameter per mode (d_ocp_qp_ipm_arg_set_default).
HPIPM_DEFAULT_MU0 = {'speed_abs': 10.0, 'speed': 10.0, 'balance': 10.0, 'robust': 100.0}


def precise_mode(mode):
    """HPIPM mode of the full SQP's tight twin of a QP in ``mode``.

    'speed_abs' stops on the duality measure alone, without computing the residuals, so
    its stationarity can stall: on a sqp-iterations pose it stayed at 7e-4 for 40 SQP
    iterations, where 'speed' (the same algorithm, residuals checked) converged in 9.
    """
    return 'speed' if mode == 'speed_abs' else mode


def hpipm_options(config, mode, precise=False, newton=False, arena=False):
    """HPIPM options beyond the mode ``mode`` (names of HPIPM's ``d_ocp_qp_ipm_arg_set``).

    comp_dual_sol_eq: the fast modes skip the equality multipliers otherwise, and the KKT
    residuals need them. ric_alg 0 with ``sqp_hessian: exact``. mu0 and tol_comp
    (config.hpipm_mu0, hpipm_tol_comp) apply to the fast modes; the 'robust' retry and the
    ``precise`` twin keep HPIPM's own values, except that ``newton`` (the precise twin of the
    Newton QPs) starts at config.hpipm_newton_mu0. The precise twins stop at
    config.sqp_qp_max_iter iterations, the others at qp_max_iter. ``arena`` (soft position
    constraints): mu0 at least config.arena_slack_l1, the size of the slack bounds'
    multipliers (started below them, HPIPM took about twice the iterations: docs/flight.md).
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
    if arena:
        options['mu0'] = max(options.get('mu0', HPIPM_DEFAULT_MU0[mode]), config.arena_slack_l1)
    return options


class DirectHpipmQp(_RetriedQp):
    """HPIPM through :mod:`.hpipm_direct`: the same QP, without CasADi's per-call set-up.

    Data CasADi's interface would refuse (non-finite numbers, crossed bounds) is refused
    by the binding before HPIPM sees it. ``hpipm_riccati_first``: the primary and the full
    SQP's precise twin first try the QP's equality-constrained minimizer (see
    :class:`~.hpipm_direct.DirectHpipm`). The full SQP's twins (precise, Newton) give HPIPM
    the QP partially condensed into ``hpipm_sqp_blocks`` stage blocks. 'robust' mode (the
    retry, or the primary if configured) runs on the generic BLASFEO build: the Haswell
    build's HPIPM (a newer version) ends in MAX_ITER or MIN_STEP in robust mode on most
    recorded flight QPs that the generic one solves in 3 iterations.
    """

    def __init__(self, linearization, config, lin_outputs, library):
        self.lin = linearization
        self.out = lin_outputs

        def make(mode, precise=False, newton=False, riccati_first=True, blocks=0):
            chosen = library
            if mode == 'robust' and library.hpipm_build.name != 'generic':
                chosen = hpipm_direct.load_library('generic') or library
            return hpipm_direct.DirectHpipm(chosen, linearization, lin_outputs, mode,
                                            hpipm_options(config, mode, precise, newton, arena),
                                            config.qp_inf, soft_rates,
                                            FULL_SQP_X0_CURVATURE if precise else 0.0,
                                            riccati_first and config.hpipm_riccati_first,
                                            blocks, soft_arena)

        soft_rates = (config.body_rate_slack_l1, config.body_rate_slack_l2)
        soft_arena = (config.arena_slack_l1, config.arena_slack_l2)
        arena = linearization.arena is not None

        self.primary = make(config.hpipm_mode)
        precise = functools.partial(make, precise_mode(config.hpipm_mode), precise=True)
        self.precise = precise(blocks=config.hpipm_sqp_blocks)
        if self.precise.blocks:
            self.precise_stages = precise()
        if config.sqp_hessian == 'exact':
            # Not on the Newton QPs: far from the solution bounds are active (sqp-iterations
            # seed 0, DQ-NMPC: 8 of 568 full-SQP QPs had none), and the curvature check has
            # just run the same recursion.
            newton = functools.partial(precise, newton=True, riccati_first=False)
            if arena:
                # Robust mode (iterative refinement, the generic build): 'speed' ends the Newton
                # QPs of DQ-NMPC with active arena rows in MAX_ITER, and a failed Newton QP is
                # not retried but climbs the regularization ladder (docs/flight.md).
                newton = functools.partial(make, 'robust', precise=True, newton=True,
                                           riccati_first=False)
            self.newton = newton(blocks=config.hpipm_sqp_blocks)
            if self.newton.blocks:
                self.newton_stages = newton()
        self.blasfeo_build = self.primary.build.name
        if config.hpipm_mode != 'robust':
            self.retry = make('robust', riccati_first=False)  # the primary tried it

    def _solve(self, solver):
        success, iterations, message = solver.solve()  # refuses non-finite or crossed data
        step = solver.step.copy()
        success = success and bool(np.isfinite(step).all())
        return QpSolution(step, solver.lam_a.copy(), solver.lam_x.copy(), success, iterations,
                          message)

    def newton_curvature_ok(self, lam_x, shift=0.0, hessian=None):
        """The binding's Riccati check (hpipm_direct), the bounds active in ``lam_x`` held."""
        return self.newton.reduced_hessians_positive_definite(lam_x, shift=shift,
                                                              hessian=hessian)


def require_arena_backend(config):
    """Raise ValueError unless ``config``'s QP back end can take an arena (soft rows).

    Only the direct HPIPM binding has slacks. Hard position bounds instead would make the QP
    infeasible whenever the prediction cannot stay inside (a vehicle at the margin, fast
    towards a wall): qp_failed, then the safe command at the wall; so the others refuse.
    """
    if config.qp_solver != 'hpipm' or config.hpipm_interface != 'direct':
        raise ValueError(
            f"an arena (soft position constraints) needs the direct HPIPM binding (qp_solver "
            f"'hpipm', hpipm_interface 'direct'); got qp_solver {config.qp_solver!r}, "
            f"hpipm_interface {config.hpipm_interface!r}")


def make_qp(linearization, config, lin_outputs):
    """The QP back end named by ``config.qp_solver``, reading ``lin_outputs`` in place.

    ValueError for a linearization with an arena on a back end other than the direct HPIPM
    binding (:func:`require_arena_backend`; also when that binding cannot be built).
    """
    if linearization.arena is not None:
        require_arena_backend(config)
    backend = _make_qp(linearization, config, lin_outputs)
    if linearization.arena is not None and not isinstance(backend, DirectHpipmQp):
        raise ValueError('an arena (soft position constraints) needs the direct HPIPM '
                         'binding, which could not be built here (see the log)')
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
