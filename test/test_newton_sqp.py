"""The full SQP with the Lagrangian's exact Hessian (``sqp_hessian: exact``) and its parts.

- the Lagrangian Hessian the linearization returns is the NLP's, checked against CasADi's
  Hessian of the Lagrangian built independently from the solver's stage model;
- from a large error where Gauss-Newton's optimum repels it, the Newton SQP converges
  to IPOPT's solution (same NLP, same guess);
- the tight QP twin checks its residuals (a 'speed_abs' twin stalls the SQP);
- the interpolated initial guess and the DAQP convexification.

Tolerances: different algorithms on one NLP agree to their convergence tolerances.
"""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dq_nmpc_ros.algebra import quat_exp, quat_multiply
from dq_nmpc_ros.algebra.quaternion import quat_log, rotation_between
from dq_nmpc_ros.controllers import condensed_qp
from dq_nmpc_ros.controllers import line_search as line_search_module
from dq_nmpc_ros.controllers import qp as qp_module
from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.linearization import LAGRANGIAN_HESSIAN
from dq_nmpc_ros.controllers.ocp import hover_reference, interpolated_states, make_ocp
from dq_nmpc_ros.controllers.reference_nlp import gauss_newton_growth, solve_reference
from dq_nmpc_ros.controllers.sqp import SqpSolver
from dq_nmpc_ros.experiments.regulation import full_sqp, start_from
from dq_nmpc_ros.experiments.sqp_iterations import large_error_poses
from dq_nmpc_ros.vehicles import VehicleConfig
from sqp_helpers import exact_hessian_controller, large_error_state

VEHICLE = VehicleConfig()
N = ControllerConfig().horizon_steps


def _pose(index):
    """Pose ``index`` of sqp-iterations' default draw (seed 0, >= 3 m, >= 120°)."""
    return large_error_state(0, index)


_controller = exact_hessian_controller


@pytest.mark.parametrize('controller_type', ['dq', 'baseline'])
def test_lagrangian_hessian_is_the_nlps(controller_type):
    """H_lagrangian = ∇²(cost + λᵀ gaps) at a random point, from CasADi independently."""
    solver = SqpSolver(make_ocp(ControllerConfig(controller_type=controller_type,
                                                 sqp_hessian='exact'), VEHICLE))
    lin = solver.lin
    rng = np.random.default_rng(3)
    x_ne = _pose(0)
    x0 = np.asarray(solver.ocp.from_ne_state(x_ne), dtype=float).reshape(-1)
    refs = hover_reference(np.zeros(3), count=N + 1)
    solver.initialize(x0)
    solver.w = solver.w + 0.05 * rng.standard_normal(lin.nw)
    solver.lam_a = 10.0 * rng.standard_normal(solver.lam_a.size)
    out = solver._linearize(solver.w, x0, refs.T)
    ours = ca.DM(lin.sparsity_h, out[LAGRANGIAN_HESSIAN]).full()

    # The NLP's Lagrangian from the stage model (dynamics and cost without derivatives).
    w = ca.SX.sym('w', lin.nw)
    inputs = solver.lin_call.inputs
    sqrt_w, sqrt_wn = ca.DM(inputs['sqrt_w']), ca.DM(inputs['sqrt_wn'])
    zero_disturbance = ca.DM.zeros(inputs['disturbance'].size // N)
    lagrangian = 0
    for k, rows in enumerate(lin.gap_rows()):
        z = w[k * lin.nz:(k + 1) * lin.nz]
        x_next = w[(k + 1) * lin.nz:(k + 1) * lin.nz + lin.nx]
        x_plus, cost, _ = lin.stage_model(z[:lin.nx], z[lin.nx:], ca.DM(refs[k]), sqrt_w,
                                          zero_disturbance)
        lagrangian += cost + ca.dot(ca.DM(solver.lam_a[rows]), x_plus - x_next)
    terminal_cost, _ = lin.terminal_model(w[N * lin.nz:], ca.DM(refs[N]), sqrt_wn,
                                          zero_disturbance)
    lagrangian += terminal_cost
    theirs = ca.Function('h', [w], [ca.hessian(lagrangian, w)[0]])(solver.w).full()
    scale = np.max(np.abs(theirs))
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9 * scale)
    # And it is not Gauss-Newton's: the multipliers' curvature is in it.
    gauss_newton = ca.DM(lin.sparsity_h, out['H']).full()
    assert np.max(np.abs(ours - gauss_newton)) > 1e-3 * scale


@pytest.mark.parametrize('controller_type', ['dq', 'baseline'])
def test_newton_converges_where_gauss_newton_is_repelled(controller_type):
    """sqp-iterations' pose 0: IPOPT's optimum repels Gauss-Newton; Newton reaches it."""
    x_ne = _pose(0)
    controller, refs = _controller(controller_type)
    stats = full_sqp(controller, x_ne, refs, max_iterations=50, tolerance=1e-8,
                     line_search=True, guess='interpolated')
    assert stats.status == 'ok', (stats.status, stats.kkt, stats.sqp_iterations)
    assert stats.exact_steps >= 3 and stats.kkt_max < 1e-8
    newton_w, newton_lam_x = controller.solver.w.copy(), controller.solver.lam_x.copy()
    x0 = start_from(controller, x_ne, refs, 'interpolated')
    reference = solve_reference(controller.solver, x0, refs)  # IPOPT, the same guess
    assert reference.success
    # A strict local minimum (the Lagrangian's Hessian positive definite on the face of the
    # active bounds) as good as IPOPT's: DQ-NMPC's path ends in a neighbour 7e-5 dearer, the
    # baseline's in IPOPT's own.
    solver = controller.solver
    out = solver._linearize(newton_w, x0, refs.T)
    out['H'][:] = out[LAGRANGIAN_HESSIAN]
    active = np.flatnonzero(np.abs(newton_lam_x[solver.lin.nx:]) > 1e-8) + solver.lin.nx
    assert _condensed_positive_definite(solver.lin, out, active)
    assert stats.cost <= (1.0 + 1e-4) * reference.cost, (stats.cost, reference.cost)
    assert gauss_newton_growth(controller.solver, x0, refs, reference.w) > 1.0
    gauss_newton, _ = _controller(controller_type, sqp_hessian='gauss_newton')
    plain = full_sqp(gauss_newton, x_ne, refs, max_iterations=50, tolerance=1e-8,
                     line_search=True, guess='interpolated')
    assert plain.status != 'ok' and plain.exact_steps == 0


def test_tight_qp_twin_checks_its_residuals(monkeypatch):
    """A 'speed_abs' twin stops on the duality measure and stalls the SQP; 'speed' does not."""
    assert qp_module.precise_mode('speed_abs') == 'speed'
    assert qp_module.precise_mode('robust') == 'robust'
    x_ne = _pose(12)  # its stationarity stalled at 7e-4 with the 'speed_abs' twin
    controller, refs = _controller('baseline')
    stats = full_sqp(controller, x_ne, refs, max_iterations=30, tolerance=1e-4,
                     line_search=True, guess='interpolated')
    assert stats.status == 'ok' and stats.sqp_iterations <= 15, stats.sqp_iterations
    monkeypatch.setattr(qp_module, 'precise_mode', lambda mode: mode)
    stalled, _ = _controller('baseline', hpipm_mu0=99.0)  # a new QP twin (not the cache's)
    stats = full_sqp(stalled, x_ne, refs, max_iterations=30, tolerance=1e-4,
                     line_search=True, guess='interpolated')
    assert stats.status == 'max_iter', stats.status



def test_newton_qps_start_at_their_own_barrier_parameter():
    """hpipm_newton_mu0 reaches the Newton QPs (their own HPIPM twin), and only them."""
    config = ControllerConfig(sqp_hessian='exact', hpipm_newton_mu0=1000.0)
    assert qp_module.hpipm_options(config, 'speed', precise=True, newton=True)['mu0'] == 1000.0
    assert 'mu0' not in qp_module.hpipm_options(config, 'speed', precise=True)
    assert SqpSolver(make_ocp(ControllerConfig(), VEHICLE)).qp.newton is None  # Gauss-Newton
    x_ne = _pose(3)
    iterations = {}
    for mu0 in (10.0, 1000.0):
        controller, refs = _controller('dq', hpipm_newton_mu0=mu0)
        solver = controller.solver
        assert solver.qp.newton is not None
        x0 = start_from(controller, x_ne, refs, 'interpolated')
        out = solver._linearize(solver.w, x0, refs.T)
        gauss_newton = solver.qp.solve(out, precise=True)
        out['H'][:] = out[LAGRANGIAN_HESSIAN]
        newton = solver.qp.solve(out, precise=True, newton=True)
        iterations[mu0] = (gauss_newton.iterations, newton.iterations)
    # The same Gauss-Newton QP either way; the Newton QP starts elsewhere and takes its own path.
    assert iterations[10.0][0] == iterations[1000.0][0]
    assert iterations[10.0][1] != iterations[1000.0][1], iterations
    with pytest.raises(ValueError, match='hpipm_newton_mu0'):
        ControllerConfig(hpipm_newton_mu0=0.0)


def test_full_sqp_qps_get_their_own_iteration_cap():
    """The tight twins stop at sqp_qp_max_iter (100), the RTI's QPs at qp_max_iter (50).

    sqp-iterations' seed-1 pose 19: with 50 for both, one Gauss-Newton QP ended in MAX_ITER
    (in robust mode too) after 18 good SQP iterations on the Haswell BLASFEO build.
    """
    config = ControllerConfig(sqp_hessian='exact')
    assert qp_module.hpipm_options(config, 'speed', precise=True)['iter_max'] == 100
    assert qp_module.hpipm_options(config, 'speed', precise=True, newton=True)['iter_max'] == 100
    assert qp_module.hpipm_options(config, 'speed_abs')['iter_max'] == 50
    assert qp_module.hpipm_options(config, 'robust')['iter_max'] == 50
    position, rotation, _ = large_error_poses(1, 20)[19]
    controller, refs = _controller('dq')
    stats = full_sqp(controller, np.concatenate([position, np.zeros(3), rotation, np.zeros(3)]),
                     refs, max_iterations=50, tolerance=1e-4, line_search=True,
                     guess='interpolated')
    assert stats.status == 'ok', (stats.status, stats.qp_message)
    with pytest.raises(ValueError, match='sqp_qp_max_iter'):
        ControllerConfig(sqp_qp_max_iter=0)


def test_hpipm_newton_qps_climb_a_ladder_of_regularizations():
    """HPIPM's refused Newton QPs are retried with rising Levenberg-Marquardt terms (to 256).

    sqp-iterations' seed-3 pose 5: with (0, 1) only, the solve ends in line_search_failed
    after 31 iterations on both BLASFEO builds; with the ladder it converges in 15.
    """
    from dq_nmpc_ros.controllers import newton_step
    assert newton_step.NEWTON_REGULARIZATIONS['hpipm'] == (0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0,
                                                           64.0, 128.0, 256.0)
    assert 'daqp' not in newton_step.NEWTON_REGULARIZATIONS  # its Newton QP is convexified instead
    position, rotation, _ = large_error_poses(3, 20)[5]
    controller, refs = _controller('dq')
    stats = full_sqp(controller, np.concatenate([position, np.zeros(3), rotation, np.zeros(3)]),
                     refs, max_iterations=50, tolerance=1e-4, line_search=True,
                     guess='interpolated')
    assert stats.status == 'ok' and stats.sqp_iterations <= 25, (stats.status,
                                                                 stats.sqp_iterations)


def _condensed_positive_definite(lin, out, active):
    """Independent answer: Zᵀ H Z > 0 on the null space of the gaps, x_0 and ``active``."""
    hessian = np.zeros((lin.nw, lin.nw))
    hessian[lin.sparsity_h.get_triplet()] = out['H']
    matrix = np.zeros((lin.sparsity_a.size1(), lin.nw))
    matrix[lin.sparsity_a.get_triplet()] = out['A']
    fixed = np.eye(lin.nw)[np.concatenate([np.arange(lin.nx), active])]
    _, singular, vt = np.linalg.svd(np.vstack([matrix, fixed]))
    basis = vt[np.sum(singular > 1e-10):].T
    return bool(np.linalg.eigvalsh(basis.T @ hessian @ basis)[0] > 0.0)


@pytest.mark.parametrize('controller_type', ['dq', 'baseline'])
def test_the_newton_curvature_check_agrees_with_the_condensed_hessian(controller_type):
    """HPIPM's binding says positive definite exactly when the condensed Hessian is.

    Lagrangian Hessians of sqp-iterations' pose 3 with diagonal shifts on both sides of the
    threshold, with and without random bounds held (multiplier 1 > 1e-8).
    """
    controller, refs = _controller(controller_type)
    solver = controller.solver
    lin = solver.lin
    x0 = start_from(controller, _pose(3), refs, 'interpolated')
    out = solver._linearize(solver.w, x0, refs.T)
    lagrangian = out[LAGRANGIAN_HESSIAN].copy()
    bounded = np.flatnonzero(np.isfinite(out['lbx'][lin.nx:]) | np.isfinite(out['ubx'][lin.nx:]))
    rng = np.random.default_rng(11)
    answers = []
    for shift in (-300.0, -30.0, -3.0, 0.0, 1.0, 4.0, 16.0, 64.0, 256.0, 1e4):
        for holds in (0, 8, 40):
            out['H'][:] = lagrangian
            out['H'][solver._hessian_diagonal] += shift
            active = lin.nx + rng.choice(bounded, holds, replace=False)
            lam_x = np.zeros(lin.nw)
            lam_x[active] = rng.choice([-1.0, 1.0], holds)
            expected = _condensed_positive_definite(lin, out, active)
            assert solver.qp.newton_curvature_ok(lam_x) == expected, (shift, holds)
            answers.append(expected)
    assert True in answers and False in answers


def test_a_newton_qp_failing_the_check_is_refused_unsolved():
    """With the iterate's multipliers, an indefinite Newton QP costs no HPIPM iteration."""
    controller, refs = _controller('dq')
    solver = controller.solver
    x0 = start_from(controller, _pose(3), refs, 'interpolated')
    out = solver._linearize(solver.w, x0, refs.T)
    out['H'][:] = out[LAGRANGIAN_HESSIAN]
    out['H'][solver._hessian_diagonal] -= 1e3
    lam_x = np.zeros(solver.lin.nw)
    refused = solver.qp.solve(out, precise=True, newton=True, lam_x=lam_x)
    assert not refused.success and refused.iterations == 0
    assert refused.message == qp_module.NOT_POSITIVE_DEFINITE
    solved = solver.qp.solve(out, precise=True, newton=True)  # no multipliers: no check
    assert solved.iterations > 0 and solved.message != qp_module.NOT_POSITIVE_DEFINITE


_unit = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array).filter(
    lambda v: 0.1 < np.linalg.norm(v))


@given(position=st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3),
       axis=_unit, angle=st.floats(0.0, 3.1), target_axis=_unit,
       target_angle=st.floats(0.0, 3.1), count=st.integers(2, 30))
def test_interpolated_states_follow_a_constant_twist(position, axis, angle, target_axis,
                                                      target_angle, count):
    rotation = quat_exp(axis / np.linalg.norm(axis) * angle)
    x_ne = np.concatenate([position, [0.1, 0.2, 0.3], rotation, [0.3, -0.2, 0.1]])
    target = quat_exp(target_axis / np.linalg.norm(target_axis) * target_angle)
    reference = np.concatenate([[1.0, 2.0, 3.0], np.zeros(3), target, np.zeros(3),
                                [9.81], np.zeros(3)])
    states = interpolated_states(x_ne, reference, 1.5, count)
    assert states.shape == (count, 13)
    np.testing.assert_array_equal(states[0], x_ne)
    np.testing.assert_allclose(states[-1, 0:3], reference[0:3], atol=1e-12)
    assert abs(abs(np.dot(states[-1, 6:10], target)) - 1.0) < 1e-9  # the same rotation
    np.testing.assert_allclose(states[-1, 3:6], 0.0)
    np.testing.assert_allclose(np.linalg.norm(states[:, 6:10], axis=1), 1.0, atol=1e-12)
    dt = 1.5 / (count - 1)
    for k in range(1, count - 1):
        np.testing.assert_allclose(states[k + 1, 0:3] - states[k, 0:3], states[k, 3:6] * dt,
                                   atol=1e-9)
        step = np.asarray(rotation_between(states[k, 6:10], states[k + 1, 6:10]))
        np.testing.assert_allclose(step, states[k, 10:13] * dt, atol=1e-9)
    # The body rate is the short-way rotation from the start to the target.
    phi = np.asarray(quat_log(quat_multiply(np.array([1.0, 0, 0, 0]), target)))
    if count > 2 and np.linalg.norm(phi) < 3.0 and angle == 0.0:
        np.testing.assert_allclose(states[1, 10:13] * 1.5, phi, atol=1e-9)


@pytest.mark.parametrize('bad', [dict(x_ne=np.zeros(12)), dict(reference=np.zeros(16)),
                                 dict(duration_s=0.0), dict(count=1)])
def test_interpolated_states_refuse_bad_input(bad):
    args = dict(x_ne=np.r_[np.zeros(6), 1.0, np.zeros(6)],
                reference=np.r_[np.zeros(6), 1.0, np.zeros(10)], duration_s=1.5, count=5)
    args.update(bad)
    with pytest.raises(ValueError):
        interpolated_states(**args)


def test_start_from_refuses_an_unknown_guess():
    controller, refs = _controller('baseline')
    with pytest.raises(ValueError, match="guess must be one of"):
        start_from(controller, _pose(0), refs, 'zeros')


def test_daqp_newton_hessian_is_mirrored_only_when_needed():
    rng = np.random.default_rng(5)
    basis, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    definite = (basis * np.array([1.0, 2, 3, 4, 5, 6])) @ basis.T
    assert condensed_qp._mirrored(definite, 1e-8) is definite
    indefinite = (basis * np.array([-3.0, 1e-12, 1, 2, 5, 9])) @ basis.T
    mirrored = condensed_qp._mirrored(indefinite, 1e-8)
    np.testing.assert_allclose(np.linalg.eigvalsh(mirrored), [9e-8, 1, 2, 3, 5, 9],
                               rtol=1e-9, atol=1e-12)


def _symmetric(rng, eigenvalues):
    basis, _ = np.linalg.qr(rng.standard_normal((len(eigenvalues), len(eigenvalues))))
    return (basis * np.asarray(eigenvalues, dtype=float)) @ basis.T


def _face_solution(hessian, gradient, row, target):
    """Minimizer and multiplier of ½xᵀHx + gᵀx on the face ``row x = target`` (KKT)."""
    n = len(gradient)
    kkt = np.block([[hessian, row[:, None]], [row[None, :], np.zeros((1, 1))]])
    solution = np.linalg.solve(kkt, np.append(-gradient, target))
    return solution[:n], solution[n]


@pytest.mark.parametrize('seed', range(5))
def test_daqp_newton_qp_adds_curvature_only_on_the_active_face(seed):
    """Indefinite only along an active row: positive definite, the same solution on its face."""
    rng = np.random.default_rng(seed)
    n = 6
    row = rng.standard_normal(n)
    null_space = np.linalg.svd(row[None, :])[2][1:].T  # (n, n-1), orthogonal to row
    reduced = _symmetric(rng, rng.uniform(1.0, 10.0, n - 1))
    unit = row / np.linalg.norm(row)
    hessian = null_space @ reduced @ null_space.T - 2.0 * np.outer(unit, unit)
    gradient = rng.standard_normal(n)
    others = rng.standard_normal((2, n))
    rows = np.vstack([row, others])
    lower, upper = np.array([0.3, -np.inf, -1.0]), np.array([np.inf, 1.0, 1.0])
    active = np.array([-1.0, 0.0, 0.0])  # the first row at its lower bound
    convex, shifted = condensed_qp.convexified_newton_qp(hessian, gradient, rows, lower, upper,
                                                      active)
    assert np.linalg.eigvalsh(convex)[0] > 0.0
    x_exact, lam_exact = _face_solution(hessian, gradient, row, lower[0])
    x_convex, lam_convex = _face_solution(convex, shifted, row, lower[0])
    np.testing.assert_allclose(x_convex, x_exact, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(lam_convex, lam_exact, rtol=1e-6, atol=1e-8)


def test_daqp_newton_qp_is_kept_when_definite_and_mirrored_without_an_active_face():
    rng = np.random.default_rng(11)
    rows, lower, upper = np.eye(4), np.full(4, -1.0), np.full(4, 1.0)
    gradient = rng.standard_normal(4)
    definite = _symmetric(rng, [1.0, 2.0, 3.0, 4.0])
    kept = condensed_qp.convexified_newton_qp(definite, gradient, rows, lower, upper, np.zeros(4))
    assert kept[0] is definite and kept[1] is gradient
    indefinite = _symmetric(rng, [-2.0, 1.0, 3.0, 4.0])
    mirrored, same = condensed_qp.convexified_newton_qp(indefinite, gradient, rows, lower, upper,
                                                     np.zeros(4))
    np.testing.assert_allclose(np.linalg.eigvalsh(mirrored), [1.0, 2.0, 3.0, 4.0], rtol=1e-9)
    assert same is gradient


def test_dense_scatter_matches_casadi():
    rng = np.random.default_rng(2)
    pattern = ca.DM(rng.standard_normal((7, 5)) * (rng.uniform(size=(7, 5)) < 0.4)).sparsity()
    nonzeros = rng.standard_normal(pattern.nnz())
    np.testing.assert_array_equal(condensed_qp.DenseScatter(pattern)(nonzeros),
                                  ca.DM(pattern, nonzeros).full())


def test_daqp_newton_sqp_converges_from_a_large_error():
    """sqp-iterations' pose 3 (4.9 m, 163°), where DAQP's Newton SQP used to end in max_iter."""
    controller, refs = _controller('dq', qp_solver='daqp')
    stats = full_sqp(controller, _pose(3), refs, max_iterations=50, tolerance=1e-4,
                     line_search=True, guess='interpolated')
    assert stats.status == 'ok', (stats.status, stats.kkt, stats.sqp_iterations)
    assert stats.kkt_max < 1e-4 and stats.exact_steps >= 5


@pytest.mark.parametrize('controller_type', ['dq', 'baseline'])
def test_start_up_solve_begins_at_the_interpolated_guess(controller_type):
    """The controller's first step iterates from the constant-twist path, not a held state."""
    controller, refs = _controller(controller_type, recovery_sqp_iterations=1)
    x_ne = _pose(1)
    guess = controller.interpolated_guess(x_ne, refs)
    assert guess.shape == (N + 1, controller.ocp.nx)
    np.testing.assert_allclose(guess[0], controller.to_ocp_state(x_ne), atol=1e-12)
    controller.reset()
    command = controller.step(x_ne, refs, time_s=0.0)
    assert command.stats.sqp_iterations == 1
    stepped = controller.solver.w.copy()
    x0 = controller.to_ocp_state(x_ne)
    controller.reset()
    controller.solver.initialize(x0, states=guess)
    # the same Hessian as the controller's start-up (its exact cost's from large errors)
    controller.solver.solve(x0, refs.T, max_iterations=1, exact_cost=command.stats.exact_cost)
    # The QP solves to its tolerance: the held-state guess differs by orders more.
    np.testing.assert_allclose(stepped, controller.solver.w, rtol=0,
                               atol=1e-6 * np.max(np.abs(stepped)))
    controller.reset()


@pytest.mark.parametrize('globalization', ['filter', 'merit'])
def test_second_order_corrections_only_from_near_feasible_iterates(globalization, monkeypatch):
    """line_search.SOC_MAX_VIOLATION: a rejected full step from an iterate whose l1 violation
    is at or above it is not corrected (backtracking follows); below it, it is."""
    tried, rejected_far = [], []
    original = SqpSolver._second_order_correction

    def recorded(self, trial, solution, out):
        tried.append(self._merit(out, 0.0)[1])
        return original(self, trial, solution, out)

    original_search = SqpSolver._line_search

    def searched(self, out, solution, x0, refs, stats):
        before = len(tried)
        violation = self._merit(out, 0.0)[1]
        found = original_search(self, out, solution, x0, refs, stats)
        if violation >= line_search_module.SOC_MAX_VIOLATION and len(tried) == before and \
                (found is None or found[1] < 1.0):
            rejected_far.append(violation)
        return found

    monkeypatch.setattr(SqpSolver, '_second_order_correction', recorded)
    monkeypatch.setattr(SqpSolver, '_line_search', searched)
    for index in range(4):
        controller, refs = _controller('dq', sqp_globalization=globalization)
        full_sqp(controller, _pose(index), refs, max_iterations=50, tolerance=1e-4,
                 line_search=True, guess='interpolated')
    assert tried and max(tried) < line_search_module.SOC_MAX_VIOLATION, tried
    assert len(rejected_far) >= 3, 'no full step was rejected far from feasibility'
