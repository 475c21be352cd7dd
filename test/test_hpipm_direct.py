"""The direct HPIPM binding against CasADi's conic interface, on QPs from real flights.

Both solve the QP of the same linearization (the arrays are shared). They box
different sets of variables (CasADi boxes everything at ±qp_inf), so their
interior-point paths differ; in 'robust' mode both converge tightly and must agree.
"""

import os
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from dq_nmpc_ros.controllers import hpipm_direct
from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.nmpc import NmpcController
from dq_nmpc_ros.controllers.qp import (FULL_SQP_X0_CURVATURE, DirectHpipmQp, SparseQp,
                                      hpipm_options)
from dq_nmpc_ros.experiments.common import controller_config
from dq_nmpc_ros.simulation import Plant, PlantConfig
from dq_nmpc_ros.simulation.closed_loop import references_from_samples, sample_reference
from dq_nmpc_ros.trajectories.sources import paper_trajectory
from dq_nmpc_ros.vehicles import VehicleConfig
from sqp_helpers import FAST, TEST_BUILDS, config_build

VEHICLE = VehicleConfig()
DATA = os.path.join(os.path.dirname(__file__), 'data')


def _flown_qps(config, trajectory, steps, every=5):
    """Fly ``trajectory`` in closed loop; yield the controller after every ``every``-th RTI
    step, its linearization outputs still holding that step's QP."""
    controller = NmpcController(config, VEHICLE)
    plant = Plant(VEHICLE, PlantConfig(input_mode='rates_thrust'))
    source = paper_trajectory(trajectory)
    start = sample_reference(source, [0.0], VEHICLE)
    plant.reset(np.concatenate([start.position[0], start.velocity[0], start.rotation[0],
                                start.body_rates[0]]))
    period = 0.01
    for k in range(steps):
        t = k * period
        _, measured = plant.measured_state()
        samples = sample_reference(source, t + controller.stage_times_s, VEHICLE)
        command = controller.step(measured, references_from_samples(samples), time_s=t)
        plant.command_rates_thrust(command.body_rates_rad_s, command.thrust_n)
        plant.advance(period)
        if k % every == 0 and command.stats.sqp_iterations == 1:
            yield controller


def _relative(a, b):
    return float(np.max(np.abs(a - b)) / (1.0 + np.max(np.abs(b))))


@pytest.fixture(scope='module')
def library():
    built = hpipm_direct.load_library()
    assert built is not None, 'the direct HPIPM binding could not be built'
    return built


@pytest.mark.parametrize('name, unit_norm, trajectory', [
    ('dq', 'soft', 'lissajous'), ('dq', 'soft', 'aggressive'), ('baseline', 'soft', 'aggressive'),
    ('dq', 'inequality', 'lissajous')])
def test_direct_binding_solves_the_same_qp_as_casadi(library, name, unit_norm, trajectory):
    # HPIPM's own path (test_riccati_first.py: the equality-constrained minimizer first).
    config = ControllerConfig(controller_type=name, unit_norm=unit_norm, hpipm_mode='robust',
                              hpipm_riccati_first=False)
    checked = active = 0
    steps = 700 if trajectory == 'aggressive' else 300
    for controller in _flown_qps(config, trajectory, steps):
        solver = controller.solver
        out = solver.lin_call.outputs
        direct = solver.qp
        assert isinstance(direct, DirectHpipmQp)
        reference = SparseQp(solver.lin, 'hpipm', config.replace(hpipm_interface='casadi'), out)
        mine, theirs = direct.solve(out), reference.solve(out)
        assert mine.success and theirs.success, (mine.message, theirs.message)
        assert _relative(mine.step, theirs.step) < 1e-6
        assert _relative(mine.lam_a, theirs.lam_a) < 1e-5
        assert _relative(mine.lam_x, theirs.lam_x) < 1e-5
        checked += 1
        active += bool(np.max(np.abs(theirs.lam_x[solver.lin.nx:])) > 1e-3)
    assert checked >= 40
    if trajectory == 'aggressive':
        assert active >= 5, 'the aggressive flight should saturate some bounds'


def test_default_controller_uses_the_direct_binding(library):
    # (test_solver.py's full-SQP KKT tests run on it too: its multipliers close the KKT.)
    config = ControllerConfig()
    assert config.hpipm_interface == 'direct'
    controller = next(_flown_qps(config, 'lissajous', 20))
    assert isinstance(controller.solver.qp, DirectHpipmQp)
    assert controller.last_command.stats.status == 'ok'


def test_hpipm_return_code_reaches_the_caller(library):
    """HPIPM's own status, not only the binding's checks: one iteration is not enough."""
    config = ControllerConfig(qp_max_iter=1, hpipm_riccati_first=False)
    controller = next(_flown_qps(config, 'lissajous', 20))
    assert isinstance(controller.solver.qp, DirectHpipmQp)
    solution = controller.solver.qp.solve(controller.solver.lin_call.outputs)
    assert not solution.success and solution.message == 'MAX_ITER'


def test_bad_qp_data_fails_cleanly(library):
    config = ControllerConfig()
    controller = next(_flown_qps(config, 'lissajous', 20))
    out = controller.solver.lin_call.outputs
    qp = controller.solver.qp
    saved = {name: value.copy() for name, value in out.items()}
    try:
        out['g'][3] = np.nan
        solution = qp.solve(out)
        assert not solution.success and 'non-finite' in solution.message
        out['g'][:] = saved['g']
        out['lbx'][5] = out['ubx'][5] + 1.0
        solution = qp.solve(out)
        assert not solution.success and 'crossed' in solution.message
        out['lbx'][:] = saved['lbx']
        assert qp.solve(out).success
    finally:
        for name, value in saved.items():
            out[name][:] = value


def test_casadi_interface_on_request():
    config = ControllerConfig(hpipm_interface='casadi')
    controller = NmpcController(config, VEHICLE)
    assert type(controller.solver.qp) is SparseQp
    with pytest.raises(ValueError, match='hpipm_interface'):
        ControllerConfig(hpipm_interface='acados')


def test_falls_back_to_casadi_without_a_compiler(tmp_path):
    """No compiler on PATH and an empty cache: the controller still works, through CasADi."""
    script = (
        'import logging; logging.basicConfig(level=logging.WARNING)\n'
        'from dq_nmpc_ros.controllers.config import ControllerConfig\n'
        'from dq_nmpc_ros.controllers.nmpc import NmpcController\n'
        'from dq_nmpc_ros.controllers.qp import SparseQp\n'
        'from dq_nmpc_ros.simulation import hover_state\n'
        'from dq_nmpc_ros.vehicles import VehicleConfig\n'
        'c = NmpcController(ControllerConfig(), VehicleConfig())\n'
        'assert type(c.solver.qp) is SparseQp, type(c.solver.qp)\n'
        'assert not c.solver.lin.compiled\n'
        'from dq_nmpc_ros.controllers.ocp import hover_reference\n'
        'refs = hover_reference((0, 0, 1), count=c.config.horizon_steps + 1)\n'
        'print("status", c.step(hover_state((0.1, 0, 1)), refs, time_s=0.0).status)\n')
    env = {key: value for key, value in os.environ.items() if key != 'CC'}
    env['PATH'] = os.path.dirname(sys.executable)
    env['DQ_NMPC_CACHE'] = str(tmp_path)
    result = subprocess.run([sys.executable, '-c', script], env=env, capture_output=True,
                            text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    assert 'status ok' in result.stdout
    assert 'no C compiler found for hpipm_direct' in result.stderr
    assert ("HPIPM: BLASFEO build generic through CasADi's conic interface (no C compiler"
            in result.stderr)


@pytest.mark.skipif(FAST.name == 'generic', reason=f'no fast build here: {FAST.reason}')
@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_fast_and_generic_builds_give_the_same_solutions(name):
    """The same flight QPs on this machine's fast build (Haswell or ARMv8A) and the generic one
    (two HPIPM versions, two BLASFEO targets). The tolerances were measured with Haswell's.

    Both run the same iterations; only the kernels' rounding differs (FMA, blocking), and the
    interior point stops at the configured tol_comp, so a difference at the stopping point can
    reach the QP's own accuracy. Tolerances (relative): step 1e-6 (measured: median 1e-14, max
    3e-8), its median 1e-10; multipliers 1e-4 (the x_0 ones, an eliminated equality
    recovered after the interior point differently by the two versions, measured 7e-6).
    """
    libraries = {build: hpipm_direct.load_library(build) for build in ('generic', FAST.name)}
    assert {b: lib.hpipm_build.name for b, lib in libraries.items()} == {
        'generic': 'generic', FAST.name: FAST.name}
    config = ControllerConfig(controller_type=name)
    options = hpipm_options(config, config.hpipm_mode)
    step_errors = []
    for controller in _flown_qps(config, 'lissajous', 300):
        solver = controller.solver
        out = solver.lin_call.outputs
        solutions = []
        for library in libraries.values():
            qp = hpipm_direct.DirectHpipm(library, solver.lin, out, config.hpipm_mode, options,
                                          config.qp_inf)
            success, iterations, message = qp.solve()
            assert success, message
            solutions.append((qp.step.copy(), qp.lam_a.copy(), qp.lam_x.copy(), iterations))
        (step_g, lam_a_g, lam_x_g, it_g), (step_h, lam_a_h, lam_x_h, it_h) = solutions
        assert it_g == it_h
        step_errors.append(_relative(step_h, step_g))
        assert step_errors[-1] < 1e-6
        assert _relative(lam_a_h, lam_a_g) < 1e-4 and _relative(lam_x_h, lam_x_g) < 1e-4
    assert len(step_errors) >= 40
    assert np.median(step_errors) < 1e-10


@pytest.mark.parametrize('build', TEST_BUILDS)
@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_soft_body_rate_bounds_keep_an_infeasible_qp_solvable(library, build, name):
    """Roll rate 30 rad/s: the torque limit cannot bring it under 10 rad/s by node 1, so the
    hard-bounded QP has no solution; with slacks it has, and the rate bound is exceeded only
    as far as the dynamics force. Where no bound is active the soft QP is the hard one."""
    from dq_nmpc_ros.controllers.ocp import hover_reference
    refs = hover_reference([0.0, 0.0, 1.0], count=21).T
    results = {}
    for soft in ((0.0, 0.0), (100.0, 10.0)):
        config = ControllerConfig(controller_type=name, hpipm_build=config_build(build),
                                  body_rate_slack_l1=soft[0], body_rate_slack_l2=soft[1])
        controller = NmpcController(config, VEHICLE)
        assert isinstance(controller.solver.qp, DirectHpipmQp)
        assert controller.solver.qp.blasfeo_build == build
        for rate in (30.0, 1.0):
            x0 = controller.to_ocp_state(np.concatenate(
                [[0.0, 0.0, 1.0], np.zeros(3), [1.0, 0.0, 0.0, 0.0], [rate, 0.0, 0.0]]))
            controller.solver.initialize(x0)
            stats = controller.solver.solve(x0, refs, max_iterations=1)
            xs, _ = controller.solver.trajectory
            results[soft, rate] = stats.status, xs[1][controller.ocp.body_rates_slice].copy()
    assert results[(0.0, 0.0), 30.0][0] == 'qp_failed'
    status, rates = results[(100.0, 10.0), 30.0]
    assert status == 'ok'
    assert 10.5 < rates[0] < 30.0  # beyond the 10 rad/s bound, as the torque limit forces
    hard, soft = results[(0.0, 0.0), 1.0], results[(100.0, 10.0), 1.0]
    assert hard[0] == soft[0] == 'ok'
    np.testing.assert_allclose(soft[1], hard[1], atol=1e-6)


def test_soft_body_rate_bounds_through_casadi_are_hard_and_say_so(caplog):
    config = ControllerConfig(hpipm_interface='casadi', body_rate_slack_l1=100.0)
    with caplog.at_level('WARNING'):
        controller = NmpcController(config, VEHICLE)
    assert type(controller.solver.qp) is SparseQp
    assert 'soft body-rate bounds need the direct HPIPM binding' in caplog.text
    with pytest.raises(ValueError, match='body_rate_slack_l1'):
        ControllerConfig(body_rate_slack_l1=-1.0)


def _x0_twins(library, lin, out, config, newton):
    """Two full-SQP HPIPM solvers on ``out``: without and with the x_0 curvature."""
    return [hpipm_direct.DirectHpipm(library, lin, out, 'speed',
                                     hpipm_options(config, 'speed', True, newton),
                                     config.qp_inf, x0_curvature=curvature)
            for curvature in (0.0, FULL_SQP_X0_CURVATURE)]


@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_curvature_on_the_pinned_initial_state_leaves_the_qp_solution(
        library, name):
    """qp.FULL_SQP_X0_CURVATURE: with Δx_0 pinned by its box, curvature added on x_0 leaves
    the QP's step and multipliers as they are (the binding takes it out of x_0's)."""
    config = ControllerConfig(controller_type=name, sqp_hessian='exact')
    controller = next(_flown_qps(config, 'lissajous', 20))
    solver = controller.solver
    lin, out = solver.lin, solver.lin_call.outputs
    nx = lin.nx
    rows, cols = (np.asarray(v) for v in lin.sparsity_h.get_triplet())
    x0_diagonal = np.flatnonzero((rows == cols) & (rows < nx))
    assert x0_diagonal.size == nx

    plain, curved = _x0_twins(library, lin, out, config, newton=False)
    saved = {key: out[key].copy() for key in ('H', 'lbx', 'ubx')}
    try:
        out['lbx'][:nx] += 1e-3  # a nonzero pinned step: the multipliers of x_0 carry it
        out['ubx'][:nx] = out['lbx'][:nx]
        pinned = out['lbx'][:nx].copy()
        results = {}
        for label, solver_twin in (('plain', plain), ('curved', curved)):
            success, _, message = solver_twin.solve()
            assert success, (label, message)
            results[label] = [solver_twin.step.copy(), solver_twin.lam_a.copy(),
                              solver_twin.lam_x.copy()]
        for mine, theirs in zip(results['curved'], results['plain']):
            assert _relative(mine, theirs) < 1e-6
        np.testing.assert_allclose(results['curved'][0][:nx], pinned, rtol=0, atol=1e-9)

        shift = -1e3 * (1.0 + np.abs(out['H'][x0_diagonal]))  # Δx_0 pinned: still convex
        out['H'][x0_diagonal] += shift
        success, _, message = curved.solve()
        assert success, message
        step, lam_a, lam_x = results['plain']
        assert _relative(curved.step, step) < 1e-6
        assert _relative(curved.lam_a, lam_a) < 1e-5
        expected = lam_x.copy()
        expected[:nx] -= shift * pinned  # H dw + g + A'lam_a + lam_x = 0, H changed on x_0
        assert _relative(curved.lam_x, expected) < 1e-5
    finally:
        for key, value in saved.items():
            out[key][:] = value


def test_curvature_on_the_pinned_initial_state_lets_hpipm_solve_newton_qps(library):
    """Four Newton QPs of sqp-iterations (DQ-NMPC, seed 0) on which HPIPM without the x_0
    curvature stops in MIN_STEP within 5 iterations: with it, each is solved to a KKT point."""
    data = np.load(os.path.join(DATA, 'newton_qps_x0.npz'))
    config = controller_config('dq', qp_solver='hpipm', sqp_hessian='exact')
    solver = NmpcController(config, VEHICLE).solver
    lin, out = solver.lin, solver.lin_call.outputs

    plain, curved = _x0_twins(library, lin, out, config, newton=True)
    plain_failures = 0
    for n in range(4):
        for key in ('H', 'g', 'A', 'lba', 'uba', 'lbx', 'ubx'):
            out[key][:] = data[f'{key}_{n}']
        plain_failures += not plain.solve()[0]
        success, _, message = curved.solve()
        assert success, (n, message)
        h = np.array(ca.DM(lin.sparsity_h, out['H']))
        a = np.array(ca.DM(lin.sparsity_a, out['A']))
        dw, lam_a, lam_x = curved.step, curved.lam_a, curved.lam_x
        scale = 1.0 + np.max(np.abs(out['g']))
        assert np.max(np.abs(h @ dw + out['g'] + a.T @ lam_a + lam_x)) < 1e-5 * scale
        rows = a @ dw
        assert np.all(rows >= out['lba'] - 1e-6) and np.all(rows <= out['uba'] + 1e-6)
        assert np.all(dw >= out['lbx'] - 1e-6) and np.all(dw <= out['ubx'] + 1e-6)
    assert plain_failures >= 3, 'HPIPM without the curvature solved these QPs: not the case'
