"""The full SQP's Newton ladder: its curvature search and the binding's shift.

Real solvers on sqp-iterations' large-error poses.
"""

import numpy as np
import pytest

from dq_nmpc_ros.controllers.linearization import LAGRANGIAN_HESSIAN
from dq_nmpc_ros.experiments.regulation import full_sqp
from sqp_helpers import exact_hessian_controller, large_error_state


def test_the_newton_ladder_search_finds_the_first_rung_a_full_scan_finds():
    """Each Newton step's search (from the rung the last one passed at) against a scan of
    every rung at the same point, its Hessian shifted in Python: the same answers with the
    binding's shift, the same first rung, and the check monotone in the rung.

    sqp-iterations' seed-3 pose 5 climbs the ladder (the search walks up and down there).
    """
    controller, refs = exact_hessian_controller('dq')
    solver = controller.solver
    search = solver._first_convex_rung
    calls = []

    def recording(out, ladder, damping):
        scan, shifted = [], []
        for regularization in ladder:
            out['H'][:] = out[LAGRANGIAN_HESSIAN]
            shifted.append(solver.qp.newton_curvature_ok(solver.lam_x, damping + regularization))
            if damping + regularization > 0.0:
                out['H'][solver._hessian_diagonal] += damping + regularization
            scan.append(solver.qp.newton_curvature_ok(solver.lam_x))
        assert shifted == scan  # the binding's shift checks the QP the rung's Hessian makes
        start = solver._newton_rung
        calls.append((start, search(out, ladder, damping), scan))
        return calls[-1][1]

    solver._first_convex_rung = recording
    try:
        stats = full_sqp(controller, large_error_state(3, 5), refs, max_iterations=50,
                         tolerance=1e-4, line_search=True, guess='interpolated')
    finally:
        del solver._first_convex_rung
    assert stats.status == 'ok', stats.status
    for start, found, scan in calls:
        assert scan == sorted(scan), scan  # refused rungs first, then passing ones
        assert found == (scan.index(True) if True in scan else len(scan)), (start, scan)
    assert any(found < start for start, found, _ in calls)
    assert any(found > start for start, found, _ in calls)


def test_the_check_refuses_a_hessian_of_another_size():
    """The binding reads ``hessian`` in C: a wrong size or type is a ValueError, not a bad read."""
    controller, _ = exact_hessian_controller('dq')
    qp = controller.solver.qp
    nnz = controller.solver.lin.sparsity_h.nnz()
    lam_x = np.zeros(controller.solver.lin.nw)
    for bad in (np.zeros(nnz - 1), np.zeros(nnz, dtype=np.float32), np.zeros(2 * nnz)[::2]):
        with pytest.raises(ValueError, match='hessian'):
            qp.newton_curvature_ok(lam_x, 0.0, bad)
    assert isinstance(qp.newton_curvature_ok(lam_x, 0.0, np.ones(nnz)), bool)
