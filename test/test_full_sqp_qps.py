"""The full SQP's QPs: the Newton ladder's curvature search and the binding's shift, and the
partially condensed QPs (hpipm_sqp_blocks) against the same QPs on the N stages.

Real solvers on sqp-iterations' large-error poses.
"""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from dq_nmpc_ros.controllers import hpipm_direct
from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.linearization import LAGRANGIAN_HESSIAN
from dq_nmpc_ros.controllers.qp import DirectHpipmQp
from dq_nmpc_ros.experiments.regulation import full_sqp
from sqp_helpers import TEST_BUILDS, config_build, exact_hessian_controller, large_error_state

#: The BLASFEO/HPIPM builds here (two HPIPM versions: their condensing calls differ).
SQP_BUILDS = TEST_BUILDS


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


def _kkt_violation(solver, out, step, lam_a, lam_x):
    """How far ``(step, lam_a, lam_x)`` is from a KKT point of the QP in ``out`` (relative):
    stationarity ``H dw + g + Aᵀ lam_a + lam_x = 0``, the dynamics rows, the hard (input)
    boxes. The soft rate boxes may be exceeded (slacks), so they are left out."""
    lin = solver.lin
    h = np.array(ca.DM(lin.sparsity_h, out['H']))
    a = np.array(ca.DM(lin.sparsity_a, out['A']))
    stationarity = np.max(np.abs(h @ step + out['g'] + a.T @ lam_a + lam_x))
    dynamics = np.max(np.abs(a @ step - out['lba'])[solver._gap_rows])
    inputs = solver.qp.newton._layout.box_u
    boxes = max(np.max(out['lbx'][inputs] - step[inputs]),
                np.max(step[inputs] - out['ubx'][inputs]))
    return max(stationarity / (1.0 + np.max(np.abs(out['g']))), dynamics, boxes)


@pytest.mark.parametrize('build', SQP_BUILDS)
@pytest.mark.parametrize('name, twins', [('dq', {'newton', 'precise'}), ('baseline', {'newton'})])
def test_partially_condensed_qps_are_the_full_sqps_own_qps(build, name, twins):
    """hpipm_sqp_blocks: every precise and Newton QP that HPIPM solved in a full SQP
    (sqp-iterations' seed-0 pose 0, input bounds and soft rate bounds active), condensed into
    10 blocks (the default), against the same QP on the N stages. Each condensed solution is
    a KKT point of the N-stage QP (step and multipliers in CasADi's convention), and nearly
    all are the same point (measured: 42 of 43 within 1e-7, relative): a Newton QP can be
    nonconvex away from the iterate's active set, and there the two interior-point paths may
    end at different KKT points (seen once: objective -28.2 condensed, -83.4 on the N stages;
    the line search decides what the SQP takes). Not bit for bit the same numbers: the
    condensed QP is what HPIPM solved."""
    controller, refs = exact_hessian_controller(name, hpipm_build=config_build(build))
    solver = controller.solver
    qp = solver.qp
    assert qp.blasfeo_build == build and qp.newton.blocks == qp.precise.blocks == 10
    assert qp.primary.blocks == 0  # the RTI's QPs stay on the N stages
    plain_config = dataclasses.replace(solver.config, hpipm_sqp_blocks=0)
    plain = DirectHpipmQp(solver.lin, plain_config, solver.lin_call.outputs,
                          hpipm_direct.load_library(build))
    out = solver.lin_call.outputs
    compared = []

    def twin(label, condensed, uncondensed):
        original = condensed.solve

        def solve():
            result = original()
            if result[0] and result[1] > 0:  # HPIPM ran on the condensed QP
                mine = (condensed.step.copy(), condensed.lam_a.copy(), condensed.lam_x.copy())
                success, _, message = uncondensed.solve()
                assert success, (label, message)
                theirs = (uncondensed.step, uncondensed.lam_a, uncondensed.lam_x)
                compared.append((label, max(_relative(m, t) for m, t in zip(mine, theirs)),
                                 _kkt_violation(solver, out, *mine),
                                 all(np.array_equal(m, t) for m, t in zip(mine, theirs))))
            return result
        condensed.solve = solve

    twin('newton', qp.newton, plain.newton)
    twin('precise', qp.precise, plain.precise)
    try:
        stats = full_sqp(controller, large_error_state(0, 0), refs, max_iterations=50,
                         tolerance=1e-4, line_search=True, guess='interpolated')
    finally:
        del qp.newton.solve, qp.precise.solve
    assert stats.status == 'ok', stats.status
    assert {label for label, *_ in compared} == twins
    assert len(compared) >= 10
    for label, _, violation, _ in compared:
        assert violation < 1e-9, (label, violation)
    same_point = [difference < 1e-7 for _, difference, _, _ in compared]
    assert sum(same_point) >= 0.9 * len(compared), same_point
    assert not all(identical for *_, identical in compared)


def _relative(a, b):
    return float(np.max(np.abs(a - b)) / (1.0 + np.max(np.abs(b))))


def test_the_block_count_is_validated():
    """hpipm_sqp_blocks outside [0, horizon_steps] is a ValueError that names it and the value."""
    for bad in (-1, 21):
        with pytest.raises(ValueError, match=f'hpipm_sqp_blocks.*got {bad}'):
            ControllerConfig(hpipm_sqp_blocks=bad)
    assert ControllerConfig(hpipm_sqp_blocks=20).hpipm_sqp_blocks == 20


def test_a_tight_full_sqp_takes_its_last_qps_on_the_n_stages():
    """qp.CONDENSED_KKT_FLOOR: to a 1e-7 tolerance, the iterations from KKT residuals below
    1e-6 solve on the N-stage twins, after condensed ones (measured on sqp-iterations' seeds
    0-1, poses 0-9: all 20 converge, 5 switch); to 1e-4 none switches; the flag is off after
    each solve. (To 1e-8 the condensed QPs stalled at 2-4e-8: test_exact_cost_hessian.)"""
    controller, refs = exact_hessian_controller('dq')
    qp = controller.solver.qp
    names = ('newton_stages', 'precise_stages', 'newton', 'precise')
    calls = []
    for name in names:
        twin = getattr(qp, name)
        original = twin.solve
        twin.solve = lambda _o=original, _n=name: calls.append(_n) or _o()
    switched = 0
    try:
        for seed, index in ((seed, index) for seed in (0, 1) for index in range(10)):
            for tolerance in (1e-4, 1e-7):
                calls.clear()
                stats = full_sqp(controller, large_error_state(seed, index), refs,
                                 max_iterations=100, tolerance=tolerance, line_search=True,
                                 guess='interpolated')
                assert stats.status == 'ok', (seed, index, tolerance, stats.status)
                assert qp.on_stages is False
                stages = [i for i, name in enumerate(calls) if name.endswith('_stages')]
                if tolerance == 1e-4:
                    assert not stages, (seed, index)
                elif stages:
                    switched += 1
                    assert stages[0] > 0 and stages[-1] == len(calls) - 1, calls
    finally:
        for name in names:
            del getattr(qp, name).solve
    assert switched >= 2
