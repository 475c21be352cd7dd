"""The plant's floor: resting, touchdowns, lift-off, stopped motors, and no change without it.

Each check compares the plant against a closed-form answer (free fall, the weight, the
floor height) or against the plant of the commit before the ground model (same process).
"""

import math
import subprocess
import types
from pathlib import Path

import numpy as np
import pytest

from dq_nmpc_ros.algebra import level_rotation, quat_from_axis_angle, quat_multiply, yaw_of
from dq_nmpc_ros.simulation import GroundConfig, Plant, PlantConfig, hover_state
from dq_nmpc_ros.vehicles import VehicleConfig
from dq_nmpc_ros.vehicles.config import load_vehicle

VEHICLE = VehicleConfig()  # 1 kg, no motor lag, no drag
G = VEHICLE.gravity_m_s2
WEIGHT = VEHICLE.hover_thrust_n
FLOOR = 0.25
GROUND = GroundConfig(enabled=True, height_m=FLOOR)
ROOT = Path(__file__).resolve().parent.parent
#: The last commit before the ground model: its plant is today's plant without a floor.
COMMIT_BEFORE_GROUND = 'e0e0393'


def _plant(position=(0.3, -0.2, FLOOR), vehicle=VEHICLE, **config):
    plant = Plant(vehicle, PlantConfig(ground=GROUND, **config))
    plant.reset(hover_state(position))
    return plant


def _steps(plant, seconds):
    """Advance in single steps; the states (n, 13) after each."""
    return np.array([plant.advance(plant.dt).copy() for _ in range(int(round(seconds /
                                                                            plant.dt)))])


def test_resting_under_idle_and_zero_thrust_stays_exactly_on_the_floor():
    plant = _plant()
    start = plant.state.copy()
    assert plant.on_ground
    plant.command_rates_thrust(np.zeros(3), 0.0)  # clipped to thrust_min_n: idle
    plant.advance(2.0)
    np.testing.assert_array_equal(plant.state, start)
    plant.set_motors(False)
    plant.advance(2.0)
    np.testing.assert_array_equal(plant.state, start)
    assert plant.on_ground and plant.touchdowns == [] and plant.max_penetration_m == 0.0


@pytest.mark.parametrize('height', [0.5, 2.0, 5.0])
def test_a_drop_touches_down_at_the_free_fall_speed_without_penetrating(height):
    plant = _plant((0.0, 0.0, FLOOR + height))
    plant.set_motors(False)  # no lag: the thrust is zero from the first step
    states = _steps(plant, math.sqrt(2 * height / G) + 0.5)
    assert np.min(states[:, 2]) >= FLOOR - 1e-3  # at every step: no penetration beyond 1 mm
    assert plant.max_penetration_m <= 1e-3
    assert plant.on_ground and len(plant.touchdowns) == 1
    time_s, speed = plant.touchdowns[0]
    # The speed at the end of the step that crossed the floor: within one step of free fall.
    assert math.sqrt(2 * G * height) - 1e-9 <= speed <= math.sqrt(2 * G * height) + G * plant.dt
    assert time_s == pytest.approx(math.sqrt(2 * height / G), abs=1.5 * plant.dt)
    assert plant.hard_landings == 1  # > 1 m/s
    landed = states[-1]
    np.testing.assert_array_equal(landed[3:6], 0.0)
    np.testing.assert_array_equal(landed[10:13], 0.0)
    assert landed[2] == FLOOR


def test_a_slow_touchdown_is_recorded_and_not_hard():
    plant = _plant((0.0, 0.0, FLOOR + 0.3))
    state = plant.state.copy()
    state[5] = -0.4  # descending at 0.4 m/s, thrust holding the speed
    plant.reset(state)
    plant.command_rates_thrust(np.zeros(3), WEIGHT)
    plant.advance(1.0)
    assert plant.on_ground and plant.hard_landings == 0
    assert plant.touchdowns[0][1] == pytest.approx(0.4, abs=1e-9)
    # A second touchdown is recorded too (every touchdown: time and speed, in order).
    plant.command_rates_thrust(np.zeros(3), 1.5 * WEIGHT)
    plant.advance(0.3)
    assert not plant.on_ground
    plant.set_motors(False)
    plant.advance(1.0)
    assert len(plant.touchdowns) == 2 and plant.touchdowns[1][0] > plant.touchdowns[0][0]
    assert plant.touchdowns[1][1] > 1.0 and plant.hard_landings == 1
    assert plant.last_touchdown == plant.touchdowns[1]


def test_touchdown_levels_the_vehicle_at_its_heading():
    tilted = quat_multiply(quat_from_axis_angle([0, 0, 1], 1.0),
                           quat_from_axis_angle([1, 0, 0], 0.3))
    state = hover_state((0.0, 0.0, FLOOR + 0.2))
    state[6:10] = tilted
    plant = _plant()
    plant.reset(state)
    plant.set_motors(False)
    plant.advance(0.5)
    assert plant.on_ground
    np.testing.assert_allclose(plant.state[6:10], quat_from_axis_angle([0, 0, 1], 1.0),
                               atol=1e-12)
    assert yaw_of(plant.state[6:10]) == pytest.approx(yaw_of(tilted))


@pytest.mark.parametrize('mode', ['rates_thrust', 'wrench'])
def test_no_sliding_or_tipping_under_tilt_commands_torque_and_wind(mode):
    start = hover_state((0.3, -0.2, FLOOR))
    start[6:10] = quat_from_axis_angle([0, 0, 1], -0.7)
    plant = _plant(input_mode=mode, external_force_n=(4.0, -3.0, 0.0))
    plant.reset(start)
    if mode == 'wrench':
        plant.command_wrench(0.9 * WEIGHT, (0.2, -0.2, 0.1))
    else:
        plant.command_rates_thrust((3.0, -3.0, 1.0), 0.9 * WEIGHT)
    plant.advance(2.0)
    np.testing.assert_array_equal(plant.state, start)
    assert plant.on_ground


@pytest.mark.parametrize('load_n', [0.0, -2.0, 1.5])
def test_lift_off_exactly_when_the_vertical_force_exceeds_the_weight(load_n):
    # Needed thrust: m g minus the external vertical load (a downforce needs more).
    needed = WEIGHT - load_n
    below = _plant(external_force_n=(0.0, 0.0, load_n))
    below.command_rates_thrust(np.zeros(3), needed * (1.0 - 1e-9))
    below.advance(1.0)
    assert below.on_ground and below.state[2] == FLOOR
    equal = _plant(external_force_n=(0.0, 0.0, load_n))
    equal.command_rates_thrust(np.zeros(3), needed)
    equal.advance(1.0)
    assert equal.on_ground and equal.state[2] == FLOOR
    above = _plant(external_force_n=(0.0, 0.0, load_n))
    excess = 0.5
    above.command_rates_thrust(np.zeros(3), needed + excess)
    above.advance(0.4)
    assert not above.on_ground
    # From rest: z = h + a t² / 2 with a = excess / m.
    assert above.state[2] == pytest.approx(FLOOR + 0.5 * excess / VEHICLE.mass_kg * 0.4 ** 2,
                                           rel=1e-6)


def test_stopped_motors_zero_the_wrench_below_the_thrust_bound():
    vehicle = load_vehicle('px4_1500g')  # 33 ms motor lag
    plant = _plant((0.0, 0.0, FLOOR + 3.0), vehicle=vehicle)
    plant.command_rates_thrust(np.zeros(3), vehicle.hover_thrust_n)
    plant.set_motors(False)
    plant.advance(0.033)
    # One motor time constant: spun down to e^-1 of hover, on the way to zero.
    assert plant.applied[0] == pytest.approx(vehicle.hover_thrust_n * math.exp(-1.0), rel=0.01)
    plant.advance(0.5)
    assert 0.0 <= plant.applied[0] < 1e-5 < vehicle.thrust_min_n
    plant.set_motors(True)  # the stored command acts again
    plant.advance(0.5)
    assert plant.applied[0] == pytest.approx(vehicle.hover_thrust_n, rel=1e-6)


def test_the_rate_integrator_is_frozen_on_the_floor_and_reset_with_the_motors_stopped():
    moment = (0.02, 0.0, 0.0)
    plant = _plant(external_moment_n_m=moment)
    plant.command_rates_thrust((0.5, 0.0, 0.0), 0.9 * WEIGHT)  # a rate error it cannot fix
    plant.advance(1.0)
    np.testing.assert_array_equal(plant.rate_integral, 0.0)  # PX4: no integration landed
    plant.command_rates_thrust(np.zeros(3), 1.2 * WEIGHT)
    plant.advance(1.0)  # in the air the I term rejects the moment
    flying = plant.rate_integral.copy()
    assert not plant.on_ground and flying[0] < -0.005
    plant.command_rates_thrust(np.zeros(3), 0.5 * WEIGHT)
    plant.advance(3.0)
    assert plant.on_ground
    frozen = plant.rate_integral.copy()
    plant.advance(1.0)
    np.testing.assert_array_equal(plant.rate_integral, frozen)
    plant.set_motors(False)  # PX4 resets it while disarmed
    plant.advance(0.01)
    np.testing.assert_array_equal(plant.rate_integral, 0.0)


def test_reset_below_the_floor_starts_on_it_and_no_ground_never_rests():
    plant = _plant((1.0, 2.0, FLOOR - 0.5))
    assert plant.on_ground and plant.state[2] == FLOOR
    free = Plant(VEHICLE, PlantConfig())
    free.reset(hover_state((0.0, 0.0, 0.0)))
    free.set_motors(False)
    free.advance(1.0)
    assert not free.on_ground and free.touchdowns == []
    assert free.state[2] == pytest.approx(-0.5 * G, rel=1e-9)  # it falls through: no floor


def test_invalid_ground_config_names_the_field():
    with pytest.raises(ValueError, match='ground.hard_landing_speed_m_s must be positive'):
        GroundConfig(hard_landing_speed_m_s=0.0)
    with pytest.raises(ValueError, match='ground.height_m'):
        PlantConfig.from_dict({'ground': {'height_m': float('nan')}})


def test_level_rotation_keeps_the_heading_for_numpy_and_casadi():
    import casadi as ca

    rng = np.random.default_rng(3)
    symbol = ca.SX.sym('r', 4)
    function = ca.Function('level', [symbol], [level_rotation(symbol)])
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        level = level_rotation(q)
        assert level[1] == level[2] == 0.0 and np.linalg.norm(level) == pytest.approx(1.0)
        assert yaw_of(level) == pytest.approx(yaw_of(q), abs=1e-9)
        assert np.dot(level, q) >= 0.0
        np.testing.assert_allclose(np.asarray(function(q)).ravel(), level, atol=1e-15)


def _plant_before_ground():
    """The Plant class of the commit before the ground model, or skip (no git history)."""
    try:
        source = subprocess.run(
            ['git', 'show', f'{COMMIT_BEFORE_GROUND}:dq_nmpc_ros/simulation/plant.py'],
            cwd=ROOT, capture_output=True, text=True, check=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip(f'git history with commit {COMMIT_BEFORE_GROUND} not available')
    module = types.ModuleType('plant_before_ground')
    exec(compile(source, 'plant_before_ground.py', 'exec'), module.__dict__)
    return module.Plant


@pytest.mark.parametrize('mode', ['rates_thrust', 'wrench'])
def test_without_a_ground_the_step_is_todays_bit_for_bit(mode):
    # Same process, same binaries: the offline experiments' numbers cannot move.
    old_plant = _plant_before_ground()
    vehicle = load_vehicle('px4_1500g')
    config = PlantConfig(input_mode=mode, mass_factor=1.1, external_force_n=(0.3, 0.0, -0.2),
                         external_moment_n_m=(0.01, 0.0, 0.0))
    old, new = old_plant(vehicle, config), Plant(vehicle, config)
    assert new._steps[True].serialize() == old._step.serialize()  # the same CasADi graph
    for plant in (old, new):
        plant.reset(hover_state((0.0, 0.0, 1.0)))
    rng = np.random.default_rng(1)
    for _ in range(200):
        rates, thrust = rng.normal(0.0, 1.0, 3), vehicle.hover_thrust_n * (1 + 0.3 * rng.normal())
        for plant in (old, new):
            if mode == 'wrench':
                plant.command_wrench(thrust, 0.05 * rates)
            else:
                plant.command_rates_thrust(rates, thrust)
        duration = int(rng.integers(1, 200)) * 0.001
        np.testing.assert_array_equal(old.advance(duration), new.advance(duration))
        np.testing.assert_array_equal(old.applied, new.applied)
        np.testing.assert_array_equal(old.rate_integral, new.rate_integral)


def test_a_hop_of_micrometres_after_a_touchdown_is_not_a_second_touchdown():
    plant = _plant((0.0, 0.0, FLOOR + 0.01))
    state = plant.state.copy()
    state[5] = -0.5
    plant.reset(state)
    plant.command_rates_thrust(np.zeros(3), 1.001 * WEIGHT)  # more than the weight at contact
    while not plant.touchdowns:
        plant.advance(plant.dt)
    plant.advance(2 * plant.dt)  # lifted off again by the excess thrust, micrometres
    assert not plant.on_ground and plant.state[2] - FLOOR < 1e-6
    plant.command_rates_thrust(np.zeros(3), 0.5 * WEIGHT)
    plant.advance(0.1)
    assert plant.on_ground and len(plant.touchdowns) == 1
    assert plant.touchdowns[0][1] == pytest.approx(0.5, abs=0.01)
    # A real flight (above 1 mm) ends in a recorded touchdown.
    plant.command_rates_thrust(np.zeros(3), 1.5 * WEIGHT)
    plant.advance(0.1)
    plant.command_rates_thrust(np.zeros(3), 0.5 * WEIGHT)
    plant.advance(0.5)
    assert plant.on_ground and len(plant.touchdowns) == 2
