"""Goal planner (no ROS): a goal pose -> minimum-jerk reference samples from the current state."""

import math

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_from_axis_angle, quat_multiply, yaw_of
from dq_nmpc_ros.trajectories.goal import GOAL_MAX_SAMPLES, goal_duration_s, plan_goal
from dq_nmpc_ros.vehicles import load_vehicle


@pytest.fixture(scope='module')
def vehicle():
    return load_vehicle('paper_quad')


def _state(position, yaw):
    return np.concatenate([position, np.zeros(3), quat_from_axis_angle([0.0, 0.0, 1.0], yaw),
                           np.zeros(3)])


def test_duration_is_distance_over_speed_or_the_minimum():
    assert goal_duration_s([0, 0, 0], [3, 4, 0], 0.5, 2.0) == pytest.approx(10.0)
    assert goal_duration_s([0, 0, 0], [0.1, 0, 0], 0.5, 2.0) == pytest.approx(2.0)


def test_move_starts_at_the_state_ends_at_the_goal_at_rest_and_level(vehicle):
    start_s = 100.0
    goal_yaw = 2.5
    samples, duration = plan_goal(_state([1.0, 0.0, 1.0], -0.5), start_s, [2.0, 1.0, 1.5],
                                  quat_from_axis_angle([0.0, 0.0, 1.0], goal_yaw), vehicle,
                                  speed_m_s=0.5, min_duration_s=2.0, hold_s=1.0)
    assert duration == pytest.approx(math.sqrt(2.25) / 0.5)
    assert samples.time_s[0] == pytest.approx(start_s)
    assert samples.time_s[-1] >= start_s + duration + 1.0 - 1e-9
    np.testing.assert_allclose(samples.position[0], [1.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(samples.position[-1], [2.0, 1.0, 1.5], atol=1e-12)
    np.testing.assert_allclose(samples.velocity[[0, -1]], 0.0, atol=1e-12)
    assert yaw_of(samples.rotation[0]) == pytest.approx(-0.5, abs=1e-9)
    assert yaw_of(samples.rotation[-1]) == pytest.approx(goal_yaw, abs=1e-9)
    # Level at rest: hover thrust, body z along world z.
    np.testing.assert_allclose(samples.thrust_n[-1], vehicle.mass_kg * vehicle.gravity_m_s2,
                               rtol=1e-9)
    # The goal's roll/pitch are ignored: a tilted goal gives the same move.
    tilted = quat_multiply(quat_from_axis_angle([0.0, 0.0, 1.0], goal_yaw),
                           quat_from_axis_angle([1.0, 0.0, 0.0], 0.4))
    samples_tilted, _ = plan_goal(_state([1.0, 0.0, 1.0], -0.5), start_s, [2.0, 1.0, 1.5],
                                  tilted, vehicle, 0.5, 2.0, 1.0)
    np.testing.assert_allclose(samples_tilted.rotation, samples.rotation, atol=1e-9)


def test_speed_never_exceeds_the_min_jerk_peak(vehicle):
    samples, duration = plan_goal(_state([0.0, 0.0, 1.0], 0.0), 0.0, [5.0, 0.0, 1.0],
                                  [1.0, 0.0, 0.0, 0.0], vehicle, 1.0, 1.0)
    # Minimum jerk peaks at 15/8 of the mean speed, at half the duration.
    speed = np.linalg.norm(samples.velocity, axis=1)
    assert speed.max() == pytest.approx(15.0 / 8.0 * 5.0 / duration, rel=1e-3)


def test_long_moves_are_capped_in_samples(vehicle):
    samples, duration = plan_goal(_state([0.0, 0.0, 1.0], 0.0), 0.0, [500.0, 0.0, 1.0],
                                  [1.0, 0.0, 0.0, 0.0], vehicle, 0.5, 2.0)
    assert duration == pytest.approx(1000.0)
    assert len(samples.time_s) <= GOAL_MAX_SAMPLES + 2


@pytest.mark.parametrize('goal', [[math.nan, 0.0, 0.0], [0.0, 0.0]])
def test_bad_goal_raises_value_error(vehicle, goal):
    with pytest.raises(ValueError, match='goal_position'):
        plan_goal(_state([0.0, 0.0, 1.0], 0.0), 0.0, goal, [1.0, 0.0, 0.0, 0.0], vehicle, 0.5,
                  2.0)
