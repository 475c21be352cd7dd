"""The disturbance estimator (estimation/disturbance.py) and the offset-free NMPC around it.

Real parts only: the estimator fed by the offline plant (simulation/plant.py), the compiled
NMPC flying that plant in closed loop.
"""

import math

import numpy as np
import pytest

from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.nmpc import NmpcController
from dq_nmpc_ros.controllers.ocp import hover_reference
from dq_nmpc_ros.controllers.offset_free import offset_free_reference
from dq_nmpc_ros.estimation.disturbance import DisturbanceConfig, DisturbanceEstimator
from dq_nmpc_ros.simulation import hover_state
from dq_nmpc_ros.simulation.closed_loop import run_closed_loop
from dq_nmpc_ros.simulation.config import PlantConfig
from dq_nmpc_ros.simulation.plant import Plant
from dq_nmpc_ros.trajectories.sources import Hover
from dq_nmpc_ros.vehicles import load_vehicle
from dq_nmpc_ros.vehicles.dynamics import dq_dynamics, newton_euler_dynamics, ne_to_dq_state

VEHICLE = load_vehicle('paper_quad')
PERIOD_S = 0.01
FORCE_N = np.array([1.0, -0.6, 0.4])
MOMENT_N_M = np.array([0.001, -0.0008, 0.0005])
#: Constant force/torque only (the drag and thrust-error channels confound a constant z
#: force with a constant hover thrust; they have their own checks below).
CONSTANT_ONLY = DisturbanceConfig(estimate_drag=False, estimate_thrust=False, input_mode='wrench')


def _open_loop(config, plant_config, seconds, thrust_n=None, torque=(0.0, 0.0, 0.0)):
    """Feed the estimator the plant's measurements under a constant wrench command."""
    plant = Plant(VEHICLE, plant_config)
    plant.reset(hover_state((0.0, 0.0, 1.0)))
    estimator = DisturbanceEstimator(config, VEHICLE)
    thrust = VEHICLE.hover_thrust_n if thrust_n is None else thrust_n
    previous = None
    for k in range(int(round(seconds / PERIOD_S))):
        time_s, state = plant.measured_state()
        estimator.update(time_s, state, *(previous or (None, None)))
        plant.command_wrench(thrust, torque)
        previous = (thrust, np.asarray(torque))
        plant.advance(PERIOD_S)
    return estimator


def test_converges_to_a_constant_force_and_torque_on_the_plant():
    plant = PlantConfig(input_mode='wrench', motor_time_constant_s=0.0,
                        external_force_n=tuple(FORCE_N), external_moment_n_m=tuple(MOMENT_N_M),
                        velocity_noise_m_s=0.005, rate_noise_rad_s=0.005)
    estimator = _open_loop(CONSTANT_ONLY, plant, 2.0)
    # 2 s = 10 time constants; the residual is the noise through the filter (~0.03 N).
    np.testing.assert_allclose(estimator.force_world_n, FORCE_N, atol=0.1)
    np.testing.assert_allclose(estimator.torque_body_n_m, MOMENT_N_M, atol=2e-4)
    assert estimator.counters() == {'rejected': 0, 'held': 0, 'resets': 0, 'clamps': 0}


def test_explains_the_thrust_shortfall_of_a_heavier_vehicle():
    # +20 % mass: the model's thrust gives 1/1.2 of the acceleration, an apparent force
    # -f/6 along the thrust axis. The estimator splits it into a thrust error c (< 0) and a
    # constant force; the split is biased (the two filters run in parallel), the sum at
    # the mean thrust is what the prediction needs.
    plant = Plant(VEHICLE, PlantConfig(input_mode='wrench', motor_time_constant_s=0.0,
                                       mass_factor=1.2))
    plant.reset(hover_state((0.0, 0.0, 1.0)))
    estimator = DisturbanceEstimator(DisturbanceConfig(estimate_drag=False), VEHICLE)
    previous = (None, None)
    for k in range(400):
        time_s, state = plant.measured_state()
        estimator.update(time_s, state, *previous)
        thrust = 1.2 * VEHICLE.hover_thrust_n * (1.0 + 0.2 * math.sin(2.0 * math.pi * k / 100))
        plant.command_wrench(thrust, np.zeros(3))
        previous = (thrust, np.zeros(3))
        plant.advance(PERIOD_S)
    mean_thrust = 1.2 * VEHICLE.hover_thrust_n
    explained = estimator.force_world_n[2] + estimator.thrust_error * mean_thrust
    assert explained == pytest.approx(-mean_thrust / 6.0, rel=0.1)
    assert -0.5 < estimator.thrust_error < -0.03


def test_bounded_under_nan_absurd_input_saturation_and_silence():
    config = DisturbanceConfig()
    estimator = DisturbanceEstimator(config, VEHICLE)
    state = hover_state((0.0, 0.0, 1.0))
    hover = VEHICLE.hover_thrust_n
    assert not estimator.update(0.0, state, None, None)
    assert estimator.update(0.01, state, hover, np.zeros(3))
    before = estimator.parameters()
    # NaN / inf / wrong size: rejected, the estimate held.
    for bad_state in (np.full(13, np.nan), np.r_[state[:3], np.inf, state[4:]], state[:5]):
        assert not estimator.update(0.02, bad_state, hover, np.zeros(3))
    assert not estimator.update(0.02, state, float('nan'), np.zeros(3))
    assert not estimator.update(float('nan'), state, hover, np.zeros(3))
    assert estimator.rejected == 5
    np.testing.assert_array_equal(estimator.parameters(), before)
    # Absurd but finite: a 1e6 m/s velocity jump and a 1e6 rad/s rate jump -> the clamps.
    absurd = state.copy()
    absurd[3:6] = 1e6
    absurd[10:13] = 1e6
    estimator.update(0.03, absurd, hover, np.zeros(3))
    assert np.all(np.isfinite(estimator.parameters()))
    assert np.linalg.norm(estimator.force_world_n) <= 0.8 * VEHICLE.mass_kg * 9.81 + 1e-9
    assert np.all(np.abs(estimator.torque_body_n_m)
                  <= 0.3 * np.asarray(VEHICLE.torque_max_n_m) + 1e-12)
    assert estimator.clamps > 0
    # Saturated thrust and the safe command: held.
    held = estimator.parameters()
    assert not estimator.update(0.04, state, VEHICLE.thrust_max_n, np.zeros(3))
    assert not estimator.update(0.05, state, hover, np.zeros(3), hold=True)
    assert estimator.held == 2
    np.testing.assert_array_equal(estimator.parameters(), held)
    # Silence longer than reset_gap_s: reset to zero.
    assert not estimator.update(0.05 + config.reset_gap_s + 0.1, state, hover, np.zeros(3))
    assert estimator.resets == 1
    np.testing.assert_array_equal(estimator.parameters(), np.zeros(10))


def test_rate_bias_is_bounded_under_nan_absurd_input_hold_and_silence():
    config = DisturbanceConfig(rate_bias_max_rad_s=0.5, rate_bias_deadband_rad_s=0.0,
                               rate_bias_time_constant_s=1.0)
    estimator = DisturbanceEstimator(config, VEHICLE)
    state = hover_state((0.0, 0.0, 1.0))
    state[10:13] = (0.2, -0.1, 0.05)        # turning 0.2 rad/s faster than commanded
    hover, sent = VEHICLE.hover_thrust_n, np.zeros(3)
    estimator.update(0.0, state, None, None)
    for k in range(1, 300):
        assert estimator.update(k * 0.01, state, hover, None, rates_rad_s=sent)
    # 3 s = 3 time constants: 95 % of the offset; the torque estimate is not claimed.
    np.testing.assert_allclose(estimator.rate_bias_rad_s, state[10:13], rtol=0.06)
    # A deadband shrinks what is fed forward towards zero, per axis (0.0475 -> 0).
    estimator.set_config(config.replace(rate_bias_deadband_rad_s=0.05))
    np.testing.assert_allclose(estimator.rate_bias_rad_s, (0.14, -0.045, 0.0), atol=0.01)
    assert estimator.rate_bias_rad_s[2] == 0.0
    estimator.set_config(config)
    np.testing.assert_array_equal(estimator.torque_body_n_m, np.zeros(3))
    before = estimator.rate_bias_rad_s
    for bad in ((np.nan, 0.0, 0.0), (0.0, np.inf, 0.0), (0.0, 0.0)):
        assert not estimator.update(3.0, state, hover, None, rates_rad_s=bad)
    assert estimator.rejected == 3
    np.testing.assert_array_equal(estimator.rate_bias_rad_s, before)
    # Absurd but finite: clamped per axis to rate_bias_max_rad_s.
    assert estimator.update(3.01, state, hover, None, rates_rad_s=(-1e9, 1e9, 0.0))
    bias = estimator.rate_bias_rad_s
    assert np.all(np.abs(bias) <= 0.5) and abs(bias[0]) == 0.5 and estimator.clamps > 0
    # The safe command and a saturated thrust hold it; silence resets it to zero.
    assert not estimator.update(3.02, state, hover, None, hold=True, rates_rad_s=sent)
    assert not estimator.update(3.03, state, VEHICLE.thrust_max_n, None, rates_rad_s=sent)
    np.testing.assert_array_equal(estimator.rate_bias_rad_s, bias)
    assert not estimator.update(3.03 + config.reset_gap_s + 0.1, state, hover, None,
                                rates_rad_s=sent)
    np.testing.assert_array_equal(estimator.rate_bias_rad_s, np.zeros(3))
    # In wrench mode the rate setpoint is not applied: no bias, the torque estimate instead.
    wrench = DisturbanceEstimator(config.replace(input_mode='wrench'), VEHICLE)
    wrench.update(0.0, state, None, None)
    wrench.update(0.01, state, hover, np.zeros(3), rates_rad_s=sent)
    np.testing.assert_array_equal(wrench.rate_bias_rad_s, np.zeros(3))


@pytest.mark.parametrize('changes, field', [
    ({'force_time_constant_s': 0.0}, 'force_time_constant_s'),
    ({'torque_time_constant_s': float('nan')}, 'torque_time_constant_s'),
    ({'force_limit_weight_fraction': 1.5}, 'force_limit_weight_fraction'),
    ({'torque_limit_fraction': -0.1}, 'torque_limit_fraction'),
    ({'reset_gap_s': -1.0}, 'reset_gap_s'),
    ({'thrust_error_max': 1.0}, 'thrust_error_max'),
    ({'input_mode': 'torque'}, 'input_mode'),
    ({'rate_bias_time_constant_s': 0.0}, 'rate_bias_time_constant_s'),
    ({'rate_bias_max_rad_s': float('nan')}, 'rate_bias_max_rad_s'),
    ({'rate_bias_deadband_rad_s': -0.01}, 'rate_bias_deadband_rad_s'),
])
def test_invalid_disturbance_config_is_refused_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        DisturbanceConfig(**changes)
    with pytest.raises(ValueError, match=field):
        ControllerConfig().replace(**{f'disturbance__{k}': v for k, v in changes.items()})


def test_zero_disturbance_leaves_models_and_reference_bit_for_bit():
    rng = np.random.default_rng(3)
    x_ne = hover_state((0.3, -0.2, 1.1))
    x_ne[3:6] = rng.normal(size=3)
    x_ne[10:13] = rng.normal(size=3)
    u = np.array([11.0, 0.01, -0.02, 0.003])
    zero = np.zeros(10)
    loads = {'force_world': zero[0:3], 'moment_body': zero[3:6], 'drag_body': zero[6:9],
             'thrust_error': 0.0}
    args = (VEHICLE.mass_kg, VEHICLE.inertia_matrix, VEHICLE.gravity_m_s2)
    np.testing.assert_array_equal(newton_euler_dynamics(x_ne, u, *args, **loads),
                                  newton_euler_dynamics(x_ne, u, *args))
    x_dq = ne_to_dq_state(x_ne)
    np.testing.assert_array_equal(dq_dynamics(x_dq, u, *args, **loads),
                                  dq_dynamics(x_dq, u, *args))
    ref = hover_reference((1.0, 2.0, 1.5), count=1)[0]
    np.testing.assert_array_equal(offset_free_reference(ref, zero), ref)
    # A force along -z (pushing down) needs more thrust, level attitude.
    pushed = offset_free_reference(ref, np.r_[0.0, 0.0, -2.0, np.zeros(7)])
    assert pushed[13] == pytest.approx(ref[13] + 2.0)
    np.testing.assert_allclose(pushed[6:10], ref[6:10], atol=1e-12)


# --- closed loop ------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def dq_controller():
    return NmpcController(ControllerConfig(), VEHICLE)


def _fly(controller, plant_config, seconds=4.0):
    """Hover at (0, 0, 1) m on the plant, the controller at 100 Hz."""
    return run_closed_loop(controller, Hover((0.0, 0.0, 1.0), 0.0), Plant(VEHICLE, plant_config),
                           seconds, initial_state=hover_state((0.0, 0.0, 1.0)))


def _final_offset(result, seconds=1.0):
    late = result.time_s >= result.time_s[-1] - seconds
    return float(np.mean(result.position_errors[late]))


def test_closed_loop_removes_the_steady_offset_of_a_constant_force(dq_controller):
    plant = PlantConfig(input_mode='rates_thrust', motor_time_constant_s=0.0,
                        external_force_n=(2.0, -1.5, 1.0))
    config = dq_controller.config
    try:
        dq_controller.update_config(config.replace(disturbance__enabled=False))
        off = _fly(dq_controller, plant)
        dq_controller.update_config(config.replace(disturbance__enabled=True))
        on = _fly(dq_controller, plant)
    finally:
        dq_controller.update_config(config)
    assert _final_offset(off) > 0.05          # today: a steady offset of ~0.1-0.2 m
    assert _final_offset(on) < 0.01           # offset-free
    last = on.disturbance[-1]
    np.testing.assert_allclose(last[0:2], (2.0, -1.5), atol=0.25)
    # Along z a constant force and the thrust error look alike in hover: their sum counts.
    thrust = float(np.mean(on.thrust_n[-100:]))
    assert last[2] + last[9] * thrust == pytest.approx(1.0, abs=0.25)


def test_enabled_false_is_bit_for_bit_the_controller_without_estimate(dq_controller):
    plant = PlantConfig(input_mode='rates_thrust', motor_time_constant_s=0.0,
                        external_force_n=(1.0, 0.5, 0.0), velocity_noise_m_s=0.01)
    config = dq_controller.config
    try:
        dq_controller.update_config(config.replace(disturbance__enabled=False))
        first = _fly(dq_controller, plant, 1.5)
        # Fly with the estimator, then switch it off live: the estimate resets and the
        # parameters go back to exact zeros, so the next flight repeats the first exactly.
        dq_controller.update_config(config.replace(disturbance__enabled=True))
        _fly(dq_controller, plant, 1.5)
        assert np.any(dq_controller.disturbance_estimate != 0.0)
        dq_controller.update_config(config.replace(disturbance__enabled=False))
        assert np.all(dq_controller.disturbance_estimate == 0.0)
        second = _fly(dq_controller, plant, 1.5)
    finally:
        dq_controller.update_config(config)
    np.testing.assert_array_equal(first.states, second.states)
    np.testing.assert_array_equal(first.thrust_n, second.thrust_n)
    np.testing.assert_array_equal(first.body_rates_cmd, second.body_rates_cmd)
    assert np.all(first.disturbance == 0.0)
    assert np.all(dq_controller.solver.lin_call.inputs['disturbance'] == 0.0)


def test_closed_loop_removes_the_steady_rate_and_position_offset_of_a_constant_moment(
        dq_controller):
    # rates_thrust: the autopilot's rate loop applies the torque. A P-only rate loop (no I
    # term, the worst case of a small MC_*_INT_LIM) leaves the rate offset M / (J kp).
    # 8 s: 4 time constants of the bias's low-pass.
    gains = PlantConfig().rate_loop.replace(ki=(0.0, 0.0, 0.0))
    moment = np.array([0.01, -0.01, 0.0])
    plant = PlantConfig(input_mode='rates_thrust', motor_time_constant_s=0.0,
                        external_moment_n_m=tuple(moment), rate_loop=gains)
    offset = moment / (np.asarray(VEHICLE.inertia_kg_m2) * np.asarray(gains.kp))
    config = dq_controller.config
    dead = config.disturbance.rate_bias_deadband_rad_s
    try:
        # The same estimator (force on) without its rate-bias channel: clamped to zero.
        dq_controller.update_config(config.replace(disturbance__rate_bias_max_rad_s=0.0))
        without = _fly(dq_controller, plant, 8.0)
        dq_controller.update_config(config.replace(disturbance__rate_bias_deadband_rad_s=0.0))
        exact = _fly(dq_controller, plant, 8.0)
        dq_controller.update_config(config)
        shipped = _fly(dq_controller, plant, 8.0)
        # The controller's diagnostics carry the bias it feeds forward.
        from dq_nmpc_ros.ros.disturbance_topic import disturbance_diagnostics
        values = disturbance_diagnostics(dq_controller)
        assert values['disturbance_input_mode'] == 'rates_thrust'
        assert [values[f'disturbance_rate_bias_rad_s_{a}'] for a in 'xyz'] == \
            shipped.rate_bias[-1].tolist() != [0.0, 0.0, 0.0]
    finally:
        dq_controller.update_config(config)

    def rate_error(result):
        # Measured body rates vs the rates the OCP planned (sent + bias), late in the flight.
        late = result.time_s >= result.time_s[-1] - 1.0
        planned = result.body_rates_cmd[late] + result.rate_bias[late]
        return np.abs(np.mean(result.states[late, 10:13] - planned, axis=0))

    assert _final_offset(without) > 0.02, _final_offset(without)   # 0.032 m here
    assert np.max(rate_error(without)) > 0.2                        # the full M / (J kp)
    # Without a deadband the offset goes: 0.002 m, 0.008 rad/s here.
    assert _final_offset(exact) < 0.008, _final_offset(exact)
    assert np.max(rate_error(exact)) < 0.02, rate_error(exact)
    np.testing.assert_allclose(exact.rate_bias[-1], offset, atol=0.015)
    # Shipped: all but the deadband is removed (0.010 m, 0.055 rad/s here).
    assert _final_offset(shipped) < 0.4 * _final_offset(without), _final_offset(shipped)
    assert np.max(rate_error(shipped)) < dead + 0.015, rate_error(shipped)
    # The torque estimate is not claimed in this mode.
    assert np.all(exact.disturbance[:, 3:6] == 0.0)
    assert np.all(shipped.disturbance[:, 3:6] == 0.0)


def test_estimate_disturbance_false_holds_the_estimate_and_the_solve_uses_it(dq_controller):
    # The controller node's freeze before takeoff: the estimator takes the sample with
    # hold=True (the estimate stays, bit for bit), the OCP keeps predicting with it, and the
    # next unfrozen step learns again from a one-step difference.
    plant = Plant(VEHICLE, PlantConfig(input_mode='rates_thrust', motor_time_constant_s=0.0,
                                       external_force_n=(2.0, -1.5, 1.0)))
    plant.reset(hover_state((0.0, 0.0, 1.0)))
    refs = hover_reference((0.0, 0.0, 1.0), mass_kg=VEHICLE.mass_kg,
                           gravity=VEHICLE.gravity_m_s2, count=dq_controller.N + 1)
    dq_controller.reset()

    def fly(steps, estimate):
        for _ in range(steps):
            time_s, state = plant.measured_state()
            command = dq_controller.step(state, refs, time_s, estimate_disturbance=estimate)
            plant.command_rates_thrust(command.body_rates_rad_s, command.thrust_n)
            plant.advance(PERIOD_S)
        return command

    fly(50, True)
    learned = dq_controller.disturbance_estimate
    assert np.linalg.norm(learned[0:3]) > 0.5
    held = dq_controller.estimator.held
    command = fly(30, False)
    np.testing.assert_array_equal(dq_controller.disturbance_estimate, learned)
    np.testing.assert_array_equal(command.disturbance_force_n, learned[0:3])
    np.testing.assert_array_equal(
        dq_controller.solver.lin_call.inputs['disturbance'].reshape(dq_controller.N, -1),
        np.tile(learned, (dq_controller.N, 1)))
    assert dq_controller.estimator.held == held + 30
    resets = dq_controller.estimator.resets
    fly(1, True)
    assert np.any(dq_controller.disturbance_estimate != learned)
    assert dq_controller.estimator.resets == resets  # the held samples kept the chain
    dq_controller.reset()
