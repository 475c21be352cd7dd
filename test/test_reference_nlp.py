"""The reference NLP (IPOPT, exact Hessian) solves the SQP's own problem, and its diagnostics.

Tolerances: IPOPT and the SQP are different algorithms on one NLP; they agree to their
convergence tolerances, not bit for bit.
"""

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_from_axis_angle
from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.ocp import hover_reference, make_ocp
from dq_nmpc_ros.controllers.reference_nlp import gauss_newton_growth, solve_reference
from dq_nmpc_ros.controllers.sqp import SqpSolver
from dq_nmpc_ros.simulation import hover_state
from dq_nmpc_ros.vehicles import VehicleConfig

VEHICLE = VehicleConfig()
N = ControllerConfig().horizon_steps
REFS = hover_reference((0.0, 0.0, 0.0), count=N + 1)  # (N+1, 17)


@pytest.fixture(scope='module', params=['dq', 'baseline'])
def solver(request):
    return SqpSolver(make_ocp(ControllerConfig(controller_type=request.param,
                                               hpipm_mode='speed'), VEHICLE))


def _x0(solver, position, axis, angle):
    state = hover_state(position)
    state[6:10] = quat_from_axis_angle(axis, angle)
    return np.asarray(solver.ocp.from_ne_state(state), dtype=float).reshape(-1)


def test_small_error_sqp_and_ipopt_reach_the_same_solution(solver):
    x0 = _x0(solver, (0.4, -0.3, 0.2), (0.0, 0.0, 1.0), 0.4)
    solver.initialize(x0)
    stats = solver.solve(x0, REFS.T, max_iterations=100, tolerance=1e-6)
    assert stats.status == 'ok', (stats.status, stats.kkt)
    solver.initialize(x0)
    reference = solve_reference(solver, x0, REFS)
    assert reference.success and reference.status == 'Solve_Succeeded'
    assert 0 < reference.iterations < 100
    solver.initialize(x0)
    solver.solve(x0, REFS.T, max_iterations=100, tolerance=1e-6)
    assert abs(stats.cost - reference.cost) <= 1e-6 * reference.cost, (stats.cost,
                                                                         reference.cost)
    assert np.max(np.abs(solver.w - reference.w)) < 1e-4
    # There Gauss-Newton contracts: its steps shrink from the solution's neighbourhood.
    assert gauss_newton_growth(solver, x0, REFS, reference.w) < 1.0


def test_reference_is_the_solvers_problem_not_a_copy(solver):
    """Weights are read from the solver: changing them changes IPOPT's optimum."""
    x0 = _x0(solver, (0.4, -0.3, 0.2), (0.0, 0.0, 1.0), 0.4)
    solver.initialize(x0)
    before = solve_reference(solver, x0, REFS)
    heavier = solver.config.replace(**_scaled_weights(solver.config))
    solver.set_weights(heavier)
    try:
        solver.initialize(x0)
        after = solve_reference(solver, x0, REFS)
    finally:
        solver.set_weights(solver.config)
    assert after.cost > 1.5 * before.cost


def _scaled_weights(config):
    """Every state weight of the formulation times 10, as dotted config names."""
    weights = getattr(config, config.controller_type)
    return {f'{config.controller_type}__{name}': tuple(10.0 * v for v in getattr(weights, name))
            for name in weights.__dataclass_fields__ if name != 'input'}


def test_large_error_optimum_repels_full_gauss_newton_steps(solver):
    """3.2 m and 170° away: the optimum's neglected curvature makes full GN steps grow."""
    x0 = _x0(solver, (2.0, -2.0, 1.5), (1.0, 0.0, 0.0), np.radians(170.0))
    solver.initialize(x0)
    reference = solve_reference(solver, x0, REFS)
    assert reference.success
    assert gauss_newton_growth(solver, x0, REFS, reference.w) > 1.2
