"""DQ-NMPC's pose-error branch: chosen per node with hysteresis, continuous across π.

The short-way log error jumps where an error rotation crosses π. With
``pose_error_branch: hysteresis`` the OCP's residual (``DqOcp.stage_residual``) takes the
branch of the reference rotation's sign instead, and ``SqpSolver.oriented_references``
picks each node's sign from the iterate, keeping the last one within
``attitude_hysteresis`` (the default). ``short_way`` leaves both as they were.
"""

import argparse

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_exp
from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.dq_ocp import DqOcp
from dq_nmpc_ros.controllers.nmpc import NmpcController
from dq_nmpc_ros.controllers.ocp import hover_reference
from dq_nmpc_ros.experiments import regulation
from dq_nmpc_ros.vehicles import VehicleConfig

VEHICLE = VehicleConfig()
N = ControllerConfig().horizon_steps
HYSTERESIS = ControllerConfig(pose_error_branch='hysteresis')
Z_AXIS = np.array([0.0, 0.0, 1.0])


def _about_z(angle):
    return quat_exp(Z_AXIS * angle)


def _dq_state(rotation, position=(0.3, -0.2, 1.0), config=HYSTERESIS):
    ocp = DqOcp(config, VEHICLE)
    return ocp, ocp.from_ne_state(np.concatenate([position, np.zeros(3), rotation, np.zeros(3)]))


@pytest.fixture(scope='module')
def solvers():
    """One SQP solver per formulation, with the hysteresis branch."""
    return {name: NmpcController(ControllerConfig(controller_type=name,
                                                  pose_error_branch='hysteresis'),
                                 VEHICLE).solver
            for name in ('dq', 'baseline')}


def test_without_history_every_node_takes_the_short_way():
    rng = np.random.default_rng(3)
    ocp = DqOcp(HYSTERESIS, VEHICLE)
    states = np.zeros((N + 1, ocp.nx))
    states[:, 0:4] = rng.normal(size=(N + 1, 4))
    refs = hover_reference(np.zeros(3), count=N + 1).T
    refs[6:10] = rng.normal(size=(4, N + 1))
    signs = ocp.pose_error_signs(states, refs, None, 0.1)
    expected = np.sign(np.sum(states[:, 0:4] * refs[6:10].T, axis=1))
    np.testing.assert_array_equal(signs, expected)


@pytest.mark.parametrize('previous', [1.0, -1.0])
def test_a_node_keeps_its_branch_within_the_margin(previous):
    """Error angles about z on the previous branch: kept up to π + 2 asin(h), then flipped."""
    ocp = DqOcp(HYSTERESIS, VEHICLE)
    hysteresis = 0.1  # kept up to 191.5°
    angles = np.radians([170.0, 185.0, 191.0, 192.0, 200.0])
    states = np.zeros((len(angles), ocp.nx))
    states[:, 0:4] = [previous * _about_z(a) for a in angles]  # on the branch of `previous`
    refs = hover_reference(np.zeros(3), count=len(angles)).T
    signs = ocp.pose_error_signs(states, refs, np.full(len(angles), previous), hysteresis)
    np.testing.assert_array_equal(signs, previous * np.array([1.0, 1.0, 1.0, -1.0, -1.0]))


def test_the_residual_is_continuous_across_pi_on_its_branch():
    ref = hover_reference(np.zeros(3))[0]
    u = np.array([VEHICLE.hover_thrust_n, 0.0, 0.0, 0.0])
    below, above = np.pi - 0.01, np.pi + 0.01
    ocp, x_below = _dq_state(_about_z(below))
    _, x_above = _dq_state(_about_z(above))
    residual = [np.asarray(ocp.stage_residual(x, u, ref), float)[0:3] for x in (x_below, x_above)]
    np.testing.assert_allclose(residual[0], [0.0, 0.0, below / 2.0], atol=1e-9)
    np.testing.assert_allclose(residual[1], [0.0, 0.0, above / 2.0], atol=1e-9)
    # The short way (the error's own definition) jumps to the other side there.
    short = np.asarray(ocp.stage_error(x_above, u, ref), float)[0:3]
    np.testing.assert_allclose(short, [0.0, 0.0, (above - 2.0 * np.pi) / 2.0], atol=1e-9)
    # The rest of the residual is the error's.
    np.testing.assert_allclose(np.asarray(ocp.stage_residual(x_below, u, ref), float),
                               np.asarray(ocp.stage_error(x_below, u, ref), float), atol=1e-12)


def test_the_short_way_leaves_residual_and_references_alone(solvers):
    """``short_way``: the residual is the short-way error, the references are not touched."""
    assert ControllerConfig().pose_error_branch == 'hysteresis'  # the default
    ref = hover_reference(np.zeros(3))[0]
    u = np.array([VEHICLE.hover_thrust_n, 0.0, 0.0, 0.0])
    ocp, x_above = _dq_state(_about_z(np.pi + 0.01),
                             config=ControllerConfig(pose_error_branch='short_way'))
    np.testing.assert_array_equal(np.asarray(ocp.stage_residual(x_above, u, ref), float),
                                  np.asarray(ocp.stage_error(x_above, u, ref), float))
    np.testing.assert_array_equal(np.asarray(ocp.terminal_residual(x_above, ref), float),
                                  np.asarray(ocp.terminal_error(x_above, ref), float))
    states = np.tile(x_above, (N + 1, 1))
    refs = hover_reference(np.zeros(3), count=N + 1).T
    assert ocp.pose_error_signs(states, refs, None, 0.1) is None
    with pytest.raises(ValueError, match='pose_error_branch'):
        ControllerConfig(pose_error_branch='long_way')


def test_the_solver_orients_dq_references_and_carries_the_signs(solvers):
    solver = solvers['dq']
    refs = hover_reference(np.zeros(3), count=N + 1).T
    states = np.stack([_dq_state(_about_z(np.radians(150.0 + k)))[1] for k in range(N + 1)])
    states[N // 2:, 0:8] *= -1.0  # the second half on the other sign of the double cover
    solver.initialize(states[0], states=states)
    oriented = solver.oriented_references(refs)
    signs = np.where(np.arange(N + 1) < N // 2, 1.0, -1.0)
    np.testing.assert_array_equal(oriented[6:10], refs[6:10] * signs)
    np.testing.assert_array_equal(np.delete(oriented, np.s_[6:10], axis=0),
                                  np.delete(refs, np.s_[6:10], axis=0))
    # The iterate moves node 1 to 181° on its branch: within the margin (182.3° for the
    # default 0.02), its sign stays.
    xs, us = solver.trajectory
    xs[1] = _dq_state(_about_z(np.radians(181.0)))[1]
    solver.w = solver.lin.join(xs, us)
    np.testing.assert_array_equal(solver.oriented_references(refs)[6:10, 1], refs[6:10, 1])
    # Shifting the iterate shifts the signs with it: that node is now node 0, still kept.
    solver.shift()
    np.testing.assert_array_equal(solver.oriented_references(refs)[6:10, 0], refs[6:10, 0])
    # A fresh start forgets the branches: 181° is then the short way's -179°.
    xs, _ = solver.trajectory
    solver.initialize(xs[0], states=xs)
    np.testing.assert_array_equal(solver.oriented_references(refs)[6:10, 0], -refs[6:10, 0])


def test_the_baseline_references_are_returned_as_they_are(solvers):
    solver = solvers['baseline']
    refs = hover_reference(np.zeros(3), count=N + 1)
    solver.initialize(np.concatenate([np.zeros(6), -_about_z(3.0), np.zeros(3)]))
    np.testing.assert_array_equal(solver.oriented_references(refs), refs.T)
    np.testing.assert_array_equal(solver.oriented_references(refs.T), refs.T)


def test_hysteresis_is_validated():
    with pytest.raises(ValueError, match='attitude_hysteresis'):
        ControllerConfig(attitude_hysteresis=1.0)
    with pytest.raises(ValueError, match='attitude_hysteresis'):
        ControllerConfig(attitude_hysteresis=-0.1)


def test_the_inverted_regulation_trial_settles():
    """Regulation trial 504 (seed 0: 4.5 m, 154°), the experiment's schedule (pure RTI).

    With the short way at every linearization its predicted nodes near 180° changed sides
    between RTI steps, the vehicle flew out to 8.6 m and settled at 4.16 s (3.08 s since the
    first SQP's Newton QPs climb a regularization ladder; round-off decides how badly: see
    below); with the branch
    held (``pose_error_branch: hysteresis``, attitude_hysteresis 0.1: 2.72 s; 0.02, the
    default since 2026-12-17 with the full SQP's x_0 curvature: 2.66 s) it settles in < 3 s.
    """
    args = argparse.Namespace(
        seed=0, trials=505, controllers=['dq'], duration=6.0, control_rate_hz=50.0,
        input_mode='wrench', line_search=True, schedule='experiment', sqp_hessian='exact',
        initial_guess='interpolated', pose_error_branch='hysteresis', large_error_hessian='auto')
    task = regulation.make_tasks(args)[504]
    assert np.degrees(task['angle']) == pytest.approx(154.3, abs=0.1)
    trial = regulation._trial(task)
    assert trial['converged'] and trial['settling_time_s'] < 3.0, trial['settling_time_s']
    # It never gets farther than it started (with the short way: 8.6 m on the Haswell
    # BLASFEO build, 4.81 m and 3.14 s on the generic one).
    assert max(trial['pos_history']) < trial['initial_distance_m'] + 0.05


def test_a_full_sqp_takes_the_short_way_and_rti_keeps_the_history(solvers, monkeypatch):
    """Within a full SQP every iterate's branches are the short way (one NLP; with the
    history kept, sqp-iterations' DAQP pose 16 stalled); RTI steps keep the last branches."""
    solver = solvers['dq']
    refs = hover_reference(np.zeros(3), count=N + 1).T
    state = _dq_state(_about_z(np.radians(150.0)))[1]
    seen = []
    original = DqOcp.pose_error_signs

    def recorded(self, states, refs_, previous, hysteresis):
        seen.append(None if previous is None else previous.copy())
        return original(self, states, refs_, previous, hysteresis)

    monkeypatch.setattr(DqOcp, 'pose_error_signs', recorded)
    solver.initialize(state)
    solver._signs = np.ones(N + 1)  # a history, as RTI steps leave it
    solver.solve(state, refs, max_iterations=5, tolerance=1e-12, line_search=True)
    assert len(seen) >= 2 and all(previous is None for previous in seen), seen
    kept = solver._signs.copy()
    seen.clear()
    solver.solve(state, refs)  # one RTI step
    assert len(seen) == 1 and np.array_equal(seen[0], kept)
