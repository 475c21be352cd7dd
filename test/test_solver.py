"""The Gauss-Newton SQP core: linearization, QP back ends, KKT residuals, failures, codegen.

The linearization is checked against an independent numpy evaluation of the OCP definition
(cost, gradient by finite differences, gaps by rolling out the dynamics), so a wrong
weight, layout or sign in the compiled horizon function shows up.
"""

import itertools
import logging
import math

import casadi as ca
import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_from_axis_angle
from dq_nmpc_ros.controllers import codegen
from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.linearization import Linearization
from dq_nmpc_ros.controllers.ocp import hover_reference, make_ocp
from dq_nmpc_ros.controllers.sqp import SolveStats, SqpSolver
from dq_nmpc_ros.simulation import hover_state
from dq_nmpc_ros.vehicles import VehicleConfig

VEHICLE = VehicleConfig()
N = ControllerConfig().horizon_steps
REFS = hover_reference((0.0, 0.0, 1.0), count=N + 1).T  # (17, N+1), one column per node
KKT_KEYS = {'stationarity', 'equality', 'inequality', 'complementarity'}


def _regulation_start():
    """Newton-Euler state 1.2 m from the target, yawed by 0.8 rad."""
    state = hover_state((1.0, 0.5, 1.5))
    state[6:10] = quat_from_axis_angle((0.0, 0.0, 1.0), 0.8)
    return state


def _tumbling_start():
    """30 rad/s about body x: after one interval the rate still exceeds the 10 rad/s bound."""
    state = hover_state((0.0, 0.0, 1.0))
    state[10] = 30.0
    return state


@pytest.fixture(scope='module')
def solvers():
    """One compiled SqpSolver per formulation, default configuration but HPIPM mode 'speed'.

    ('speed_abs', the current default, is covered separately: its multipliers do not
    satisfy stationarity, see test_full_sqp_kkt_decreases_and_converges.)
    """
    return {name: SqpSolver(make_ocp(ControllerConfig(controller_type=name, hpipm_mode='speed'),
                                     VEHICLE))
            for name in ('dq', 'baseline')}


@pytest.fixture(params=['dq', 'baseline'])
def solver(request, solvers):
    return solvers[request.param]


def _x0(solver, state):
    return np.asarray(solver.ocp.from_ne_state(state), dtype=float).reshape(-1)


def _evaluate(lin, solver, w, x0):
    """Call the horizon function by name (independent of SqpSolver's buffers)."""
    ocp, config = solver.ocp, solver.config
    args = dict(w=w, x0=x0, refs=REFS,
                sqrt_w=np.sqrt(np.append(ocp.stage_weights(), config.unit_norm_weight)),
                sqrt_wn=np.sqrt(np.append(ocp.terminal_weights(), config.unit_norm_weight)),
                bounds=lin.bounds_matrix(), norm_bounds=lin.norm_bounds())
    out = lin.function(**{k: v for k, v in args.items() if k in lin.function.name_in()})
    return {k: np.asarray(ca.DM(v).full()) for k, v in out.items()}


def _random_iterate(solver, seed):
    """A random iterate near hover (unit quaternions at every node), (nw,)."""
    rng = np.random.default_rng(seed)
    lin = solver.lin
    xs, us = [], []
    for _ in range(N + 1):
        state = hover_state(rng.normal(0.0, 0.5, 3) + (0.0, 0.0, 1.0))
        state[3:6] = rng.normal(0.0, 0.5, 3)
        state[6:10] = quat_from_axis_angle(rng.normal(size=3) / math.sqrt(3.0),
                                           rng.uniform(-1.0, 1.0))
        state[10:13] = rng.normal(0.0, 1.0, 3)
        xs.append(_x0(solver, state))
        us.append(solver.ocp.hover_input() + rng.normal(0.0, [1.0, 0.05, 0.05, 0.05]))
    return lin.join(np.array(xs), np.array(us[:N]))


def _independent_cost(solver, w):
    """Σ ½|√W e_k|² + ½ w_n (|r|² - 1)² (soft unit norm) from the OCP's numpy residuals."""
    ocp, config = solver.ocp, solver.config
    xs, us = solver.lin.split(w)
    refs = REFS.T
    soft = config.unit_norm_weight if config.unit_norm == 'soft' else 0.0

    def penalty(x):
        return 0.5 * soft * float(ocp.unit_norm_residual(x) - 1.0) ** 2

    cost = 0.0
    for k in range(N):
        error = np.asarray(ocp.stage_error(xs[k], us[k], refs[k]), dtype=float)
        cost += 0.5 * np.sum(ocp.stage_weights() * error ** 2) + penalty(xs[k])
    error = np.asarray(ocp.terminal_error(xs[N], refs[N]), dtype=float)
    return cost + 0.5 * np.sum(ocp.terminal_weights() * error ** 2) + penalty(xs[N])


# --- the linearization ---------------------------------------------------------------------------
def test_linearization_matches_an_independent_evaluation(solver):
    lin = solver.lin
    w = _random_iterate(solver, 1)
    x0 = w[:lin.nx] + 0.01
    out = _evaluate(lin, solver, w, x0)
    assert out['cost'].item() == pytest.approx(_independent_cost(solver, w), rel=1e-10)
    # Gaps: F(x_k, u_k) - x_{k+1}, from the numpy dynamics.
    xs, us = lin.split(w)
    gaps = np.column_stack([np.asarray(solver.ocp.discrete_dynamics(xs[k], us[k])).reshape(-1)
                            - xs[k + 1] for k in range(N)])
    np.testing.assert_allclose(out['gaps'], gaps, atol=1e-12)
    np.testing.assert_allclose(out['lba'].reshape(-1), -gaps.reshape(-1, order='F'), atol=1e-12)
    # The initial-state constraint Δx_0 = x0 - w_x0.
    np.testing.assert_allclose(out['lbx'].reshape(-1)[:lin.nx], x0 - w[:lin.nx], atol=1e-15)
    np.testing.assert_allclose(out['ubx'].reshape(-1)[:lin.nx], x0 - w[:lin.nx], atol=1e-15)


@pytest.mark.parametrize('seed', [3, 4])
def test_trial_values_equal_the_linearization(solver, seed):
    # The line search's derivative-free evaluation is the same cost and bounds (round-off).
    lin = solver.lin
    w = _random_iterate(solver, seed)
    x0 = w[:lin.nx] + 0.01
    full = {k: v.copy() for k, v in solver._linearize(w, x0, REFS).items()}
    values = solver._trial_values(w, x0, REFS)
    assert set(values) == {'lba', 'uba', 'lbx', 'ubx', 'cost'}
    for name, value in values.items():
        np.testing.assert_allclose(value, full[name], rtol=1e-13, atol=1e-13, err_msg=name)


def test_gradient_and_constraint_jacobian_match_finite_differences(solver):
    lin = solver.lin
    w = _random_iterate(solver, 2)
    out = _evaluate(lin, solver, w, w[:lin.nx])
    gradient = out['g'].reshape(-1)
    a_matrix = out['A']
    hessian = out['H']
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(3):
        d = rng.normal(size=lin.nw)
        plus = _evaluate(lin, solver, w + h * d, w[:lin.nx])
        minus = _evaluate(lin, solver, w - h * d, w[:lin.nx])
        slope = (plus['cost'].item() - minus['cost'].item()) / (2 * h)
        assert gradient @ d == pytest.approx(slope, rel=1e-5, abs=1e-6)
        # Gap rows: A d = d/dε gaps(w + ε d).
        gap_slope = -(plus['lba'] - minus['lba']).reshape(-1) / (2 * h)
        np.testing.assert_allclose(a_matrix @ d, gap_slope, rtol=1e-5, atol=1e-5)
        # Gauss-Newton Hessian JᵀJ: symmetric positive semidefinite.
        assert d @ hessian @ d >= -1e-9
    np.testing.assert_allclose(hessian, hessian.T, atol=1e-9)


@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_kkt_residuals_equal_a_numpy_evaluation(solvers, name):
    # Random multipliers and an iterate that violates some bounds: each residual from H, g, A
    # and the bounds the function returns, as the module docstring defines it.
    solver = solvers[name]
    lin = solver.lin
    assert not lin.nh, 'the numpy twin covers boxes only (no unit-norm rows)'
    rng = np.random.default_rng(11)
    w = _random_iterate(solver, 6)
    w[lin.nx:lin.nx + lin.nu] += 100.0  # u_0 beyond its upper bounds
    lam_a = rng.normal(size=lin.sparsity_a.size1())
    lam_x = rng.normal(size=lin.nw)
    x0 = w[:lin.nx] + 0.03
    solver._set_point(w, x0, REFS)
    solver.lin_call.inputs['lam_a'][:] = lam_a
    solver.lin_call.inputs['lam_x'][:] = lam_x
    out = {k: v.copy() for k, v in solver.lin_call().items()}
    a_matrix = np.asarray(ca.DM(lin.sparsity_a, out['A']).full())
    cap = solver.config.qp_inf
    low, up = out['lbx'][lin.nx:], out['ubx'][lin.nx:]
    stationarity = np.max(np.abs(out['g'] + a_matrix.T @ lam_a + lam_x))
    equality = max(np.max(np.abs(out['gaps'])), np.max(np.abs(x0 - w[:lin.nx])))
    inequality = max(np.max(low), np.max(-up), 0.0)
    assert inequality >= 99.0
    lam = lam_x[lin.nx:]
    complementarity = max(np.max(np.maximum(lam, 0) * np.minimum(up, cap)),
                          np.max(np.maximum(-lam, 0) * np.minimum(-low, cap)))
    expected = [stationarity, equality, inequality, complementarity]
    np.testing.assert_allclose(out['kkt'], expected, rtol=1e-13, atol=1e-13)


def test_gaps_vanish_on_a_rollout(solver):
    lin = solver.lin
    x = _x0(solver, _regulation_start())
    xs, us = [x], np.tile(solver.ocp.hover_input() + [0.5, 0.01, -0.01, 0.0], (N, 1))
    for k in range(N):
        xs.append(np.asarray(solver.ocp.discrete_dynamics(xs[-1], us[k])).reshape(-1))
    out = _evaluate(lin, solver, lin.join(np.array(xs), us), x)
    np.testing.assert_allclose(out['gaps'], 0.0, atol=1e-12)


def test_layout_helpers(solver):
    lin = solver.lin
    assert lin.nw == N * (lin.nx + lin.nu) + lin.nx
    structure = lin.structure()
    assert structure['N'] == N
    assert structure['nx'] == [lin.nx] * (N + 1)
    assert structure['nu'] == [lin.nu] * N + [0]
    w = _random_iterate(solver, 4)
    xs, us = lin.split(w)
    assert xs.shape == (N + 1, lin.nx) and us.shape == (N, lin.nu)
    np.testing.assert_array_equal(lin.join(xs, us), w)


@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_compiled_linearization_equals_the_virtual_machine(solvers, name):
    compiled = solvers[name]
    assert compiled.lin.compiled, 'no C compiler: the compiled path was not exercised'
    plain = Linearization(compiled.ocp, compile_code=False)
    assert not plain.compiled
    w = _random_iterate(compiled, 5)
    a = _evaluate(compiled.lin, compiled, w, w[:plain.nx] + 0.02)
    b = _evaluate(plain, compiled, w, w[:plain.nx] + 0.02)
    assert set(a) == set(b)
    for key in a:
        finite = np.isfinite(b[key])
        np.testing.assert_array_equal(np.isfinite(a[key]), finite, err_msg=key)
        scale = max(1.0, np.max(np.abs(b[key][finite]), initial=0.0))
        np.testing.assert_allclose(a[key][finite], b[key][finite], rtol=0, atol=1e-12 * scale,
                                   err_msg=key)


# --- solves and statistics ----------------------------------------------------------------------
def test_rti_step_reports_statistics(solver):
    x0 = _x0(solver, _regulation_start())
    solver.initialize(x0)
    before = solver.w.copy()
    stats = solver.solve(x0, REFS)
    assert isinstance(stats, SolveStats)
    assert stats.status == 'ok' and stats.sqp_iterations == 1
    assert stats.qp_iterations >= 1 or stats.riccati_qps == 1
    assert set(stats.kkt) == KKT_KEYS and all(math.isfinite(v) for v in stats.kkt.values())
    assert math.isfinite(stats.cost) and stats.cost > 0.0
    assert stats.linearization_ms > 0.0 and stats.qp_ms > 0.0
    assert stats.step_ms >= max(stats.linearization_ms, stats.qp_ms)
    assert stats.kkt_max == max(stats.kkt.values())
    assert not np.array_equal(solver.w, before)
    # The step satisfies the initial-state constraint exactly.
    np.testing.assert_allclose(solver.trajectory[0][0], x0, atol=1e-8)


@pytest.mark.parametrize('name', ['dq', 'baseline'])
@pytest.mark.parametrize('mode', ['speed', 'default'])
def test_full_sqp_kkt_decreases_and_converges(solvers, name, mode):
    if mode == 'default':
        config = ControllerConfig(controller_type=name)
        solver = SqpSolver(make_ocp(config, VEHICLE))
    else:
        solver = solvers[name]
    x0 = _x0(solver, _regulation_start())
    solver.initialize(x0)
    history = []
    for iterations in (1, 3, 4, 8, 16):  # cumulative 1, 4, 8, 16, 32 iterations
        stats = solver.solve(x0, REFS, max_iterations=iterations, tolerance=1e-12)
        assert set(stats.kkt) == KKT_KEYS
        assert all(math.isfinite(v) for v in stats.kkt.values()), stats.kkt
        history.append(stats.kkt)
    for key in ('stationarity', 'equality'):
        values = [kkt[key] for kkt in history]
        assert all(b < a for a, b in zip(values, values[1:])), (key, values)
        assert values[-1] < 1e-4 * values[0], (key, values)
    solver.initialize(x0)
    # HPIPM's default mode (speed_abs) stops its complementarity near 1e-6: 1e-5 here.
    tolerance = 1e-6 if mode == 'speed' else 1e-5
    stats = solver.solve(x0, REFS, max_iterations=200, tolerance=tolerance)
    assert stats.status == 'ok', (stats.status, stats.sqp_iterations, stats.kkt)
    assert stats.kkt_max < tolerance and 1 < stats.sqp_iterations < 200
    # An iteration cap below what is needed is reported as such.
    solver.initialize(x0)
    assert solver.solve(x0, REFS, max_iterations=3, tolerance=1e-9).status == 'max_iter'


def test_full_sqp_with_line_search_and_damping_converges(solver):
    damped = SqpSolver(make_ocp(solver.config.replace(sqp_levenberg_marquardt=1e-3), VEHICLE))
    for candidate in (solver, damped):
        x0 = _x0(candidate, _regulation_start())
        candidate.initialize(x0)
        stats = candidate.solve(x0, REFS, max_iterations=200, tolerance=1e-6, line_search=True)
        assert stats.status == 'ok' and stats.kkt_max < 1e-6, (stats.status, stats.kkt)


def test_set_weights_changes_the_step_without_rebuilding(solver):
    x0 = _x0(solver, _regulation_start())
    function, qp = solver.lin.function, solver.qp
    solver.initialize(x0)
    solver.solve(x0, REFS)
    first = solver.w.copy()
    config = solver.config
    heavier = config.replace(**{'dq': {'dq__twist': [50.0] * 6},
                                'baseline': {'baseline__velocity': [50.0] * 3}}[
        config.controller_type])
    try:
        solver.set_weights(heavier)
        solver.initialize(x0)
        solver.solve(x0, REFS)
        changed = solver.w.copy()
    finally:
        solver.set_weights(config)
    solver.initialize(x0)
    solver.solve(x0, REFS)
    assert solver.lin.function is function and solver.qp is qp
    assert np.max(np.abs(changed - first)) > 1e-3
    np.testing.assert_allclose(solver.w, first, atol=1e-9)


# --- QP back ends --------------------------------------------------------------------------------
@pytest.mark.parametrize('name', ['dq', 'baseline'])
@pytest.mark.parametrize('plugin, tolerance', [('daqp', 1e-6), ('qrqp', 1e-6), ('osqp', 1e-5)])
def test_qp_back_ends_give_the_hpipm_step(solvers, name, plugin, tolerance):
    reference = solvers[name]
    other = SqpSolver(make_ocp(reference.config.replace(qp_solver=plugin), VEHICLE))
    x0 = _x0(reference, _regulation_start())
    for candidate in (reference, other):
        candidate.initialize(x0)
        stats = candidate.solve(x0, REFS)  # one iteration from the same iterate
        assert stats.status == 'ok', (plugin, stats)
    scale = max(1.0, np.max(np.abs(reference.w)))
    np.testing.assert_allclose(other.w, reference.w, rtol=0, atol=tolerance * scale)


def test_unit_norm_equality_is_reported_not_raised():
    # RK4 shrinks |P|² by ~1e-4 per node, so the exact equality is nearly infeasible (see
    # ControllerConfig.unit_norm): the solver must still return a status, never raise.
    config = ControllerConfig(unit_norm='equality', hpipm_mode='speed',
                              manifold_projection='none')
    solver = SqpSolver(make_ocp(config, VEHICLE), compile_code=False)
    x0 = _x0(solver, _regulation_start())
    solver.initialize(x0)
    stats = solver.solve(x0, REFS, max_iterations=20, tolerance=1e-6)
    assert stats.status in ('ok', 'max_iter', 'qp_failed')
    assert np.all(np.isfinite(solver.w))


@pytest.mark.parametrize('unit_norm', ['inequality'])
def test_unit_norm_constraint_modes(unit_norm):
    # The rows are the alternative to the projection (with it they are redundant, LICQ fails).
    config = ControllerConfig(unit_norm=unit_norm, hpipm_mode='speed',
                              manifold_projection='none')
    solver = SqpSolver(make_ocp(config, VEHICLE), compile_code=False)
    assert solver.lin.nh == 1
    x0 = _x0(solver, _regulation_start())
    solver.initialize(x0)
    stats = solver.solve(x0, REFS, max_iterations=20)
    assert stats.status == 'ok'
    xs, _ = solver.trajectory
    residual = np.array([float(solver.ocp.unit_norm_residual(x)) - 1.0 for x in xs])
    band = config.unit_norm_band if unit_norm == 'inequality' else 0.0
    assert np.all(np.abs(residual) <= band + 1e-8), residual


@pytest.mark.parametrize('unit_norm', ['equality', 'inequality'])
def test_daqp_handles_unit_norm_rows(unit_norm):
    config = ControllerConfig(unit_norm=unit_norm, hpipm_mode='speed')
    hpipm = SqpSolver(make_ocp(config, VEHICLE), compile_code=False)
    daqp = SqpSolver(make_ocp(config.replace(qp_solver='daqp'), VEHICLE), compile_code=False)
    x0 = _x0(hpipm, _regulation_start())
    for candidate in (hpipm, daqp):
        candidate.initialize(x0)
        assert candidate.solve(x0, REFS).status == 'ok'
    np.testing.assert_allclose(daqp.w, hpipm.w, rtol=0, atol=1e-6 * np.max(np.abs(hpipm.w)))


# --- failures ------------------------------------------------------------------------------------
@pytest.mark.parametrize('plugin', ['hpipm', 'daqp'])
def test_infeasible_qp_reports_failure_and_keeps_the_iterate(solvers, plugin):
    solver = solvers['dq']
    if plugin != 'hpipm':
        solver = SqpSolver(make_ocp(solver.config.replace(qp_solver=plugin), VEHICLE))
    x0 = _x0(solver, _tumbling_start())
    solver.initialize(_x0(solver, hover_state((0.0, 0.0, 1.0))))
    before = solver.w.copy()
    for iterations in (1, 5):
        stats = solver.solve(x0, REFS, max_iterations=iterations)
        assert stats.status == 'qp_failed', stats
        assert stats.qp_message
        np.testing.assert_array_equal(solver.w, before)
    # The same solver solves a feasible problem right after.
    good = _x0(solver, hover_state((0.1, 0.0, 1.0)))
    assert solver.solve(good, REFS).status == 'ok'


def test_nonfinite_data_is_a_status_not_an_exception(solvers):
    solver = solvers['baseline']
    far = _x0(solver, hover_state((1e200, 0.0, 1.0)))
    solver.initialize(_x0(solver, hover_state((0.0, 0.0, 1.0))))
    before = solver.w.copy()
    with np.errstate(all='ignore'):
        stats = solver.solve(far, REFS)
    assert stats.status in ('nonfinite', 'qp_failed')
    np.testing.assert_array_equal(solver.w, before)


# --- code generation -----------------------------------------------------------------------------
def _small_function(scale=2.0):
    x = ca.SX.sym('x', 3)
    return ca.Function('h8_small', [x], [scale * ca.sin(x) + ca.dot(x, x)])


def test_compile_function_builds_once_and_reuses_the_cache(tmp_path, monkeypatch):
    if codegen.compiler() is None:
        pytest.skip('no C compiler on this machine')
    monkeypatch.setenv('DQ_NMPC_CACHE', str(tmp_path))
    function = _small_function()
    compiled = codegen.compile_function(function)
    assert compiled is not function
    libraries = sorted(tmp_path.glob('h8_small_*.so'))
    assert len(libraries) == 1
    stamp = libraries[0].stat().st_mtime_ns
    x = np.array([0.1, -0.4, 2.0])
    np.testing.assert_allclose(np.asarray(compiled(x)).reshape(-1),
                               np.asarray(function(x)).reshape(-1), rtol=1e-14)
    again = codegen.compile_function(_small_function())
    assert sorted(tmp_path.glob('h8_small_*.so')) == libraries
    assert libraries[0].stat().st_mtime_ns == stamp
    np.testing.assert_allclose(np.asarray(again(x)), np.asarray(compiled(x)))
    # A different definition gets a different key, never the stale library.
    other = codegen.compile_function(_small_function(3.0))
    assert len(list(tmp_path.glob('h8_small_*.so'))) == 2
    assert float(np.asarray(other(x))[0, 0]) != pytest.approx(float(np.asarray(compiled(x))[0, 0]))
    # Code built with -march=native on another CPU (a copied cache) is not loaded here.
    assert 'flags' in codegen.cpu_signature() or 'Features' in codegen.cpu_signature()
    monkeypatch.setattr(codegen, 'cpu_signature', lambda: 'x86_64\nmodel name: another CPU')
    codegen.compile_function(_small_function())
    assert len(list(tmp_path.glob('h8_small_*.so'))) == 3


def test_compiled_fmax_and_fmin_take_the_libm_values(tmp_path, monkeypatch):
    # The generated code's inline fmax/fmin: the non-NaN argument when one is NaN, infinities
    # and signed zeros as numpy's (C99) fmax/fmin.
    if codegen.compiler() is None:
        pytest.skip('no C compiler on this machine')
    monkeypatch.setenv('DQ_NMPC_CACHE', str(tmp_path))
    specials = [np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, -2.5, 1e300]
    x, y = (np.array(v, dtype=float) for v in zip(*itertools.product(specials, repeat=2)))
    sx, sy = ca.SX.sym('x', x.size), ca.SX.sym('y', y.size)
    function = ca.Function('h8_minmax', [sx, sy], [ca.fmax(sx, sy), ca.fmin(sx, sy)])
    compiled = codegen.compile_function(function)
    assert compiled is not function
    assert 'dq_nmpc_fmax' in codegen.with_inline_min_max(
        ca.CodeGenerator('h8_minmax.c', {'with_header': False}).dump())
    high, low = (np.asarray(v).reshape(-1) for v in compiled(x, y))
    np.testing.assert_array_equal(high, np.fmax(x, y))
    np.testing.assert_array_equal(low, np.fmin(x, y))


def test_compile_function_falls_back_to_the_virtual_machine(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv('DQ_NMPC_CACHE', str(tmp_path))
    function = _small_function(5.0)
    # No compiler anywhere on PATH.
    monkeypatch.delenv('CC', raising=False)
    monkeypatch.setenv('PATH', str(tmp_path / 'empty'))
    with caplog.at_level(logging.WARNING, logger=codegen.__name__):
        assert codegen.compile_function(function) is function
    assert 'virtual machine' in caplog.text
    caplog.clear()
    # A compiler that fails.
    broken = tmp_path / 'bin'
    broken.mkdir()
    script = broken / 'broken-cc'
    script.write_text('#!/bin/sh\necho "broken-cc: refusing" >&2\nexit 1\n')
    script.chmod(0o755)
    monkeypatch.setenv('PATH', str(broken))
    monkeypatch.setenv('CC', 'broken-cc')
    with caplog.at_level(logging.WARNING, logger=codegen.__name__):
        assert codegen.compile_function(function) is function
    assert 'failed' in caplog.text
    assert not list(tmp_path.glob('*.so'))


@pytest.mark.parametrize('name, pose_index', [('dq', 5), ('dq', 2), ('baseline', 0)])
def test_line_search_converges_from_a_large_error(solvers, name, pose_index):
    """Poses of the sqp-iterations experiment (seed 0): 3.4-5.9 m and 167-180° away. With the
    merit penalty fixed at 100 the l1 merit had its minimum at an infeasible point (gaps ~1
    for good) and the search stalled there. With the filter line search (default) the
    iterate becomes feasible; stationarity then falls slowly (Gauss-Newton with a large
    residual): in 300 iterations pose 5 gets to 1e-3, poses 2 and 0 (baseline) to 0.4-1.6,
    none below the 1e-4 tolerance: what holds for all three is checked."""
    from dq_nmpc_ros.experiments.regulation import random_pose
    rng = np.random.default_rng(0)
    poses = [random_pose(rng, angle_range=(np.radians(120.0), np.pi), min_distance_m=3.0)
             for _ in range(pose_index + 1)]
    position, rotation, _ = poses[pose_index]
    # With the manifold projection and unit-norm weight 10, where these figures were measured
    # (with the defaults, weight 1000 and no projection, the gaps stay at 1e-3 to 7e-3).
    solver = SqpSolver(make_ocp(solvers[name].config.replace(
        manifold_projection='normalize', unit_norm_weight=10.0), VEHICLE))
    refs = hover_reference(np.zeros(3), mass_kg=VEHICLE.mass_kg, gravity=VEHICLE.gravity_m_s2,
                           count=N + 1).T
    x0 = _x0(solver, np.concatenate([position, np.zeros(3), rotation, np.zeros(3)]))
    solver.initialize(x0)
    stats = solver.solve(x0, refs, max_iterations=300, tolerance=1e-4, line_search=True)
    assert stats.status in ('ok', 'max_iter'), (stats.sqp_iterations, stats.kkt)
    assert stats.kkt['equality'] < 1e-5 and stats.kkt['stationarity'] < 5.0, stats.kkt
