"""The stand-ins' autopilot: the position hold moved from px4_sim unchanged, the vertical modes.

The hold is compared bit for bit with px4_sim's own before the move (the same process);
the vertical-speed hold flies a real plant.
"""

import subprocess
import types
from pathlib import Path

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_exp, quat_from_axis_angle, quat_multiply, yaw_of
from dq_nmpc_ros.simulation import GroundConfig, Plant, PlantConfig, hover_state
from dq_nmpc_ros.simulation.autopilot import VerticalSpeedHold, hold_command
from dq_nmpc_ros.vehicles import load_vehicle

ROOT = Path(__file__).resolve().parent.parent
COMMIT_BEFORE_MOVE = 'e0e0393'
VEHICLE = load_vehicle('px4_1500g')


def _hold_before_move():
    try:
        source = subprocess.run(
            ['git', 'show', f'{COMMIT_BEFORE_MOVE}:dq_nmpc_ros/tools/px4_sim.py'], cwd=ROOT,
            capture_output=True, text=True, check=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip(f'git history with commit {COMMIT_BEFORE_MOVE} not available')
    module = types.ModuleType('px4_sim_before_move')
    exec(compile(source, 'px4_sim_before_move.py', 'exec'), module.__dict__)
    return module.hold_command


def test_the_hold_is_px4_sims_hold_of_before_the_move_bit_for_bit():
    old_hold = _hold_before_move()
    rng = np.random.default_rng(5)
    v = VEHICLE
    for _ in range(300):
        state = hover_state(rng.normal(0.0, 2.0, 3))
        state[3:6] = rng.normal(0.0, 1.5, 3)
        state[6:10] = quat_exp(rng.normal(0.0, 0.6, 3))
        state[10:13] = rng.normal(0.0, 1.0, 3)
        target, yaw = rng.normal(0.0, 3.0, 3), rng.uniform(-np.pi, np.pi)
        args = (state, target, yaw, v.mass_kg, v.gravity_m_s2, v.body_rate_max_rad_s)
        rates, thrust = hold_command(*args)
        old_rates, old_thrust = old_hold(*args)
        np.testing.assert_array_equal(rates, old_rates)
        assert thrust == old_thrust


def _fly(plant, hold, climb, seconds, yaw, hold_xy=None, period=0.004):
    states = []
    for _ in range(int(round(seconds / period))):
        rates, thrust = hold.command(plant.state, climb, yaw, period, hold_xy)
        plant.command_rates_thrust(rates, thrust)
        states.append(plant.advance(period).copy())
    return np.array(states)


@pytest.mark.parametrize('hold_xy', [None, (0.5, -0.5)])
def test_vertical_speed_hold_descends_at_the_speed_level_and_rests_on_the_floor(hold_xy):
    plant = Plant(VEHICLE, PlantConfig(ground=GroundConfig(enabled=True)))
    start = hover_state((0.5, -0.5, 3.0))
    start[6:10] = quat_multiply(quat_from_axis_angle([0, 0, 1], 1.2),
                                quat_from_axis_angle([1, 0, 0], 0.3))  # tilted: it levels
    plant.reset(start)
    plant.command_rates_thrust(np.zeros(3), VEHICLE.hover_thrust_n)
    hold = VerticalSpeedHold(VEHICLE.mass_kg, VEHICLE.gravity_m_s2, VEHICLE.body_rate_max_rad_s)
    states = _fly(plant, hold, -0.5, 4.0, yaw_of(start[6:10]), hold_xy)
    steady = states[-250:]  # the last second, still in the air
    assert not plant.on_ground
    np.testing.assert_allclose(steady[:, 5], -0.5, atol=0.02)
    up = 1.0 - 2.0 * (steady[:, 7] ** 2 + steady[:, 8] ** 2)
    assert np.all(up > np.cos(np.radians(1.0)))  # level
    assert abs(yaw_of(plant.state[6:10]) - 1.2) < 0.05  # the heading held
    if hold_xy is not None:
        np.testing.assert_allclose(plant.state[0:2], hold_xy, atol=0.05)
    _fly(plant, hold, -0.5, 6.0, 1.2, hold_xy)
    assert plant.on_ground and plant.touchdowns[0][1] == pytest.approx(0.5, abs=0.05)
    # On the floor with a descent commanded the integrator takes the thrust down.
    rates, thrust = hold.command(plant.state, -0.5, 1.2, 0.004, hold_xy)
    assert thrust < 0.7 * VEHICLE.hover_thrust_n


def test_vertical_speed_hold_climbs():
    plant = Plant(VEHICLE, PlantConfig(ground=GroundConfig(enabled=True)))
    plant.reset(hover_state((0.0, 0.0, 0.0)))
    hold = VerticalSpeedHold(VEHICLE.mass_kg, VEHICLE.gravity_m_s2, VEHICLE.body_rate_max_rad_s)
    states = _fly(plant, hold, 1.0, 5.0, 0.0, (0.0, 0.0))
    assert not plant.on_ground
    np.testing.assert_allclose(states[-100:, 5], 1.0, atol=0.03)  # PI: settled after 5 s
