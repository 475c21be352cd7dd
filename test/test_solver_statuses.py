"""Every SqpSolver / NmpcController status is forced once and means what its name says.

Failures come from real data: an infeasible QP (a state tumbling at 30 rad/s, which no
torque brings under the 10 rad/s bound in one interval), a NaN initial state handed to the
solver directly, a state 1e200 m away (finite data the QP cannot solve), crossed bounds
written into the real QP data in the middle of a full SQP, a line search allowed no
backtracking, and NaN inputs. Also: ``sqp_mode``, ``sqp_max_iter`` and ``sqp_tol`` change
what a control step does, and the manifold projection keeps every predicted node on the
manifold.
"""

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_from_axis_angle
from dq_nmpc_ros.controllers import line_search as line_search_module
from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.nmpc import NmpcController
from dq_nmpc_ros.controllers.ocp import hover_reference, make_ocp
from dq_nmpc_ros.controllers.sqp import SqpSolver
from dq_nmpc_ros.simulation import hover_state
from dq_nmpc_ros.vehicles import VehicleConfig

VEHICLE = VehicleConfig()
N = ControllerConfig().horizon_steps
REFS = hover_reference((0.0, 0.0, 1.0), count=N + 1)


@pytest.fixture(scope='module')
def solvers():
    return {name: SqpSolver(make_ocp(ControllerConfig(controller_type=name), VEHICLE))
            for name in ('dq', 'baseline')}


def _x0(solver, state):
    """The OCP state (nx,) of a Newton-Euler state."""
    return np.asarray(solver.ocp.from_ne_state(state), dtype=float).reshape(-1)


def _far_start():
    """4 m and 170° from the hover target: a full SQP needs many iterations."""
    state = hover_state((3.0, -2.0, 3.5))
    state[6:10] = quat_from_axis_angle(np.array([0.6, 0.0, 0.8]), np.radians(170.0))
    return state


def _tumbling():
    state = hover_state((0.0, 0.0, 1.0))
    state[10] = 30.0
    return state


@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_ok_and_max_iter(solvers, name):
    solver = solvers[name]
    x0 = _x0(solver, hover_state((0.5, 0.2, 1.2)))
    solver.initialize(x0)
    stats = solver.solve(x0, REFS.T, max_iterations=100, tolerance=1e-6, line_search=True)
    assert stats.status == 'ok' and stats.kkt_max < 1e-6
    solver.initialize(x0)
    stats = solver.solve(x0, REFS.T, max_iterations=2, tolerance=1e-12, line_search=True)
    assert stats.status == 'max_iter' and stats.sqp_iterations == 2 and stats.kkt_max > 1e-12


@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_qp_failure_at_the_first_iteration_keeps_the_start(solvers, name):
    solver = solvers[name]
    solver.initialize(_x0(solver, hover_state((0.0, 0.0, 1.0))))
    before = solver.w.copy()
    stats = solver.solve(_x0(solver, _tumbling()), REFS.T, max_iterations=5, tolerance=1e-6,
                         line_search=True)
    assert stats.status == 'qp_failed' and stats.sqp_iterations == 1
    np.testing.assert_array_equal(solver.w, before)


@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_qp_failure_after_good_iterations_is_not_ok(solvers, name, monkeypatch):
    solver = solvers[name]
    x0 = _x0(solver, _far_start())
    solver.initialize(x0)
    good = solver.solve(x0, REFS.T, max_iterations=2)
    assert good.status == 'ok' and good.sqp_iterations == 2
    after_two = solver.w.copy()
    real_solve, calls = solver.qp.solve, []

    def third_qp_gets_crossed_bounds(out, precise=False, newton=False, lam_x=None):
        calls.append(1)
        if len(calls) == 3:
            out['lbx'][solver.lin.nx + 1] = out['ubx'][solver.lin.nx + 1] + 1.0
        return real_solve(out, precise, newton)

    monkeypatch.setattr(solver.qp, 'solve', third_qp_gets_crossed_bounds)
    solver.initialize(x0)
    stats = solver.solve(x0, REFS.T, max_iterations=10, tolerance=1e-6)
    assert stats.status == 'qp_failed' and stats.sqp_iterations == 3
    assert 'after 2 good iterations' in stats.qp_message
    # The iterate is the one after the two good iterations, not the start.
    np.testing.assert_allclose(solver.w, after_two, rtol=0, atol=1e-9)


def test_nonfinite(solvers):
    cases = []
    for solver in solvers.values():
        nan_state = hover_state((0.0, 0.0, 1.0))
        nan_state[1] = np.nan  # below the controller's input check: the solver's own path
        cases.append((solver, nan_state))
    for solver, state in cases:
        solver.initialize(_x0(solver, hover_state((0.0, 0.0, 1.0))))
        before = solver.w.copy()
        with np.errstate(all='ignore'):
            stats = solver.solve(_x0(solver, state), REFS.T)
        assert stats.status == 'nonfinite'
        np.testing.assert_array_equal(solver.w, before)
    # Finite but huge data (1e200 m away) is a failed QP, not a non-finite one.
    solver = solvers['baseline']
    solver.initialize(_x0(solver, hover_state((0.0, 0.0, 1.0))))
    with np.errstate(all='ignore'):
        stats = solver.solve(_x0(solver, hover_state((1e200, 0.0, 1.0))), REFS.T)
    assert stats.status == 'qp_failed'


@pytest.mark.parametrize('globalization', ['merit', 'filter'])
def test_line_search_failure_is_reported_with_the_iterate_kept(globalization, monkeypatch):
    config = ControllerConfig(sqp_globalization=globalization)
    solver = SqpSolver(make_ocp(config, VEHICLE))
    x0 = _x0(solver, _far_start())
    # Full steps only (no backtracking): from this start the first full step is rejected.
    monkeypatch.setattr(line_search_module, 'ALPHA_MIN', 0.75)
    monkeypatch.setattr(solver, '_second_order_correction', lambda *args: None)
    solver.initialize(x0)
    before = solver.w.copy()
    stats = solver.solve(x0, REFS.T, max_iterations=20, tolerance=1e-6, line_search=True)
    assert stats.status == 'line_search_failed', stats
    assert stats.line_search_evaluations >= 1
    if stats.sqp_iterations == 1:
        np.testing.assert_array_equal(solver.w, before)
    # With backtracking allowed the same start makes progress.
    monkeypatch.undo()
    solver.initialize(x0)
    stats = solver.solve(x0, REFS.T, max_iterations=5, tolerance=1e-6, line_search=True)
    assert stats.status == 'max_iter' and stats.sqp_iterations == 5


def test_controller_statuses_for_invalid_input():
    controller = NmpcController(ControllerConfig(), VEHICLE)
    bad_state = hover_state((0.0, 0.0, 1.0))
    bad_state[2] = np.nan
    assert controller.step(bad_state, REFS, time_s=0.0).status == 'invalid_state'
    bad_refs = REFS.copy()
    bad_refs[3, 7] = np.inf
    assert controller.step(hover_state((0.0, 0.0, 1.0)), bad_refs,
                           time_s=0.01).status == 'invalid_reference'


def test_sqp_mode_runs_a_full_sqp_each_step():
    start = hover_state((0.6, -0.4, 1.3))
    start[6:10] = quat_from_axis_angle(np.array([0.0, 0.6, 0.8]), 0.5)
    rti = NmpcController(ControllerConfig(), VEHICLE)
    full = NmpcController(ControllerConfig(sqp_mode='sqp', sqp_max_iter=60, sqp_tol=1e-6),
                          VEHICLE)
    capped = NmpcController(ControllerConfig(sqp_mode='sqp', sqp_max_iter=3, sqp_tol=1e-12),
                            VEHICLE)
    for k in range(3):
        a = rti.step(start, REFS, time_s=0.02 * k)
        b = full.step(start, REFS, time_s=0.02 * k)
        c = capped.step(start, REFS, time_s=0.02 * k)
        assert b.status == 'ok' and b.stats.kkt_max < 1e-6 and not b.safe
        assert c.status == 'max_iter' and c.stats.sqp_iterations == 3 and not c.safe
        if k:
            assert a.stats.sqp_iterations == 1  # RTI once warm
            assert b.stats.sqp_iterations >= 1
    # The RTI step leaves KKT residuals that the full SQP removes.
    assert a.stats.kkt_max > 1e-6


@pytest.mark.parametrize('projection', ['normalize', 'none'])
def test_manifold_projection_keeps_the_prediction_unit(projection):
    solver = SqpSolver(make_ocp(ControllerConfig(manifold_projection=projection), VEHICLE))
    x0 = _x0(solver, _far_start())
    solver.initialize(x0)
    solver.solve(x0, REFS.T, max_iterations=3)
    # One more linearization closes the gaps: nodes = F(previous node) to first order.
    xs, us = solver.trajectory
    nexts = np.array([np.asarray(solver.ocp.discrete_dynamics(xs[k], us[k])).reshape(-1)
                      for k in range(N)])
    norms = np.linalg.norm(nexts[:, 0:4], axis=1)
    along = np.einsum('ij,ij->i', nexts[:, 0:4], nexts[:, 4:8])
    if projection == 'normalize':
        np.testing.assert_allclose(norms, 1.0, atol=1e-12)
        np.testing.assert_allclose(along, 0.0, atol=1e-12)
    else:
        assert np.max(np.abs(norms - 1.0)) > 1e-6
