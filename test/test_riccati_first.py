"""The direct binding's Riccati-first solve (``hpipm_riccati_first``) on QPs from real flights.

When the QP's equality-constrained minimizer meets every inequality it is the QP's solution;
the binding then returns it without HPIPM. Checked against CasADi's HPIPM interface solving
the same QP tightly, and against the binding's own HPIPM path where bounds are active.
"""

import numpy as np
import pytest

from dq_nmpc_ros.controllers import hpipm_direct
from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.nmpc import NmpcController
from dq_nmpc_ros.controllers.qp import DirectHpipmQp, SparseQp
from test_hpipm_direct import VEHICLE, _flown_qps, _relative

pytestmark = pytest.mark.skipif(hpipm_direct.load_library() is None,
                                reason='the direct HPIPM binding does not build here')


def _casadi_twin(solver, config):
    """CasADi's HPIPM interface in robust mode on the same linearization outputs."""
    return SparseQp(solver.lin, 'hpipm', config.replace(hpipm_interface='casadi',
                                                        hpipm_mode='robust'),
                    solver.lin_call.outputs)


@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_unconstrained_qps_are_solved_by_the_riccati_recursion_exactly(name):
    """The Lissajous' RTI QPs have no active bound: every one is solved without HPIPM, with
    the step and every multiplier of a tightly solved QP (measured: 4e-12 step, 8e-11
    multipliers relative), so H dw + g + A'lam_a + lam_x = 0 holds with HPIPM's signs."""
    config = ControllerConfig(controller_type=name)
    checked = 0
    for controller in _flown_qps(config, 'lissajous', 300):
        solver = controller.solver
        out = solver.lin_call.outputs
        assert isinstance(solver.qp, DirectHpipmQp)
        mine, theirs = solver.qp.solve(out), _casadi_twin(solver, config).solve(out)
        assert mine.success and theirs.success, (mine.message, theirs.message)
        assert mine.iterations == 0 and mine.message == hpipm_direct.RICCATI_FIRST_MESSAGE
        assert _relative(mine.step, theirs.step) < 1e-7
        assert _relative(mine.lam_a, theirs.lam_a) < 1e-6
        assert _relative(mine.lam_x, theirs.lam_x) < 1e-6
        checked += 1
    assert checked >= 40


def test_active_bounds_go_to_hpipm_and_its_solution_is_kept():
    """On the aggressive flight the thrust and rate bounds bind: those QPs are HPIPM's, with
    the very numbers the binding gives with the recursion switched off (same data, same
    interior point, same process), the rest the recursion's, with CasADi's tight solution."""
    config = ControllerConfig()
    counts = {'riccati': 0, 'hpipm': 0}
    for controller in _flown_qps(config, 'aggressive', 700):
        solver = controller.solver
        out = solver.lin_call.outputs
        hpipm_only = DirectHpipmQp(solver.lin, config.replace(hpipm_riccati_first=False), out,
                                   hpipm_direct.load_library())
        mine = solver.qp.solve(out)
        assert mine.success, mine.message
        if mine.message == hpipm_direct.RICCATI_FIRST_MESSAGE:
            counts['riccati'] += 1
            theirs = _casadi_twin(solver, config).solve(out)
            assert np.max(np.abs(theirs.lam_x[solver.lin.nx:])) < 1e-6  # nothing active
            assert _relative(mine.step, theirs.step) < 1e-7
        else:
            counts['hpipm'] += 1
            theirs = hpipm_only.solve(out)
            assert mine.iterations == theirs.iterations > 0
            for a, b in ((mine.step, theirs.step), (mine.lam_a, theirs.lam_a),
                         (mine.lam_x, theirs.lam_x)):
                np.testing.assert_array_equal(a, b)
    assert counts['riccati'] >= 5 and counts['hpipm'] >= 20, counts


def test_a_minimizer_outside_a_bound_is_not_taken():
    """Tighten an input bound past the minimizer: the QP goes to HPIPM, which holds it."""
    config = ControllerConfig()
    controller = next(_flown_qps(config, 'lissajous', 20))
    solver = controller.solver
    out = solver.lin_call.outputs
    free = solver.qp.solve(out)
    assert free.message == hpipm_direct.RICCATI_FIRST_MESSAGE
    u0 = solver.lin.nx  # the first input of stage 0 (collective thrust)
    saved = out['ubx'][u0], out['lbx'][u0]
    try:
        out['ubx'][u0] = free.step[u0] - 0.1
        out['lbx'][u0] = min(out['lbx'][u0], out['ubx'][u0] - 1.0)
        held = solver.qp.solve(out)
        assert held.success and held.iterations > 0, held.message
        assert held.step[u0] <= out['ubx'][u0] + 1e-6
        assert held.lam_x[u0] > 0.0  # the upper bound is active
    finally:
        out['ubx'][u0], out['lbx'][u0] = saved


def test_an_indefinite_reduced_hessian_is_not_solved_by_the_recursion():
    """A negative input curvature makes R + B'PB indefinite at stage 0: the recursion's
    minimizer would be a saddle, so the binding leaves the QP to HPIPM."""
    config = ControllerConfig()
    controller = next(_flown_qps(config, 'lissajous', 20))
    solver = controller.solver
    out = solver.lin_call.outputs
    rows, cols = solver.lin.sparsity_h.get_triplet()
    u0 = solver.lin.nx
    entry = next(e for e, (r, c) in enumerate(zip(rows, cols)) if r == c == u0)
    saved = out['H'][entry]
    try:
        out['H'][entry] = -1e6
        solution = solver.qp.solve(out)
        assert solution.message != hpipm_direct.RICCATI_FIRST_MESSAGE
    finally:
        out['H'][entry] = saved


def test_switched_off_every_qp_goes_to_hpipm():
    controller = NmpcController(ControllerConfig(hpipm_riccati_first=False), VEHICLE)
    assert not controller.config.hpipm_riccati_first
    flown = next(_flown_qps(ControllerConfig(hpipm_riccati_first=False), 'lissajous', 20))
    solution = flown.solver.qp.solve(flown.solver.lin_call.outputs)
    assert solution.success and solution.iterations > 0
    with pytest.raises(ValueError, match='hpipm_riccati_first'):
        ControllerConfig(hpipm_riccati_first='yes')
