"""ControllerConfig, the two OCP definitions and NmpcController's command policy.

Failure handling uses real failures, not injected ones:

- a **QP failure**: a valid, measured state that tumbles at 30 rad/s about body x. With at
  most 0.45 N·m of torque (147 rad/s² on this inertia) the rate after one 75 ms shooting
  interval is still above the 10 rad/s body-rate bound, so the QP is infeasible and both
  HPIPM and DAQP report failure;
- a **non-finite step**: a finite state 1e200 m away, whose cost overflows;
- a **NaN state**, a wrong-shaped state and a NaN reference, rejected before solving.
"""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_from_axis_angle
from dq_nmpc_ros.common.config_io import flatten, read_yaml, ros_parameters_block
from dq_nmpc_ros.controllers.baseline_ocp import BaselineOcp, attitude_error
from dq_nmpc_ros.controllers.config import BaselineWeights, ControllerConfig, DqWeights
from dq_nmpc_ros.controllers.dq_ocp import DqOcp
from dq_nmpc_ros.controllers import nmpc as nmpc_module
from dq_nmpc_ros.controllers.nmpc import NmpcController
from dq_nmpc_ros.controllers.ocp import (
    ReferenceWindow, hover_reference, make_ocp, pack_reference, references_from_samples,
)
from dq_nmpc_ros.controllers.ocp_definition import REFERENCE_SIZE, split_reference
from dq_nmpc_ros.simulation import hover_state
from dq_nmpc_ros.trajectories import Circle, ReferenceConfig, make_trajectory, sample_reference
from dq_nmpc_ros.vehicles import VehicleConfig

CHECKOUT = Path(__file__).resolve().parent.parent
VEHICLE = VehicleConfig()
TARGET = (0.0, 0.0, 1.0)
N = ControllerConfig().horizon_steps
REFS = hover_reference(TARGET, count=N + 1)


@pytest.fixture(scope='module')
def controllers():
    """One controller per formulation (default configuration), shared by the module."""
    built = {name: NmpcController(ControllerConfig(controller_type=name), VEHICLE)
             for name in ('dq', 'baseline')}
    yield built


@pytest.fixture(params=['dq', 'baseline'])
def controller(request, controllers):
    """A shared controller, reset (and its configuration restored) around each test."""
    ctrl = controllers[request.param]
    config = ctrl.config
    ctrl.reset()
    yield ctrl
    if ctrl.config is not config:
        ctrl.update_config(config)
    ctrl.reset()


def _tilted_state(position=(0.4, -0.3, 1.3), angle=0.6):
    state = hover_state(position)
    state[6:10] = quat_from_axis_angle(np.array([0.3, 0.4, 0.866]) / np.linalg.norm(
        [0.3, 0.4, 0.866]), angle)
    return state


def _tumbling_state():
    state = hover_state(TARGET)
    state[10] = 30.0
    return state


def _warm_up(ctrl, steps=3, period=0.01):
    """A few good steps near the target; returns the last command and its time (s)."""
    command = None
    for k in range(steps):
        command = ctrl.step(hover_state((0.1, 0.0, 1.0)), REFS, time_s=k * period)
        assert command.status == 'ok' and not command.safe
    return command, (steps - 1) * period


def _assert_finite_command(command):
    assert math.isfinite(command.thrust_n)
    assert math.isfinite(command.collective_acceleration_m_s2)
    assert np.all(np.isfinite(command.torque_n_m)) and command.torque_n_m.shape == (3,)
    assert np.all(np.isfinite(command.body_rates_rad_s)) and command.body_rates_rad_s.shape == (3,)
    assert VEHICLE.thrust_min_n <= command.thrust_n <= VEHICLE.thrust_max_n
    assert np.all(np.abs(command.torque_n_m) <= np.asarray(VEHICLE.torque_max_n_m) + 1e-12)
    assert np.all(np.abs(command.body_rates_rad_s)
                  <= np.asarray(VEHICLE.body_rate_max_rad_s) + 1e-12)


def _assert_safe_hover_command(command, level=True):
    assert command.safe is True
    assert command.thrust_n == pytest.approx(VEHICLE.hover_thrust_n)
    assert command.predicted_states is None
    if level:
        np.testing.assert_allclose(command.body_rates_rad_s, 0.0, atol=1e-12)
    _assert_finite_command(command)


# --- configuration -------------------------------------------------------------------------------
def test_shipped_controller_yaml_loads():
    for path in (CHECKOUT / 'config' / 'controller.yaml', 'config/controller.yaml'):
        if not Path(path).is_absolute() and not Path(path).is_file():
            continue  # the relative form only works from the checkout root
        config = ControllerConfig.from_yaml(path, node='controller', section='nmpc')
        assert isinstance(config, ControllerConfig)
        assert config.controller_type in ('dq', 'baseline')
        assert config.horizon_steps == 20 and config.horizon_s == pytest.approx(1.5)
        assert config.step_s == pytest.approx(0.075)
        assert isinstance(config.dq, DqWeights) and isinstance(config.baseline, BaselineWeights)


def test_shipped_controller_yaml_lists_every_parameter():
    block = ros_parameters_block(read_yaml(CHECKOUT / 'config' / 'controller.yaml'),
                                 'controller')['nmpc']
    assert set(flatten(block)) == set(ControllerConfig().to_flat()), (
        'config/controller.yaml and ControllerConfig disagree on the parameter names')


def test_baseline_defaults_follow_sun_et_al():
    weights = ControllerConfig().baseline
    assert weights.position == (200.0, 200.0, 500.0)
    assert weights.velocity == (1.0, 1.0, 1.0)
    assert weights.attitude == (5.0, 5.0, 200.0)
    assert weights.rates == (1.0, 1.0, 1.0)


@pytest.mark.parametrize('changes, field', [
    ({'dq': {'pose': [40.0, 40.0, 0.0, 800.0, 800.0, 800.0]}}, 'dq.pose'),
    ({'dq': {'twist': [1.0, 1.0, 1.0, 1.0, 1.0, -1.0]}}, 'dq.twist'),
    ({'dq': {'input': [1.0, 1.0, 1.0]}}, 'dq.input'),
    ({'dq': {'terminal_pose': [float('nan')] * 6}}, 'dq.terminal_pose'),
    ({'baseline': {'attitude': [5.0, -5.0, 200.0]}}, 'baseline.attitude'),
    ({'baseline': {'terminal_rates': [0.0, 0.0, 0.0]}}, 'baseline.terminal_rates'),
    ({'qp_solver': 'mosek'}, 'qp_solver'),
    ({'controller_type': 'lqr'}, 'controller_type'),
    ({'horizon_steps': 1}, 'horizon_steps'),
    ({'horizon_steps': 500}, 'horizon_steps'),
    ({'horizon_s': 0.0}, 'horizon_s'),
    ({'horizon_s': float('nan')}, 'horizon_s'),
    ({'integrator_substeps': 0}, 'integrator_substeps'),
    ({'hpipm_mode': 'fast'}, 'hpipm_mode'),
    ({'sqp_mode': 'ipopt'}, 'sqp_mode'),
    ({'unit_norm': 'hard'}, 'unit_norm'),
    ({'unit_norm_band': 0.0}, 'unit_norm_band'),
    ({'qp_max_iter': 0}, 'qp_max_iter'),
    ({'sqp_tol': 0.0}, 'sqp_tol'),
    ({'max_consecutive_failures': 0}, 'max_consecutive_failures'),
    ({'recovery_sqp_iterations': 0}, 'recovery_sqp_iterations'),
    ({'horizon_steps': 2.5}, 'horizon_steps'),
    ({'compile': 'yes'}, 'compile'),
    ({'horizon_stepz': 20}, 'horizon_stepz'),
    ({'dq': {'posе': [1.0] * 6}}, 'dq.posе'),
])
def test_controller_config_errors_name_the_field(changes, field):
    with pytest.raises(ValueError, match=field.replace('.', r'\.')):
        ControllerConfig.from_dict(changes)


def test_controller_config_replace_validates():
    config = ControllerConfig().replace(horizon_steps=30, dq__pose=[1.0] * 6)
    assert config.horizon_steps == 30 and config.dq.pose == (1.0,) * 6
    assert config.step_s == pytest.approx(0.05)
    with pytest.raises(ValueError, match='horizon_steps'):
        ControllerConfig().replace(horizon_steps=0)


# --- OCP definitions ---------------------------------------------------------------------------
def test_make_ocp_by_name():
    config = ControllerConfig()
    assert isinstance(make_ocp(config, VEHICLE), DqOcp)
    assert isinstance(make_ocp(config, VEHICLE, 'baseline'), BaselineOcp)
    assert make_ocp(config, VEHICLE).nx == 14 and make_ocp(config, VEHICLE, 'baseline').nx == 13
    with pytest.raises(ValueError, match='lqr'):
        make_ocp(config, VEHICLE, 'lqr')


def test_reference_packing_round_trip():
    samples = sample_reference(Circle(1.0, 2.0, 1.0), np.arange(N + 1) * 0.075, VEHICLE)
    refs = references_from_samples(samples)
    assert refs.shape == (N + 1, REFERENCE_SIZE)
    p, v, r, w, f, tau = split_reference(refs[3])
    np.testing.assert_array_equal(p, samples.position[3])
    np.testing.assert_array_equal(v, samples.velocity[3])
    np.testing.assert_array_equal(r, samples.rotation[3])
    np.testing.assert_array_equal(w, samples.body_rates[3])
    assert f == samples.thrust_n[3]
    np.testing.assert_array_equal(tau, samples.torque_n_m[3])
    hover = hover_reference(TARGET, count=4)
    np.testing.assert_array_equal(hover, np.tile(pack_reference(
        TARGET, np.zeros(3), [1.0, 0.0, 0.0, 0.0], np.zeros(3), [9.81], np.zeros(3)), (4, 1)))


@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_stage_error_vanishes_on_the_reference(name):
    ocp = make_ocp(ControllerConfig(), VEHICLE, name)
    samples = sample_reference(Circle(1.0, 2.0, 1.0, yaw=0.4), [0.7], VEHICLE)
    ref = references_from_samples(samples)[0]
    p, v, r, w, f, tau = split_reference(ref)
    x = ocp.from_ne_state(np.concatenate([p, v, r, w]))
    u = np.concatenate([[f], tau])
    np.testing.assert_allclose(ocp.stage_error(x, u, ref), 0.0, atol=1e-12)
    np.testing.assert_allclose(ocp.terminal_error(x, ref), 0.0, atol=1e-12)
    # The opposite quaternion sign is the same attitude: the short-way error is still zero.
    flipped = x.copy()
    flipped[ocp.sign_slice] *= -1.0
    np.testing.assert_allclose(ocp.stage_error(flipped, u, ref), 0.0, atol=1e-12)
    np.testing.assert_allclose(ocp.to_ne_state(x), np.concatenate([p, v, r, w]), atol=1e-12)
    assert ocp.stage_weights().size == ocp.stage_error(x, u, ref).size == 16
    assert ocp.terminal_weights().size == ocp.terminal_error(x, ref).size == 12


def test_stage_errors_of_a_known_offset():
    ref = hover_reference(TARGET)[0]
    state = hover_state((0.4, 0.0, 1.0))
    state[6:10] = quat_from_axis_angle((0.0, 0.0, 1.0), 0.3)
    u = np.array([VEHICLE.hover_thrust_n, 0.0, 0.0, 0.0])
    baseline = BaselineOcp(ControllerConfig(), VEHICLE)
    error = baseline.stage_error(state, u, ref)
    np.testing.assert_allclose(error[0:3], [0.4, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(error[6:9], [0.0, 0.0, math.sin(0.15)], atol=1e-12)
    np.testing.assert_allclose(attitude_error(ref[6:10], -state[6:10]), error[6:9], atol=1e-12)
    dq = DqOcp(ControllerConfig(), VEHICLE)
    pose_error = dq.stage_error(dq.from_ne_state(state), u, ref)[0:6]
    # Ln(q̂_d* ⊠ q̂): rotation part ½φ; the translation part has the offset's size, halved.
    np.testing.assert_allclose(pose_error[0:3], [0.0, 0.0, 0.15], atol=1e-12)
    assert np.linalg.norm(pose_error[3:6]) == pytest.approx(0.2, rel=1e-9)


@pytest.mark.parametrize('bound', [True, False])
def test_bounds_come_from_the_vehicle(bound):
    ocp = make_ocp(ControllerConfig(bound_body_rates=bound), VEHICLE)
    lower, upper = ocp.input_bounds()
    np.testing.assert_array_equal(lower, [0.2, -0.45, -0.45, -0.45])
    np.testing.assert_array_equal(upper, [42.0, 0.45, 0.45, 0.45])
    lower, upper = ocp.state_bounds()
    rates = ocp.body_rates_slice
    if bound:
        np.testing.assert_array_equal(upper[rates], VEHICLE.body_rate_max_rad_s)
        np.testing.assert_array_equal(lower[rates], -np.asarray(VEHICLE.body_rate_max_rad_s))
    else:
        assert np.all(np.isinf(upper[rates]))
    others = np.ones(ocp.nx, dtype=bool)
    others[rates] = False
    assert np.all(np.isinf(lower[others])) and np.all(np.isinf(upper[others]))


@pytest.mark.parametrize('angle, iterations', [(0.9, 1), (1.1, 'recovery')])
def test_a_large_attitude_error_runs_the_recovery_sqp(controller, angle, iterations):
    # start_sqp_angle_rad (1.0) from the stage-0 reference; the position is close to it.
    controller.update_config(dataclasses.replace(controller.config, start_sqp_position_m=10.0))
    controller.step(hover_state(TARGET), REFS, time_s=0.0)  # warm: the next step is an RTI
    command = controller.step(_tilted_state(TARGET, angle), REFS, time_s=0.01)
    expected = controller.config.recovery_sqp_iterations if iterations == 'recovery' else 1
    assert command.stats.sqp_iterations == expected


# --- commands ------------------------------------------------------------------------------------
def test_command_comes_from_the_prediction(controller):
    command = controller.step(_tilted_state(), REFS, time_s=0.0)
    assert command.status == 'ok' and command.safe is False
    assert command.stats.sqp_iterations == controller.config.recovery_sqp_iterations
    xs, us = controller.solver.trajectory
    assert xs.shape == (N + 1, controller.ocp.nx) and us.shape == (N, 4)
    # Thrust and torque at node 0, body rates of the prediction at node 1.
    assert command.thrust_n == pytest.approx(us[0, 0], abs=1e-12)
    np.testing.assert_allclose(command.torque_n_m, us[0, 1:4], atol=1e-12)
    np.testing.assert_allclose(command.body_rates_rad_s, xs[1, controller.ocp.body_rates_slice],
                               atol=1e-12)
    assert command.collective_acceleration_m_s2 == pytest.approx(
        command.thrust_n / VEHICLE.mass_kg)
    assert command.predicted_states.shape == (N + 1, 13)
    np.testing.assert_allclose(command.predicted_states[0], _tilted_state(), atol=1e-8)
    _assert_finite_command(command)
    # Next step: RTI (one iteration) from the warm start.
    assert controller.step(_tilted_state(), REFS, time_s=0.01).stats.sqp_iterations == 1


# --- failure policy ------------------------------------------------------------------------------
@pytest.mark.parametrize('seed', range(4))
def test_warm_start_shift_interpolates_each_column_and_holds_the_last_row(seed):
    # _advance against numpy's interp on the grid 0..K-1, for shifts below one stage (its
    # fast path) and beyond it, up to past the end.
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(21, 18))
    grid = np.arange(len(rows))
    for steps in (0.0, *rng.uniform(0.0, 1.0, 3), 1.0, *rng.uniform(1.0, 30.0, 3)):
        advanced = nmpc_module._advance(rows, steps)
        points = np.minimum(grid + steps, grid[-1])
        expected = np.column_stack([np.interp(points, grid, column) for column in rows.T])
        np.testing.assert_allclose(advanced, expected, rtol=0, atol=1e-12, err_msg=str(steps))


def test_qp_failure_keeps_the_shifted_solution_then_commands_safe_hover(controller):
    _, t = _warm_up(controller)
    xs, us = (a.copy() for a in controller.solver.trajectory)
    lbu, ubu = controller.ocp.input_bounds()
    limit = controller.config.max_consecutive_failures
    assert limit == 3
    step_s = controller.config.step_s
    commands = []
    for k in range(limit + 1):
        # One whole shooting interval later each time: the shift moves exactly one node.
        command = controller.step(_tumbling_state(), REFS, time_s=t + (k + 1) * step_s)
        commands.append(command)
        assert command.status in ('qp_failed', 'nonfinite'), command.stats
        _assert_finite_command(command)
    for k, command in enumerate(commands[:limit - 1]):
        assert command.safe is False
        # The previous solution, shifted by k + 1 nodes.
        expected = np.clip(us[k + 1], lbu, ubu)
        assert command.thrust_n == pytest.approx(expected[0], abs=1e-9)
        np.testing.assert_allclose(command.torque_n_m, expected[1:4], atol=1e-9)
        # Less the estimator's rate-tracking bias (rates_thrust mode), as every command.
        np.testing.assert_allclose(
            command.body_rates_rad_s,
            xs[k + 2, controller.ocp.body_rates_slice] - command.rate_bias_rad_s, atol=1e-9)
    for command in commands[limit - 1:]:
        _assert_safe_hover_command(command, level=True)
        # Level attitude, spinning about x: the torque brakes the spin.
        assert command.torque_n_m[0] < 0.0
    # Recovery: a valid state solves again and the command is the NMPC's.
    t += (limit + 2) * step_s
    command = controller.step(hover_state((0.1, 0.0, 1.0)), REFS, time_s=t)
    assert command.status == 'ok' and command.safe is False
    assert command.predicted_states is not None
    command = controller.step(hover_state((0.1, 0.0, 1.0)), REFS, time_s=t + 0.01)
    assert command.status == 'ok' and command.safe is False


def test_failure_count_restarts_after_a_success(controller):
    _, t = _warm_up(controller)
    t += 0.01
    for _ in range(2):
        assert controller.step(_tumbling_state(), REFS, time_s=t).safe is False
        t += 0.01
    assert controller.step(hover_state((0.1, 0.0, 1.0)), REFS, time_s=t).status == 'ok'
    t += 0.01
    # Two more failures are again "previous solution" commands, not safe ones.
    for _ in range(2):
        command = controller.step(_tumbling_state(), REFS, time_s=t)
        assert command.status != 'ok' and command.safe is False
        t += 0.01
    assert controller.step(_tumbling_state(), REFS, time_s=t).safe is True


def test_nonfinite_step_is_a_failure_not_an_exception(controller):
    _, t = _warm_up(controller)
    t += 0.01
    far = hover_state((1e200, 0.0, 1.0))
    with np.errstate(all='ignore'):
        commands = [controller.step(far, REFS, time_s=t + 0.01 * k) for k in range(4)]
    for command in commands:
        assert command.status in ('nonfinite', 'qp_failed'), command.stats
        _assert_finite_command(command)
    assert [c.safe for c in commands] == [False, False, True, True]
    assert np.all(np.isfinite(controller.solver.w))
    assert controller.step(hover_state((0.1, 0.0, 1.0)), REFS, time_s=t + 0.05).status == 'ok'


@pytest.mark.parametrize('bad', [
    'nan', 'inf', 'short', 'quaternion', 'text', 'none',
])
def test_invalid_state_on_a_fresh_controller_gives_safe_hover(controller, bad):
    state = hover_state(TARGET)
    if bad == 'nan':
        state[4] = np.nan
    elif bad == 'inf':
        state[0] = np.inf
    elif bad == 'short':
        state = state[:12]
    elif bad == 'quaternion':
        state[6:10] = [0.5, 0.0, 0.0, 0.0]
    elif bad == 'text':
        state = 'not a state'
    else:
        state = None
    command = controller.step(state, REFS, time_s=0.0)
    assert command.status == 'invalid_state'
    _assert_safe_hover_command(command, level=True)
    np.testing.assert_allclose(command.torque_n_m, 0.0, atol=1e-12)
    # Recovery on the next valid state.
    command = controller.step(hover_state(TARGET), REFS, time_s=0.01)
    assert command.status == 'ok' and command.safe is False


def test_nan_state_after_good_steps_follows_the_failure_policy(controller):
    last, t = _warm_up(controller)
    t += 0.01
    state = hover_state(TARGET)
    state[2] = np.nan
    commands = [controller.step(state, REFS, time_s=t + 0.01 * k) for k in range(4)]
    assert [c.status for c in commands] == ['invalid_state'] * 4
    assert [c.safe for c in commands] == [False, False, True, True]
    for command in commands[:2]:
        _assert_finite_command(command)
        assert command.thrust_n == pytest.approx(last.thrust_n, rel=0.05)
    for command in commands[2:]:
        _assert_safe_hover_command(command, level=True)
    command = controller.step(hover_state(TARGET), REFS, time_s=t + 0.05)
    assert command.status == 'ok' and command.safe is False


def test_invalid_state_commands_the_shifted_previous_solution(controller):
    # nmpc.py's policy: an invalid state gets "the fallback command below", i.e. the previous
    # solution, shifted (by the time elapsed since the last solve), as for a QP failure.
    _, t = _warm_up(controller)
    _, us = (a.copy() for a in controller.solver.trajectory)
    step_s = controller.config.step_s
    state = hover_state(TARGET)
    state[2] = np.nan
    command = controller.step(state, REFS, time_s=t + step_s)
    assert command.status == 'invalid_state' and command.safe is False
    assert command.thrust_n == pytest.approx(us[1, 0], abs=1e-9)
    np.testing.assert_allclose(command.torque_n_m, us[1, 1:4], atol=1e-9)


@pytest.mark.parametrize('bad', ['nan', 'shape', 'quaternion'])
def test_invalid_reference_gives_status_and_fallback(controller, bad):
    refs = REFS.copy()
    if bad == 'nan':
        refs[5, 0] = np.nan
    elif bad == 'shape':
        refs = refs[:-1]
    else:
        refs[3, 6:10] = [2.0, 0.0, 0.0, 0.0]
    command = controller.step(hover_state(TARGET), refs, time_s=0.0)
    assert command.status == 'invalid_reference'
    _assert_safe_hover_command(command, level=True)
    # A reference quaternion slightly off unit is normalized and accepted.
    refs = REFS.copy()
    refs[:, 6:10] *= 1.02
    assert controller.step(hover_state(TARGET), refs, time_s=0.01).status == 'ok'


def test_safe_command_levels_a_tilted_vehicle(controller):
    state = hover_state(TARGET)
    state[6:10] = quat_from_axis_angle((1.0, 0.0, 0.0), 0.3)  # rolled about +x
    command = controller.safe_command(controller.step(None, REFS).stats, state)
    assert command.safe is True
    assert command.body_rates_rad_s[0] < 0.0  # roll back
    assert command.body_rates_rad_s[1] == pytest.approx(0.0, abs=1e-12)
    _assert_finite_command(command)


def test_daqp_controller_steps_and_never_raises():
    ctrl = NmpcController(ControllerConfig(qp_solver='daqp'), VEHICLE)
    command = ctrl.step(_tilted_state(), REFS, time_s=0.0)
    assert command.status == 'ok' and command.safe is False
    _assert_finite_command(command)
    for k in range(1, 4):
        command = ctrl.step(_tumbling_state(), REFS, time_s=0.01 * k)
        assert command.status != 'ok'
        _assert_finite_command(command)
    assert command.safe is True


# --- live configuration --------------------------------------------------------------------------
def test_update_config_changes_weights_without_rebuild(controller):
    config = controller.config
    controller.step(_tilted_state(), REFS, time_s=0.0)
    warm = controller.solver.w.copy()
    function, qp = controller.solver.lin.function, controller.solver.qp

    def step_from_warm_start():
        controller.solver.w = warm.copy()
        return controller.step(_tilted_state(), REFS, time_s=None)

    first = step_from_warm_start()
    again = step_from_warm_start()
    name = config.controller_type
    heavier = {'dq': {'dq__pose': [4000.0] * 6}, 'baseline': {'baseline__position': [
        5000.0] * 3}}[name]
    controller.update_config(config.replace(**heavier))
    changed = step_from_warm_start()
    assert controller.solver.lin.function is function and controller.solver.qp is qp
    assert first.status == again.status == changed.status == 'ok'
    assert again.thrust_n == pytest.approx(first.thrust_n, abs=1e-12)
    difference = np.abs(np.concatenate([[changed.thrust_n - first.thrust_n],
                                        changed.torque_n_m - first.torque_n_m,
                                        changed.body_rates_rad_s - first.body_rates_rad_s]))
    assert np.max(difference) > 1e-3
    controller.update_config(config)
    restored = step_from_warm_start()
    assert restored.thrust_n == pytest.approx(first.thrust_n, abs=1e-9)
    np.testing.assert_allclose(restored.body_rates_rad_s, first.body_rates_rad_s, atol=1e-9)


def test_update_config_takes_policy_settings_live(controller):
    controller.update_config(controller.config.replace(max_consecutive_failures=1))
    _, t = _warm_up(controller)
    assert controller.step(_tumbling_state(), REFS, time_s=t + 0.01).safe is True


@pytest.mark.parametrize('change', [
    {'horizon_steps': 30}, {'horizon_s': 2.0}, {'qp_solver': 'daqp'}, {'unit_norm': 'equality'},
    {'controller_type': 'other'}, {'bound_body_rates': False}, {'integrator_substeps': 2},
])
def test_update_config_that_needs_a_rebuild_raises(controller, change):
    (field, value), = change.items()
    if field == 'controller_type':
        value = 'baseline' if controller.config.controller_type == 'dq' else 'dq'
    config = controller.config
    function = controller.solver.lin.function
    with pytest.raises(ValueError, match=field):
        controller.update_config(config.replace(**{field: value}))
    assert controller.config is config and controller.solver.lin.function is function
    assert controller.step(_tilted_state(), REFS, time_s=0.0).status == 'ok'


# --- compiled vs virtual machine -----------------------------------------------------------------
@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_compiled_and_uncompiled_give_the_same_steps(name):
    # The QPs must be solved tighter than the 1e-9 compared: 'speed_abs' stops at a
    # complementarity of 1e-8, which leaves ~1e-7 in a step, so this uses 'speed'.
    config = ControllerConfig(controller_type=name, hpipm_mode='speed')
    compiled = NmpcController(config, VEHICLE)
    assert compiled.solver.lin.compiled, 'no C compiler: the compiled path was not exercised'
    plain = NmpcController(config, VEHICLE, compile_code=False)
    assert not plain.solver.lin.compiled
    source = Circle(1.0, 2.0, 1.0)
    states = [_tilted_state(), _tilted_state((0.35, -0.25, 1.25), 0.5),
              _tilted_state((0.3, -0.2, 1.2), 0.4), _tilted_state((0.25, -0.1, 1.1), 0.3)]
    for k, state in enumerate(states):
        t = 0.01 * k
        refs = references_from_samples(sample_reference(source, t + compiled.stage_times_s,
                                                        VEHICLE))
        if k:
            # Same inputs: both start this step from the compiled path's iterate.
            plain.solver.w = compiled.solver.w.copy()
        a = compiled.step(state, refs, time_s=t)
        b = plain.step(state, refs, time_s=t)
        assert a.status == b.status == 'ok'
        assert a.stats.sqp_iterations == b.stats.sqp_iterations
        # Commands to 1e-9 of their size (the start-up SQP's ten iterations carry the two
        # paths' rounding differences into rates of ~10 rad/s at ~2e-10 relative).
        assert abs(a.thrust_n - b.thrust_n) < 1e-9 * max(1.0, abs(b.thrust_n))
        for mine, theirs in ((a.torque_n_m, b.torque_n_m),
                             (a.body_rates_rad_s, b.body_rates_rad_s)):
            np.testing.assert_allclose(mine, theirs, rtol=0,
                                       atol=1e-9 * max(1.0, np.max(np.abs(theirs))))
        # The iterates: 1e-9 relative to their size (thrusts are ~10 N; the QP's weakly
        # weighted thrust directions amplify 1e-16 rounding differences to ~1e-9 N).
        scale = max(1.0, np.max(np.abs(a.predicted_states)), np.max(np.abs(
            compiled.solver.w)))
        np.testing.assert_allclose(compiled.solver.w, plain.solver.w, rtol=0,
                                   atol=1e-9 * scale)
    compiled.reset()


@pytest.mark.parametrize('points', [1, 2, 31])
def test_reference_window_matches_interpolate(points):
    source = make_trajectory(ReferenceConfig(trajectory='lissajous', v_max_m_s=5.0))
    samples = sample_reference(source, 3.0 + 0.06 * np.arange(points), VEHICLE)
    for start in (2.0, 3.0, 3.013, 3.06, 3.9, 10.0):  # before, at, between, past the end
        times = start + 0.075 * np.arange(21)
        expected = references_from_samples(samples.interpolate(times))
        assert ReferenceWindow(samples).at(times) == pytest.approx(expected, abs=1e-12)
