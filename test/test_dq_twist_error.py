"""The DQ twist error compares the desired and current twists in one frame (dq_ocp.py).

The reference's body rates live in the desired body frame and the state's in the current
one; the error rotates the desired twist into the current body frame first, so a state
that moves exactly as the reference does (same world velocity, same world angular
velocity) has zero twist error at any attitude error.
"""

import numpy as np

from dq_nmpc_ros.algebra import quat_from_axis_angle, rotate, rotate_inverse
from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.dq_ocp import DqOcp
from dq_nmpc_ros.controllers.ocp import pack_reference
from dq_nmpc_ros.vehicles import VehicleConfig

VEHICLE = VehicleConfig()


def _reference(rotation, velocity_world, rates_body):
    return pack_reference(np.zeros((1, 3)), velocity_world[None], rotation[None],
                          rates_body[None], [VEHICLE.hover_thrust_n], np.zeros((1, 3)))[0]


def test_twist_error_is_zero_for_the_same_motion_at_another_attitude():
    ocp = DqOcp(ControllerConfig(), VEHICLE)
    r_d = quat_from_axis_angle(np.array([0.0, 0.6, 0.8]), 0.7)
    r = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), 1.9)
    v_world = np.array([1.5, -0.4, 0.3])
    w_world = np.array([0.2, 0.5, -1.0])
    ref = _reference(r_d, v_world, rotate_inverse(r_d, w_world))
    state = np.concatenate([np.zeros(3), v_world, r, rotate_inverse(r, w_world)])
    error = np.asarray(ocp.terminal_error(ocp.from_ne_state(state), ref), dtype=float)
    np.testing.assert_allclose(error[6:12], 0.0, atol=1e-12)
    assert np.linalg.norm(error[0:3]) > 0.5  # the attitude error is there
    # The paper's literal ω̂_d - ω̂ (each in its own body frame) would not vanish here.
    literal = np.concatenate([rotate_inverse(r_d, w_world) - rotate_inverse(r, w_world),
                              rotate_inverse(r_d, v_world) - rotate_inverse(r, v_world)])
    assert np.linalg.norm(literal) > 0.5


def test_twist_error_is_the_plain_difference_at_zero_attitude_error():
    ocp = DqOcp(ControllerConfig(), VEHICLE)
    r = quat_from_axis_angle(np.array([0.3, -0.2, 0.93]) / np.linalg.norm([0.3, -0.2, 0.93]), 2.5)
    ref = _reference(r, np.array([0.5, 0.0, -0.2]), np.array([0.1, -0.3, 0.4]))
    state = np.concatenate([np.zeros(3), [1.0, 1.0, 0.0], r, [0.0, 0.2, 0.0]])
    error = np.asarray(ocp.terminal_error(ocp.from_ne_state(state), ref), dtype=float)
    np.testing.assert_allclose(error[6:9], np.array([0.1, -0.3, 0.4]) - [0.0, 0.2, 0.0],
                               atol=1e-12)
    v_b_d = rotate_inverse(r, np.array([0.5, 0.0, -0.2]))
    v_b = rotate_inverse(r, np.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(error[9:12], v_b_d - v_b, atol=1e-12)
    np.testing.assert_allclose(rotate(r, error[9:12]), [-0.5, -1.0, -0.2], atol=1e-12)
