"""The arena's soft position constraints in both OCPs (controllers/arena_constraints.py).

Each predicted node 1..N stays within ``Arena.constraint_bounds()`` (DQ-NMPC: general rows on
``dq_translation``; the baseline: boxes on its position), softly, through the direct HPIPM
binding; without an arena the problem and its solves are today's.
"""

import numpy as np
import pytest

from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.linearization import INPUTS, Linearization
from dq_nmpc_ros.controllers.nmpc import NmpcController
from dq_nmpc_ros.controllers.ocp import hover_reference, make_ocp, references_from_samples
from dq_nmpc_ros.controllers.qp import DirectHpipmQp
from dq_nmpc_ros.controllers.reference_nlp import solve_reference
from dq_nmpc_ros.experiments.arena_metrics import bounds_violation_m
from dq_nmpc_ros.mission.arena import Arena, load_arena
from dq_nmpc_ros.trajectories.flatness import sample_reference
from dq_nmpc_ros.trajectories.sources import paper_trajectory
from dq_nmpc_ros.vehicles.config import load_vehicle

VEHICLE = load_vehicle('paper_quad')
PAPER = load_arena('paper')  # constraint bounds x ±5, y ±1.75, z <= 3.15 m
BACKOFF = ControllerConfig().arena_backoff_m  # the OCP's bounds are this far inside them
FAR = Arena(min=(-1000.0, -1000.0, 0.0), max=(1000.0, 1000.0, 1000.0), margin_m=0.5)
NAMES = ['dq', 'baseline']
_CONTROLLERS = {}


def controller(name, arena=None, **options):
    """A controller built once per test module (reset before use)."""
    key = (name, arena, tuple(sorted(options.items())))
    if key not in _CONTROLLERS:
        config = ControllerConfig(controller_type=name, **options)
        _CONTROLLERS[key] = NmpcController(config, VEHICLE, arena=arena)
    _CONTROLLERS[key].reset()
    return _CONTROLLERS[key]


def state(position, velocity=(0.0, 0.0, 0.0)):
    """A level Newton-Euler state (13,) at ``position`` moving at ``velocity`` (m, m/s)."""
    return np.concatenate([position, velocity, [1.0, 0.0, 0.0, 0.0], np.zeros(3)])


def predicted_violation(ctrl):
    """Largest excursion (m) of the iterate's nodes 1..N beyond the paper arena's bounds."""
    return bounds_violation_m(ctrl.predicted_states()[1:, 0:3], *PAPER.constraint_bounds())


def lissajous_steps(ctrl, steps, stride=1):
    """Commands of ``ctrl`` replaying the Lissajous's own states (the same inputs every run)."""
    source = paper_trajectory('lissajous')
    commands = []
    for k in range(0, steps, stride):
        t = 0.01 * k
        start = sample_reference(source, [t], VEHICLE)
        x = np.concatenate([start.position[0], start.velocity[0], start.rotation[0],
                            start.body_rates[0]])
        refs = references_from_samples(sample_reference(source, t + ctrl.stage_times_s,
                                                        VEHICLE))
        commands.append(ctrl.step(x, refs, time_s=t))
    return commands


@pytest.mark.parametrize('name', NAMES)
def test_without_an_arena_the_problem_and_its_solves_are_todays(name):
    """arena=None: no 'arena' input, no extra row, the function's name of before; the solves
    of a controller built before an arena controller existed in this process and of one built
    after are bit for bit the same (nothing the arena builds leaks into the others)."""
    config = ControllerConfig(controller_type=name)
    lin = Linearization(make_ocp(config, VEHICLE), compile_code=False)
    assert lin.arena is None and lin.input_names == INPUTS
    assert lin.function.name() == f'lin_{name}_n20_soft_gauss_newton'
    assert lin.sparsity_a.size1() == lin.N * lin.nx  # the gap rows alone (soft unit norm)
    before = [c.thrust_n for c in lissajous_steps(NmpcController(config, VEHICLE), 60, 3)]
    controller(name, PAPER)  # an arena controller in the same process
    after = NmpcController(config, VEHICLE, arena=None)
    commands = lissajous_steps(after, 60, 3)
    assert [c.thrust_n for c in commands] == before
    assert all(c.status == 'ok' for c in commands)


@pytest.mark.parametrize('name', NAMES)
def test_an_arena_far_away_changes_no_command(name):
    """Where no arena row is active the Riccati recursion solves every QP, with or without
    the arena's (inactive) rows: the same commands within 1e-9 (summation order)."""
    plain = lissajous_steps(controller(name), 150)
    far = lissajous_steps(controller(name, FAR), 150)
    for a, b in zip(plain, far):
        assert b.stats.riccati_qps == b.stats.sqp_iterations  # every QP: Riccati alone
        assert abs(a.thrust_n - b.thrust_n) <= 1e-9
        np.testing.assert_allclose(b.body_rates_rad_s, a.body_rates_rad_s, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.predicted_states, a.predicted_states, rtol=0, atol=1e-9)


@pytest.mark.parametrize('name', NAMES)
@pytest.mark.parametrize('start, goal, axis', [
    ((4.0, 0.0, 1.5), (7.0, 0.0, 1.5), 0),    # 2 m beyond the x wall's bound
    ((0.0, 1.0, 1.5), (0.0, 3.5, 1.5), 1),    # beyond the y wall's
    ((0.0, 0.0, 2.5), (0.0, 0.0, 5.0), 2)])   # above the ceiling's
def test_a_reference_beyond_a_wall_stops_the_prediction_at_the_bound(name, start, goal, axis):
    """The prediction follows a hover reference beyond a wall up to the bound and no further
    (within 1e-6 m once the RTI steps settle); without the arena it crosses the bound."""
    refs = hover_reference(goal, count=21)
    x = state(start)
    results = {}
    for arena in (None, PAPER):
        ctrl = controller(name, arena)
        for k in range(30):  # the same measured state: the iterations settle
            command = ctrl.step(x, refs, time_s=0.01 * k)
            assert command.status == 'ok', command.stats.qp_message
        results[arena is not None] = ctrl.predicted_states()[1:, axis].max(), \
            predicted_violation(ctrl)
    bound = PAPER.constraint_bounds()[1][axis]
    assert results[False][0] > bound + 0.5  # without the arena the prediction goes beyond
    assert results[True][1] <= 1e-6
    # It goes as far as the bound less the OCP's back-off.
    assert bound - BACKOFF - 1e-3 < results[True][0] <= bound - BACKOFF + 1e-6


@pytest.mark.parametrize('name', NAMES)
def test_riccati_first_takes_the_inactive_arena_and_hpipm_the_active_one(name):
    """An RTI QP whose arena rows are inactive is solved by the Riccati recursion alone; one
    whose prediction reaches a bound goes to HPIPM (slacks), and both are 'ok'."""
    ctrl = controller(name, PAPER)
    inside = hover_reference((0.0, 0.0, 1.5), count=21)
    x = state((0.0, 0.0, 1.5))
    for k in range(3):
        stats = ctrl.step(x, inside, time_s=0.01 * k).stats
    assert stats.sqp_iterations == 1 and stats.riccati_qps == 1 and stats.qp_iterations == 0
    towards = hover_reference((5.4, 0.0, 1.5), count=21)  # 0.4 m beyond the bound
    x = state((4.6, 0.0, 1.5), (2.0, 0.0, 0.0))  # 0.8 m away (RTI), 2 m/s towards it
    for _ in range(10):  # no time: no shift of the warm start, the RTI iterations settle
        stats = ctrl.step(x, towards).stats
        assert stats.status == 'ok'
    assert stats.sqp_iterations == 1 and stats.riccati_qps == 0 and stats.qp_iterations > 0
    assert predicted_violation(ctrl) < 1e-6
    assert ctrl.predicted_states()[1:, 0].max() > 5.0 - BACKOFF - 1e-3  # the bound is active


@pytest.mark.parametrize('name', NAMES)
@pytest.mark.parametrize('hessian, tolerance', [('gauss_newton', 1e-7), ('exact', 1e-5)])
def test_full_sqp_with_an_active_arena_converges_to_the_reference_nlp(name, hessian, tolerance):
    """The full SQP (line search, partially condensed QPs, N-stage QPs near the tolerance)
    converges with arena rows active, to IPOPT's solution of the same soft NLP, with the
    prediction on the bound. sqp_hessian 'exact' adds the rows' curvature (DQ-NMPC); its
    Newton QPs (robust mode) leave DQ-NMPC's stationarity at about 2e-6 (docs/flight.md)."""
    ctrl = controller(name, PAPER, sqp_hessian=hessian)
    solver = ctrl.solver
    x0 = ctrl.to_ocp_state(state((4.0, 0.0, 1.5)))
    refs = hover_reference((7.0, 0.0, 1.5), count=21).T
    solver.initialize(x0)
    stats = solver.solve(x0, refs, max_iterations=100, tolerance=tolerance, line_search=True)
    assert stats.status == 'ok' and stats.kkt_max < tolerance, (stats.status, stats.kkt)
    assert predicted_violation(ctrl) <= 1e-7
    reference = solve_reference(solver, x0, refs)
    assert reference.success
    assert np.abs(reference.w - solver.w).max() < 1e-4
    # the soft NLP's cost: IPOPT's relaxed bounds let its slacks go to about -1e-8 each
    assert abs(reference.cost - stats.cost) < 1e-5 * stats.cost


@pytest.mark.parametrize('name', NAMES)
def test_a_vehicle_too_fast_to_stop_gets_slack_not_a_failure(name):
    """0.1 m from the bound and moving outwards at 6 m/s, the prediction must cross it (the
    thrust and rate limits cannot stop the vehicle in time): the hard problem has no solution,
    the soft one does. The commands stay the NMPC's (ok, not the safe command), each RTI step
    too, and the prediction turns back inside the bound by the end of the horizon."""
    ctrl = controller(name, PAPER)
    x = state((4.9, 0.0, 1.5), (6.0, 0.0, 0.0))
    refs = hover_reference((4.0, 0.0, 1.5), count=21)
    for k in range(5):
        command = ctrl.step(x, refs, time_s=0.01 * k)
        assert command.status == 'ok' and not command.safe
        predicted = command.predicted_states[:, 0]
        assert predicted[1:].max() > 5.2  # beyond the bound: slack
        assert predicted[-1] <= 5.0 + 1e-6


def test_bad_slack_weights_are_refused_naming_them():
    for fields, name in (({'arena_slack_l1': 0.0}, 'arena_slack_l1'),
                         ({'arena_slack_l1': float('nan')}, 'arena_slack_l1'),
                         ({'arena_slack_l2': -1.0}, 'arena_slack_l2'),
                         ({'arena_slack_l2': float('inf')}, 'arena_slack_l2')):
        with pytest.raises(ValueError, match=name):
            ControllerConfig(**fields)
    ctrl = controller('dq', PAPER)
    with pytest.raises(ValueError, match='arena_slack_l1'):  # a rebuild field
        ctrl.update_config(ctrl.config.replace(arena_slack_l1=2e4))


@pytest.mark.parametrize('options', [{'qp_solver': 'daqp'}, {'qp_solver': 'qrqp'},
                                     {'qp_solver': 'osqp'}, {'hpipm_interface': 'casadi'}])
def test_back_ends_without_slacks_refuse_an_arena(options):
    """Only the direct HPIPM binding has slacks: the others refuse an arena at construction
    (before the build), naming the back end; without an arena they build as before."""
    config = ControllerConfig(**options)
    with pytest.raises(ValueError, match='needs the direct HPIPM binding'):
        NmpcController(config, VEHICLE, compile_code=False, arena=PAPER)
    with pytest.raises(ValueError, match='arena must be an Arena'):
        make_ocp(config, VEHICLE, arena={'min': [0, 0, 0]})


def test_the_arena_controller_runs_on_the_direct_binding_with_its_slacks():
    ctrl = controller('baseline', PAPER)
    assert isinstance(ctrl.solver.qp, DirectHpipmQp)
    lin = ctrl.solver.lin
    # baseline: boxes on x, y, z of nodes 1..N beside the body rates; no general row
    assert list(lin.box_states()) == [0, 1, 2, 10, 11, 12] and lin.ng == 0
    dq = controller('dq', PAPER).solver.lin
    assert dq.ng == 3 and dq.sparsity_a.size1() == dq.N * (dq.nx + 3)


def test_bounds_violation_counts_each_side_and_ignores_the_open_one():
    low, high = PAPER.constraint_bounds()  # z has no lower bound
    inside = [[0.0, 0.0, 1.0], [4.9, -1.7, 3.1], [0.0, 0.0, -50.0]]
    assert bounds_violation_m(inside, low, high) == 0.0
    assert bounds_violation_m([[5.25, 0.0, 1.0]], low, high) == pytest.approx(0.25)
    assert bounds_violation_m([[0.0, -2.0, 1.0], [0.0, 0.0, 3.5]], low, high) == \
        pytest.approx(0.35)


def test_track_and_solve_time_report_the_arena(tmp_path):
    """track --arena: the circle of radius 4 m leaves the arena; the vehicle stays inside, the
    prediction at the bound. solve-time --compare-arena: both controllers' timings."""
    import json

    from dq_nmpc_ros.experiments.__main__ import run_command
    path = tmp_path / 'track.json'
    run_command(['track', '--controller', 'baseline', '--trajectory', 'circle', '--radius', '4',
                 '--duration', '2.5', '--arena', 'config/arenas/paper.yaml', '--json', path],
                quiet=True)
    arena = json.loads(path.read_text())['arena']
    assert arena['inside'] and 0.49 < arena['min_margin_m'] < 0.5 + BACKOFF  # at the y bound
    assert 0.0 <= arena['prediction_max_violation_m'] < 1e-3
    # at most the slack's price l1 + l2 s (reached where node 1 had to cross the bound; the
    # slack is past the OCP's bound, BACKOFF inside the arena's)
    slack = arena['prediction_max_violation_m'] + BACKOFF
    assert 1e2 < arena['max_multiplier'] <= 1e4 + 1e2 * slack + 1e-6
    path = tmp_path / 'solve_time.json'
    run_command(['solve-time', '--controller', 'baseline', '--steps', '20', '--warmup', '10',
                 '--arena', 'paper', '--compare-arena', '--json', path], quiet=True)
    result = json.loads(path.read_text())
    assert result['arena']['inside'] and result['arena']['prediction_max_violation_m'] == 0.0
    for key in ('none', 'arena'):
        assert result['interleaved'][key]['rti_steps'] == 20
        assert result['interleaved'][key]['statuses'] == {'ok': 30}
