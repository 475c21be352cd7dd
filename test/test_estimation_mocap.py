"""MocapStateEstimator (no ROS): velocity and body rates of a pose stream, low-pass filtered."""

import math

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_exp, quat_from_axis_angle, quat_multiply, rotate
from dq_nmpc_ros.estimation.mocap import MocapStateEstimator

RATE_HZ = 200.0
DT = 1.0 / RATE_HZ


def _pose(t, v_world, w_body, r0):
    """Constant world velocity and constant body rates from p = 0, r = r0 at t = 0."""
    return np.asarray(v_world) * t, quat_multiply(r0, quat_exp(np.asarray(w_body) * t))


def test_first_pose_has_zero_velocity_and_rates():
    r = quat_from_axis_angle([0.0, 0.0, 1.0], 0.7)
    state = MocapStateEstimator(20.0).update(1.0, [1.0, 2.0, 3.0], r)
    assert state.shape == (13,)
    np.testing.assert_array_equal(state[0:3], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(state[6:10], r, atol=1e-15)
    np.testing.assert_array_equal(state[3:6], 0.0)
    np.testing.assert_array_equal(state[10:13], 0.0)


def test_constant_motion_converges_to_the_true_velocity_and_body_rates():
    v_world, w_body = np.array([0.5, -0.3, 0.2]), np.array([0.4, -0.2, 1.1])
    r0 = quat_from_axis_angle([1.0, 0.0, 0.0], 0.3)
    estimator = MocapStateEstimator(20.0)
    for k in range(200):  # 1 s: 20 time constants of the 20 Hz low-pass
        state = estimator.update(k * DT, *_pose(k * DT, v_world, w_body, r0))
    # Finite differences of exact poses: the velocity is exact, the rates too (constant body
    # rates make r_{k-1}* r_k = exp(ω dt)); what is left is the filter's e^-125 and rounding.
    np.testing.assert_allclose(state[3:6], v_world, atol=1e-9)
    np.testing.assert_allclose(state[10:13], w_body, atol=1e-9)


def test_low_pass_first_step_is_alpha_times_the_raw_difference():
    cutoff = 5.0
    estimator = MocapStateEstimator(cutoff)
    estimator.update(0.0, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    state = estimator.update(DT, [0.01, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * DT)
    assert state[3] == pytest.approx(alpha * 0.01 / DT, rel=1e-12)


def test_sign_flipped_quaternion_is_the_same_attitude():
    w_body = np.array([0.0, 0.0, 0.5])
    r0 = np.array([1.0, 0.0, 0.0, 0.0])
    plain, flipped = MocapStateEstimator(20.0), MocapStateEstimator(20.0)
    for k in range(50):
        p, r = _pose(k * DT, [0.0, 0.0, 0.0], w_body, r0)
        a = plain.update(k * DT, p, r)
        b = flipped.update(k * DT, p, -r if k % 2 else r)
    np.testing.assert_allclose(b[10:13], a[10:13], atol=1e-12)
    assert np.dot(a[6:10], b[6:10]) == pytest.approx(1.0, abs=1e-12)


def test_live_cutoff_change_takes_effect_at_the_next_pose():
    estimator = MocapStateEstimator(1.0)
    estimator.update(0.0, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    estimator.cutoff_hz = 100.0
    state = estimator.update(DT, [0.01, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    alpha = 1.0 - math.exp(-2.0 * math.pi * 100.0 * DT)
    assert state[3] == pytest.approx(alpha * 0.01 / DT, rel=1e-12)


@pytest.mark.parametrize('stamp', [1.0, 0.5])
def test_repeated_or_older_stamp_is_refused_and_changes_nothing(stamp):
    estimator = MocapStateEstimator(20.0)
    estimator.update(1.0, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match='stamp_s must increase'):
        estimator.update(stamp, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    state = estimator.update(1.0 + DT, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(state[3:6], 0.0)


@pytest.mark.parametrize('position, rotation, match', [
    ([math.nan, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], 'position'),
    ([0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], 'rotation'),
    ([0.0, 0.0], [1.0, 0.0, 0.0, 0.0], 'position'),
])
def test_bad_pose_raises_value_error_naming_it(position, rotation, match):
    with pytest.raises(ValueError, match=match):
        MocapStateEstimator(20.0).update(0.0, position, rotation)


def test_reset_restarts_from_zero_velocity():
    estimator = MocapStateEstimator(20.0)
    estimator.update(0.0, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    estimator.update(DT, [0.01, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    estimator.reset()
    state = estimator.update(2 * DT, [5.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(state[3:6], 0.0)
    assert rotate(state[6:10], [1.0, 0.0, 0.0]).tolist() == [1.0, 0.0, 0.0]
