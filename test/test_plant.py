"""The simulated plant: hover, rate loop, motor lag, drag, loads, mismatch, latency, noise.

Every check compares the plant against a closed-form answer (constant accelerations,
exponential decays, first-order lags), so a wrong sign, frame or factor shows up.
"""

import math

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_conjugate, quat_from_axis_angle, quat_log, quat_multiply
from dq_nmpc_ros.simulation import Plant, PlantConfig, RateLoopConfig, hover_state
from dq_nmpc_ros.vehicles import VehicleConfig
from dq_nmpc_ros.vehicles.config import load_vehicle

VEHICLE = VehicleConfig()  # 1 kg, J = diag(0.00305587, 0.00159695, 0.00159687), no lag, no drag
G = VEHICLE.gravity_m_s2
START = (0.3, -0.2, 1.0)


def _plant(config=None, vehicle=VEHICLE, state=None):
    plant = Plant(vehicle, config or PlantConfig())
    plant.reset(hover_state(START) if state is None else state)
    return plant


# --- hover -----------------------------------------------------------------------------------
@pytest.mark.parametrize('mode', ['rates_thrust', 'wrench'])
@pytest.mark.parametrize('vehicle_name', ['default', 'px4_1500g'])
def test_hover_thrust_holds_altitude(mode, vehicle_name):
    # px4_1500g has a 33 ms motor lag and rotor drag: hover must still hold exactly.
    vehicle = VEHICLE if vehicle_name == 'default' else load_vehicle('px4_1500g')
    plant = _plant(PlantConfig(input_mode=mode), vehicle)
    if mode == 'wrench':
        plant.command_wrench(vehicle.hover_thrust_n, np.zeros(3))
    else:
        plant.command_rates_thrust(np.zeros(3), vehicle.hover_thrust_n)
    state = plant.advance(2.0)
    assert plant.time_s == pytest.approx(2.0)
    np.testing.assert_allclose(state[0:3], START, atol=1e-9)
    np.testing.assert_allclose(state[3:6], 0.0, atol=1e-9)
    np.testing.assert_allclose(state[6:10], [1.0, 0.0, 0.0, 0.0], atol=1e-9)


def test_thrust_above_hover_accelerates_up_and_is_clipped_to_the_bound():
    plant = _plant(PlantConfig(input_mode='wrench'))
    plant.command_wrench(VEHICLE.hover_thrust_n + 2.0, np.zeros(3))
    state = plant.advance(0.5)
    assert state[2] == pytest.approx(START[2] + 0.5 * 2.0 * 0.5 ** 2, abs=1e-9)
    plant = _plant(PlantConfig(input_mode='wrench'))
    plant.command_wrench(1000.0, np.zeros(3))  # clipped to thrust_max_n = 42 N
    state = plant.advance(0.2)
    accel = VEHICLE.thrust_max_n / VEHICLE.mass_kg - G
    assert state[5] == pytest.approx(accel * 0.2, abs=1e-9)


# --- rate loop -------------------------------------------------------------------------------
@pytest.mark.parametrize('axis', [0, 1, 2])
def test_rate_loop_tracks_a_rate_step(axis):
    plant = _plant()
    setpoint = np.zeros(3)
    setpoint[axis] = 2.0
    plant.command_rates_thrust(setpoint, VEHICLE.hover_thrust_n)
    rates = []
    for _ in range(500):
        plant.advance(plant.dt)
        rates.append(plant.state[10:13].copy())
    rates = np.array(rates)
    times = (np.arange(len(rates)) + 1) * plant.dt
    reached = np.flatnonzero(rates[:, axis] >= 0.9 * setpoint[axis])
    assert reached.size, f'never reached 90 %: max {rates[:, axis].max()}'
    assert times[reached[0]] < 0.2
    assert rates[0, axis] < 0.5 * setpoint[axis]  # a loop with dynamics, not a jump
    assert rates[:, axis].max() < 1.2 * setpoint[axis]
    assert rates[-1, axis] == pytest.approx(setpoint[axis], rel=0.03)
    others = [i for i in range(3) if i != axis]
    np.testing.assert_allclose(rates[:, others], 0.0, atol=1e-9)


def test_rate_loop_torque_respects_the_torque_bounds():
    # A huge rate step saturates the torque: the angular acceleration is capped at τ_max / J.
    plant = _plant()
    plant.command_rates_thrust((100.0, 0.0, 0.0), VEHICLE.hover_thrust_n)
    plant.advance(0.01)
    limit = VEHICLE.torque_max_n_m[0] / VEHICLE.inertia_kg_m2[0]
    assert plant.state[10] == pytest.approx(limit * 0.01, rel=1e-6)


def test_rate_loop_integrator_rejects_a_constant_moment():
    # kp = ki = 25: the integrator removes the error with the slow pole ≈ -1 /s.
    moment = (0.002, 0.0, 0.0)  # 0.4 % of the torque bound: within integrator_limit
    gains = RateLoopConfig(kp=(25.0, 25.0, 25.0), ki=(25.0, 25.0, 25.0),
                           integrator_limit=(1.0, 1.0, 1.0))
    expected_p_only = moment[0] / (VEHICLE.inertia_kg_m2[0] * 25.0)
    plant = _plant(PlantConfig(external_moment_n_m=moment, rate_loop=gains))
    plant.command_rates_thrust(np.zeros(3), VEHICLE.hover_thrust_n)
    plant.advance(0.5)
    early = plant.state[10]
    plant.advance(3.0)
    assert 0.0 < plant.state[10] < 0.1 * early
    no_integrator = _plant(PlantConfig(external_moment_n_m=moment, rate_loop=gains.replace(
        ki=(0.0, 0.0, 0.0))))
    no_integrator.command_rates_thrust(np.zeros(3), VEHICLE.hover_thrust_n)
    no_integrator.advance(1.0)
    # P only: the steady error M / (J kp) stays.
    assert no_integrator.state[10] == pytest.approx(expected_p_only, rel=0.02)


def test_rate_loop_integrator_limit_is_a_fraction_of_the_torque_authority():
    # PX4 (RateControl::updateIntegral, MC_RR_INT_LIM): the I term is clamped in normalized
    # torque. Table 3's moment is 3 % of the 0.45 N·m bound: the default 0.3 holds it; a
    # 0.01 limit supplies only 0.0045 N·m and leaves (M - 0.0045) / (J kp).
    moment = (0.01414, 0.0, 0.0)
    jx, kp = VEHICLE.inertia_kg_m2[0], RateLoopConfig().kp[0]
    default = _plant(PlantConfig(external_moment_n_m=moment))
    default.command_rates_thrust(np.zeros(3), VEHICLE.hover_thrust_n)
    default.advance(30.0)  # 6 integral time constants (kp / ki = 5 s)
    assert 0.0 < default.state[10] < 0.01 * moment[0] / (jx * kp)
    assert default.rate_integral[0] == pytest.approx(-moment[0] / VEHICLE.torque_max_n_m[0],
                                                     rel=0.02)
    small = _plant(PlantConfig(external_moment_n_m=moment, rate_loop=RateLoopConfig(
        integrator_limit=(0.01, 0.01, 0.01))))
    small.command_rates_thrust(np.zeros(3), VEHICLE.hover_thrust_n)
    small.advance(30.0)
    residual = (moment[0] - 0.01 * VEHICLE.torque_max_n_m[0]) / (jx * kp)
    assert small.state[10] == pytest.approx(residual, rel=0.02)
    assert small.rate_integral[0] == pytest.approx(-0.01)


# --- motor lag -------------------------------------------------------------------------------
def test_motor_lag_delays_thrust():
    tau, step, duration = 0.05, 2.0, 0.05
    hover = VEHICLE.hover_thrust_n

    def vertical_speed(time_constant):
        plant = _plant(PlantConfig(input_mode='wrench', motor_time_constant_s=time_constant))
        plant.command_wrench(hover + step, np.zeros(3))
        plant.advance(duration)
        return plant.state[5], plant.applied[0]

    v_lag, applied_lag = vertical_speed(tau)
    v_none, applied_none = vertical_speed(0.0)
    assert v_none == pytest.approx(step * duration, rel=1e-9)
    assert applied_none == pytest.approx(hover + step)
    # After one time constant the applied thrust covered 1 - 1/e of the step (exact for the
    # discrete lag at whole steps) and the speed follows the first-order lag's integral.
    assert applied_lag - hover == pytest.approx(step * (1.0 - math.exp(-1.0)), rel=1e-9)
    expected = step * (duration - tau * (1.0 - math.exp(-duration / tau)))
    assert v_lag == pytest.approx(expected, rel=0.05)
    assert v_lag < 0.5 * v_none


def test_motor_lag_defaults_to_the_vehicle_time_constant():
    vehicle = VEHICLE.replace(motor_time_constant_s=0.05)
    plant = _plant(PlantConfig(input_mode='wrench'), vehicle)  # motor_time_constant_s = -1
    plant.command_wrench(vehicle.hover_thrust_n + 2.0, np.zeros(3))
    plant.advance(0.05)
    assert plant.applied[0] - vehicle.hover_thrust_n == pytest.approx(
        2.0 * (1.0 - math.exp(-1.0)), rel=1e-9)


# --- drag, loads, mismatch ---------------------------------------------------------------------
@pytest.mark.parametrize('yaw, drag_factor, expected_rate', [
    (0.0, 1.0, 0.3),            # world x = body x: d_x
    (0.5 * math.pi, 1.0, 0.1),  # yawed 90°: world x = body -y: d_y
    (0.0, 2.0, 0.6),            # drag_factor scales the extra drag
])
def test_drag_decelerates(yaw, drag_factor, expected_rate):
    state = hover_state(START)
    state[3] = 2.0
    state[6:10] = quat_from_axis_angle((0.0, 0.0, 1.0), yaw)
    config = PlantConfig(input_mode='wrench', extra_drag_n_s_m=(0.3, 0.1, 0.1),
                         drag_factor=drag_factor)
    plant = _plant(config, state=state)
    plant.command_wrench(VEHICLE.hover_thrust_n, np.zeros(3))
    plant.advance(1.0)
    assert plant.state[3] == pytest.approx(2.0 * math.exp(-expected_rate / VEHICLE.mass_kg),
                                           rel=1e-6)
    np.testing.assert_allclose(plant.state[4:6], 0.0, atol=1e-9)


def test_vehicle_drag_is_used_and_scaled():
    vehicle = VEHICLE.replace(drag_coefficients_n_s_m=(0.2, 0.2, 0.2))
    state = hover_state(START)
    state[3] = 1.0
    plant = _plant(PlantConfig(input_mode='wrench', drag_factor=0.5), vehicle, state)
    plant.command_wrench(vehicle.hover_thrust_n, np.zeros(3))
    plant.advance(1.0)
    assert plant.state[3] == pytest.approx(math.exp(-0.1), rel=1e-6)


def test_external_force_shifts_the_position():
    force = np.array([0.5, -0.2, 0.3])
    plant = _plant(PlantConfig(input_mode='wrench', external_force_n=tuple(force)))
    plant.command_wrench(VEHICLE.hover_thrust_n, np.zeros(3))
    plant.advance(1.0)
    np.testing.assert_allclose(plant.state[0:3], np.asarray(START) + 0.5 * force, atol=1e-9)
    np.testing.assert_allclose(plant.state[3:6], force, atol=1e-9)


def test_external_moment_spins_the_body():
    plant = _plant(PlantConfig(input_mode='wrench', external_moment_n_m=(0.001, 0.0, 0.0)))
    plant.command_wrench(VEHICLE.hover_thrust_n, np.zeros(3))
    plant.advance(0.2)
    assert plant.state[10] == pytest.approx(0.001 / VEHICLE.inertia_kg_m2[0] * 0.2, rel=1e-9)


def test_mass_and_inertia_mismatch():
    # The nominal hover thrust cannot hold a 25 % heavier plant.
    plant = _plant(PlantConfig(input_mode='wrench', mass_factor=1.25))
    plant.command_wrench(VEHICLE.hover_thrust_n, np.zeros(3))
    plant.advance(0.5)
    accel = VEHICLE.hover_thrust_n / 1.25 - G
    assert plant.state[2] == pytest.approx(START[2] + 0.5 * accel * 0.25, abs=1e-9)
    plant = _plant(PlantConfig(input_mode='wrench', inertia_factor=2.0))
    plant.command_wrench(VEHICLE.hover_thrust_n, (0.01, 0.0, 0.0))
    plant.advance(0.1)
    assert plant.state[10] == pytest.approx(0.01 / (2.0 * VEHICLE.inertia_kg_m2[0]) * 0.1,
                                            rel=1e-9)


def test_torque_command_is_clipped_in_wrench_mode():
    plant = _plant(PlantConfig(input_mode='wrench'))
    plant.command_wrench(VEHICLE.hover_thrust_n, (10.0, 0.0, 0.0))
    plant.advance(0.01)
    limit = VEHICLE.torque_max_n_m[0] / VEHICLE.inertia_kg_m2[0]
    assert plant.state[10] == pytest.approx(limit * 0.01, rel=1e-6)


def test_non_finite_state_raises_floating_point_error():
    # The closed loop relies on this to stop a diverging run.
    plant = _plant(PlantConfig(input_mode='wrench'))
    plant.command_wrench(float('nan'), np.zeros(3))
    with pytest.raises(FloatingPointError):
        plant.advance(0.01)


# --- measurements ------------------------------------------------------------------------------
def test_latency_delays_the_measurement():
    latency = 0.02
    plant = _plant(PlantConfig(input_mode='wrench', latency_s=latency,
                               external_force_n=(1.0, 0.0, 0.0)))
    plant.command_wrench(VEHICLE.hover_thrust_n, np.zeros(3))
    truth = [(plant.time_s, plant.state.copy())]
    for _ in range(60):
        plant.advance(plant.dt)
        truth.append((plant.time_s, plant.state.copy()))
        time_s, measured = plant.measured_state()
        index = max(len(truth) - 1 - int(round(latency / plant.dt)), 0)
        assert time_s == pytest.approx(truth[index][0], abs=1e-12)
        np.testing.assert_array_equal(measured, truth[index][1])
    assert plant.time_s - time_s == pytest.approx(latency, abs=1e-12)
    assert not np.array_equal(measured, plant.state)


def test_no_latency_measures_the_current_state():
    plant = _plant(PlantConfig(input_mode='wrench', external_force_n=(1.0, 0.0, 0.0)))
    plant.advance(0.05)
    time_s, measured = plant.measured_state()
    assert time_s == pytest.approx(plant.time_s)
    np.testing.assert_array_equal(measured, plant.state)


NOISE = dict(position_noise_m=0.01, velocity_noise_m_s=0.05, attitude_noise_rad=0.02,
             rate_noise_rad_s=0.1)


def _measurements(plant, count):
    return np.array([plant.measured_state()[1] for _ in range(count)])


def test_noise_has_the_configured_standard_deviation():
    state = hover_state(START)
    state[6:10] = quat_from_axis_angle(np.array([1.0, 2.0, 2.0]) / 3.0, 0.7)
    plant = _plant(PlantConfig(seed=7, **NOISE), state=state)
    samples = _measurements(plant, 4000)
    errors = {
        'position_noise_m': samples[:, 0:3] - state[0:3],
        'velocity_noise_m_s': samples[:, 3:6] - state[3:6],
        'attitude_noise_rad': np.array([quat_log(quat_multiply(quat_conjugate(state[6:10]), r))
                                        for r in samples[:, 6:10]]),
        'rate_noise_rad_s': samples[:, 10:13] - state[10:13],
    }
    for name, error in errors.items():
        sigma = NOISE[name]
        # 12000 draws: the sample std is within 5 % (about 7 standard errors), the mean
        # within 5 standard errors, and the axes are independent.
        np.testing.assert_allclose(np.std(error, axis=0), sigma, rtol=0.05, err_msg=name)
        assert np.all(np.abs(np.mean(error, axis=0)) < 5 * sigma / math.sqrt(len(error))), name
        correlation = np.corrcoef(error.T)
        assert np.all(np.abs(correlation[~np.eye(3, dtype=bool)]) < 0.05), name
    np.testing.assert_allclose(np.linalg.norm(samples[:, 6:10], axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(plant.state, state)


def test_noise_is_reproducible_by_seed():
    first = _measurements(_plant(PlantConfig(seed=3, **NOISE)), 20)
    again = _measurements(_plant(PlantConfig(seed=3, **NOISE)), 20)
    other = _measurements(_plant(PlantConfig(seed=4, **NOISE)), 20)
    np.testing.assert_array_equal(first, again)  # bit for bit: same process, same binaries
    assert not np.allclose(first, other)
    override_plant = Plant(VEHICLE, PlantConfig(seed=4, **NOISE), seed=3)
    override_plant.reset(hover_state(START))
    np.testing.assert_array_equal(_measurements(override_plant, 20), first)  # seed= wins


# --- configuration -----------------------------------------------------------------------------
@pytest.mark.parametrize('field, value', [
    ('rate_hz', 10.0), ('rate_hz', float('nan')), ('input_mode', 'torques'),
    ('mass_factor', 0.0), ('mass_factor', float('inf')), ('inertia_factor', -1.0),
    ('drag_factor', -0.5), ('extra_drag_n_s_m', (0.1, 0.1)),
    ('extra_drag_n_s_m', (0.1, -0.1, 0.0)), ('external_force_n', (0.0, float('nan'), 0.0)),
    ('external_moment_n_m', (1.0,)), ('position_noise_m', -0.01),
    ('velocity_noise_m_s', float('nan')), ('attitude_noise_rad', -1.0),
    ('rate_noise_rad_s', -1.0), ('latency_s', -0.01), ('latency_s', 2.0),
])
def test_invalid_plant_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        PlantConfig(**{field: value})


@pytest.mark.parametrize('field, value', [
    ('kp', (0.0, 25.0, 12.0)), ('ki', (-1.0, 0.0, 0.0)), ('kd', (0.0, 0.0)),
    ('integrator_limit', (0.3, float('nan'), 0.3)),
])
def test_invalid_rate_loop_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=f'rate_loop.{field}'):
        RateLoopConfig(**{field: value})
    with pytest.raises(ValueError, match=f'rate_loop.{field}'):
        PlantConfig.from_dict({'rate_loop': {field: list(value)}})


def test_shipped_sim_yaml_loads():
    from dq_nmpc_ros.common.paths import config_file

    config = PlantConfig.from_yaml(config_file('sim.yaml'), node='sim', section='plant')
    # The shipped sim has a floor at z = 0; otherwise the defaults.
    assert config == PlantConfig().replace(**{'ground.enabled': True})
    with pytest.raises(ValueError, match='unknown PlantConfig key'):
        PlantConfig.from_dict({'rate_hertz': 100.0})
