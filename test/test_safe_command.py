"""The levelling fallback (controllers/safe_command.py) at any tilt, upside down included.

A command "turns toward level" when rotating the body by the commanded rates for a short
time reduces the tilt (the angle between body z and world up).
"""

import math

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_exp, quat_from_axis_angle, quat_multiply
from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.nmpc import NmpcController
from dq_nmpc_ros.controllers.ocp import hover_reference
from dq_nmpc_ros.controllers.safe_command import level_command, tilt_vector
from dq_nmpc_ros.controllers.sqp import SolveStats
from dq_nmpc_ros.simulation import hover_state
from dq_nmpc_ros.vehicles import VehicleConfig

VEHICLE = VehicleConfig()
ANGLES_DEG = (0.0, 45.0, 90.0, 150.0, 179.0, 180.0)
AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (1.0, 1.0, 0.0), (0.6, -0.3, 0.74), (-0.2, 0.5, -0.9))
YAWS = (0.0, 2.0)


def _rotation(axis, angle_deg, yaw):
    """Yaw about world z after a rotation about ``axis`` (body to world)."""
    axis = np.asarray(axis) / np.linalg.norm(axis)
    return quat_multiply(quat_from_axis_angle((0.0, 0.0, 1.0), yaw),
                         quat_from_axis_angle(axis, math.radians(angle_deg)))


def _tilt(rotation):
    return float(np.linalg.norm(tilt_vector(rotation)))


def _assert_bounded(command):
    assert math.isfinite(command.thrust_n)
    assert VEHICLE.thrust_min_n <= command.thrust_n <= VEHICLE.thrust_max_n
    for values, limit in ((command.body_rates_rad_s, VEHICLE.body_rate_max_rad_s),
                          (command.torque_n_m, VEHICLE.torque_max_n_m)):
        assert values.shape == (3,) and np.all(np.isfinite(values))
        assert np.all(np.abs(values) <= np.asarray(limit) + 1e-12)


@pytest.mark.parametrize('angle_deg', ANGLES_DEG)
@pytest.mark.parametrize('axis', AXES)
@pytest.mark.parametrize('yaw', YAWS)
def test_level_command_turns_toward_level_at_any_tilt(angle_deg, axis, yaw):
    rotation = _rotation(axis, angle_deg, yaw)
    tilt = _tilt(rotation)
    command = level_command(rotation, np.zeros(3), VEHICLE)
    _assert_bounded(command)
    assert command.tilt_rad == pytest.approx(tilt)
    # The tilt of a rotation about a horizontal axis is its angle, whatever the yaw.
    horizontal = np.asarray(axis, dtype=float)
    if horizontal[2] == 0.0:
        assert tilt == pytest.approx(math.radians(angle_deg), abs=1e-9)
    # No yaw rate: the yaw is kept.
    assert command.body_rates_rad_s[2] == pytest.approx(0.0, abs=1e-12)
    if tilt < 1e-9:
        np.testing.assert_allclose(command.body_rates_rad_s, 0.0, atol=1e-12)
    else:
        assert np.linalg.norm(command.body_rates_rad_s) > 1.0  # not vanishing near 180°
        turned = quat_multiply(rotation, quat_exp(command.body_rates_rad_s * 0.01))
        assert _tilt(turned) < tilt - 1e-4
    # Never thrust toward the ground when inverted.
    if tilt > math.radians(90.0) + 1e-9:
        assert command.thrust_n == VEHICLE.thrust_min_n
    elif tilt < math.radians(90.0) - 1e-9:
        assert command.thrust_n == pytest.approx(VEHICLE.hover_thrust_n)


def test_exactly_upside_down_rolls_about_body_x():
    for rotation in (np.array([0.0, 1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0, 0.0])):
        np.testing.assert_allclose(tilt_vector(rotation), [math.pi, 0.0, 0.0], atol=1e-12)
        command = level_command(rotation, None, VEHICLE)
        assert command.body_rates_rad_s[0] == pytest.approx(VEHICLE.body_rate_max_rad_s[0])
        assert command.thrust_n == VEHICLE.thrust_min_n
        np.testing.assert_array_equal(command.torque_n_m, 0.0)  # rates unknown: no torque


def test_torque_tracks_the_levelling_rate():
    rotation = _rotation((1.0, 0.0, 0.0), 45.0, 0.0)
    spinning = level_command(rotation, np.array([5.0, 0.0, 0.0]), VEHICLE)
    assert spinning.body_rates_rad_s[0] < 0.0
    assert spinning.torque_n_m[0] == pytest.approx(-VEHICLE.torque_max_n_m[0])  # brakes, clipped
    _assert_bounded(spinning)


@pytest.mark.parametrize('rotation, rates', [
    (None, None), ([np.nan, 0.0, 0.0, 0.0], np.zeros(3)), (np.zeros(4), np.zeros(3)),
    ('text', 'text'), ([1.0, 0.0], [0.0]), ([1.0, 0.0, 0.0, 0.0], [np.inf, 0.0, 0.0]),
])
def test_bad_input_gives_a_bounded_command(rotation, rates):
    command = level_command(rotation, rates, VEHICLE)
    _assert_bounded(command)
    if rotation is None or np.asarray(rotation, dtype=object).shape != (4,) or \
            not np.all(np.isfinite(np.asarray(rotation, dtype=float))) or \
            not np.any(np.asarray(rotation, dtype=float)):
        assert command.thrust_n == pytest.approx(VEHICLE.hover_thrust_n)
        np.testing.assert_array_equal(command.body_rates_rad_s, 0.0)


def test_a_non_unit_rotation_is_normalized():
    rotation = _rotation((0.0, 1.0, 0.0), 150.0, 0.0)
    a = level_command(rotation, np.zeros(3), VEHICLE)
    b = level_command(3.0 * rotation, np.zeros(3), VEHICLE)
    np.testing.assert_allclose(a.body_rates_rad_s, b.body_rates_rad_s, atol=1e-12)


def test_controller_safe_command_uses_the_levelling_law():
    controller = NmpcController(ControllerConfig(), VEHICLE)
    state = hover_state((0.0, 0.0, 1.0))
    state[6:10] = _rotation((1.0, 0.0, 0.0), 179.0, 0.5)
    state[10:13] = (0.3, -0.2, 0.1)
    command = controller.safe_command(SolveStats(status='qp_failed'), state)
    expected = level_command(state[6:10], state[10:13], VEHICLE)
    assert command.safe is True and command.status == 'qp_failed'
    assert command.thrust_n == VEHICLE.thrust_min_n == expected.thrust_n
    np.testing.assert_array_equal(command.body_rates_rad_s, expected.body_rates_rad_s)
    np.testing.assert_array_equal(command.torque_n_m, expected.torque_n_m)
    assert command.collective_acceleration_m_s2 == pytest.approx(
        VEHICLE.thrust_min_n / VEHICLE.mass_kg)
    # An inverted, invalid-reference step falls back to the same law.
    refs = hover_reference((0.0, 0.0, 1.0), count=controller.N + 1)
    refs[0, 0] = np.nan
    fallback = controller.step(state, refs, time_s=0.0)
    assert fallback.safe is True and fallback.status == 'invalid_reference'
    assert fallback.thrust_n == VEHICLE.thrust_min_n
