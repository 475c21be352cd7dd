"""Differential flatness: consistency with the flat outputs, finite differences, dynamics."""

import math

import numpy as np
import pytest

from dq_nmpc_ros.algebra import (
    quat_conjugate, quat_from_axis_angle, quat_multiply, quat_slerp, quat_to_matrix, vector_part,
)
from dq_nmpc_ros.trajectories import (
    Circle, FlatOutput, Hover, Lissajous, ReferenceSamples, Setpoint, TrajectorySource,
    continuous_quaternions, flat_to_reference, paper_trajectory, reference_at, sample_reference,
)
from dq_nmpc_ros.trajectories.flatness import HEADING_EPS
from dq_nmpc_ros.vehicles import VehicleConfig, newton_euler_dynamics, rk4_step
from dq_nmpc_ros.vehicles.dynamics import angular_acceleration

VEHICLE = VehicleConfig()
HEAVY = VehicleConfig.from_dict(dict(
    name='full_inertia', mass_kg=1.5, thrust_max_n=60.0,
    inertia_kg_m2=[0.03, 0.001, 0.0, 0.001, 0.03, 0.002, 0.0, 0.002, 0.05]))
E_Z = np.array([0.0, 0.0, 1.0])
H = 1e-5


class SidewaysSpin(TrajectorySource):
    """Thrust horizontal along the heading (pitch 90°) while yawing: the x_c fallback.

    p = -(g/w²)(cos wt, sin wt, 0) - (g t²/2) e_z + c t⁴ e_z, yaw = w t: the
    thrust a + g e_z = g x_c + 12 c t² e_z stays within HEADING_EPS of x_c.
    """

    def __init__(self, w=0.8, c=2e-4, g=9.81):
        self.w, self.c, self.g = w, c, g

    @property
    def duration_s(self):
        return math.inf

    def flat_output(self, t):
        w, c, g = self.w, self.c, self.g
        cs, sn = math.cos(w * t), math.sin(w * t)
        return FlatOutput(
            (-g / w ** 2 * cs, -g / w ** 2 * sn, -0.5 * g * t * t + c * t ** 4),
            (g / w * sn, -g / w * cs, -g * t + 4 * c * t ** 3),
            (g * cs, g * sn, -g + 12 * c * t * t),
            (-g * w * sn, g * w * cs, 24 * c * t),
            (-g * w * w * cs, -g * w * w * sn, 24 * c),
            w * t, w, 0.0)


CASES = {
    'circle': (Circle(1.5, 3.0, ramp_s=1.0, yaw=0.3), [0.3, 0.8, 2.0], VEHICLE),
    'circle_tangent': (Circle(2.0, 4.0, clockwise=True, yaw_mode='tangent', ramp_s=1.0),
                       [0.4, 2.5], VEHICLE),
    'lissajous': (Lissajous((3.0, 1.5, 0.5), (1, 2, 1), (0.2, 0.0, 0.4), yaw=1.0, ramp_s=2.0),
                  [0.5, 1.5, 4.0, 6.0], HEAVY),
    'aggressive': (paper_trajectory('aggressive'), [1.0, 3.0, 4.4, 5.9, 6.6], VEHICLE),
    'setpoint': (Setpoint((0, 0, 1), -2.0, (3, 1, 2), 2.5, 2.0), [0.2, 1.0, 1.7], HEAVY),
    'sideways_fallback': (SidewaysSpin(), [0.1, 0.5, 1.0], VEHICLE),
}


def _body_rates_from_attitude(source, t, vehicle):
    """ω = 2 vec(r* ṙ), with ṙ by central differences of the attitude."""
    before = reference_at(source, t - H, vehicle).rotation
    after = reference_at(source, t + H, vehicle).rotation
    if np.dot(before, after) < 0.0:
        after = -after
    here = reference_at(source, t, vehicle).rotation
    if np.dot(here, after) < 0.0:
        here = -here
    return 2.0 * vector_part(quat_multiply(quat_conjugate(here), (after - before) / (2 * H)))


@pytest.mark.parametrize('name', sorted(CASES))
def test_flatness_consistency(name):
    source, times, vehicle = CASES[name]
    for t in times:
        flat = source.flat_output(t)
        ref = flat_to_reference(flat, vehicle, time_s=t)
        thrust_vec = flat.acceleration + vehicle.gravity_m_s2 * E_Z
        rot = quat_to_matrix(ref.rotation)
        assert np.linalg.norm(ref.rotation) == pytest.approx(1.0)
        np.testing.assert_allclose(rot[:, 2], thrust_vec / np.linalg.norm(thrust_vec),
                                   atol=1e-12)
        assert ref.thrust_n == pytest.approx(vehicle.mass_kg * np.linalg.norm(thrust_vec))
        heading = np.array([math.cos(flat.yaw), math.sin(flat.yaw), 0.0])
        if np.linalg.norm(np.cross(rot[:, 2], heading)) >= HEADING_EPS:
            # x_b is the heading projected on the plane normal to z_b.
            assert np.dot(rot[:, 1], heading) == pytest.approx(0.0, abs=1e-12)
            assert np.dot(rot[:, 0], heading) > 0.0
        else:
            side = np.array([-math.sin(flat.yaw), math.cos(flat.yaw), 0.0])
            assert np.dot(rot[:, 0], side) == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(_body_rates_from_attitude(source, t, vehicle),
                                   ref.body_rates, rtol=0,
                                   atol=1e-6 * (1 + np.abs(ref.body_rates).max()))
        numeric_acc = (reference_at(source, t + H, vehicle).body_rates
                       - reference_at(source, t - H, vehicle).body_rates) / (2 * H)
        np.testing.assert_allclose(numeric_acc, ref.angular_acceleration, rtol=0,
                                   atol=1e-5 * (1 + np.abs(ref.angular_acceleration).max()))
        # τ is consistent with Euler's equation of the dynamics module.
        np.testing.assert_allclose(
            angular_acceleration(ref.body_rates, ref.torque_n_m, vehicle.inertia_matrix),
            ref.angular_acceleration, atol=1e-9 * (1 + np.abs(ref.angular_acceleration).max()))
        np.testing.assert_array_equal(ref.position, flat.position)
        np.testing.assert_array_equal(ref.velocity, flat.velocity)
        assert ref.time_s == t


def test_fallback_case_has_the_analytic_attitude():
    source = SidewaysSpin(c=0.0)
    ref = reference_at(source, 0.0, VEHICLE)
    # z_b = x_c = e_x, x_b = y_c × z_b = -e_z, y_b = e_y; spinning about world z at w.
    np.testing.assert_allclose(quat_to_matrix(ref.rotation),
                               [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(ref.body_rates, (-0.8, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(ref.angular_acceleration, 0.0, atol=1e-12)


@pytest.mark.parametrize('yaw', [0.0, 0.7, -2.5])
def test_hover_gives_yaw_rotation_and_weight_thrust(yaw):
    vehicle = HEAVY.replace(gravity_m_s2=9.80665)  # the vehicle's own g, not a constant
    ref = reference_at(Hover((1.0, 2.0, 3.0), yaw), 5.0, vehicle)
    expected = quat_from_axis_angle(E_Z, yaw)
    assert abs(np.dot(ref.rotation, expected)) == pytest.approx(1.0)
    assert ref.thrust_n == pytest.approx(1.5 * 9.80665, rel=1e-12)
    assert not np.any(ref.body_rates) and not np.any(ref.angular_acceleration)
    assert not np.any(ref.torque_n_m)
    if yaw == 0.0:
        np.testing.assert_array_equal(ref.rotation, (1.0, 0.0, 0.0, 0.0))


def test_free_fall_keeps_level_attitude_and_zero_rates():
    flat = FlatOutput((0, 0, 5), (1, 0, -2), (0.0, 0.0, -VEHICLE.gravity_m_s2), (1.0, 2.0, 0.0),
                      (3.0, 0.0, 1.0), 0.4, 0.5, 0.1)
    ref = flat_to_reference(flat, VEHICLE)
    np.testing.assert_allclose(quat_to_matrix(ref.rotation)[:, 2], E_Z, atol=1e-12)
    assert abs(np.dot(ref.rotation, quat_from_axis_angle(E_Z, 0.4))) == pytest.approx(1.0)
    assert ref.thrust_n == pytest.approx(0.0, abs=1e-12)
    assert not np.any(ref.body_rates) and not np.any(ref.angular_acceleration)
    assert not np.any(ref.torque_n_m)


def test_samples_have_continuous_quaternion_signs():
    # Tangent yaw turns through several full turns: quat_from_matrix alone (w >= 0)
    # flips the sign every turn.
    source = Circle(1.0, 3.0, yaw_mode='tangent')
    samples = sample_reference(source, np.linspace(0.0, 3 * source.period_s, 200), VEHICLE)
    dots = np.einsum('ki,ki->k', samples.rotation[:-1], samples.rotation[1:])
    assert np.all(dots > 0.0)
    assert np.min(samples.rotation[:, 0]) < -0.9  # it did pass the sign flip
    flipped = samples.rotation.copy()
    flipped[1::2] *= -1.0
    np.testing.assert_array_equal(continuous_quaternions(flipped), samples.rotation)


def test_sample_reference_matches_single_references():
    source, _, vehicle = CASES['lissajous']
    times = np.linspace(0.0, 3.0, 31)
    samples = sample_reference(source, times, vehicle)
    assert len(samples) == 31
    for name, shape in (('time_s', (31,)), ('position', (31, 3)), ('rotation', (31, 4)),
                        ('thrust_n', (31,)), ('torque_n_m', (31, 3))):
        assert getattr(samples, name).shape == shape
    for index in (0, 13, 30):
        single = reference_at(source, times[index], vehicle)
        row = samples.at(index)
        for name in ('position', 'velocity', 'acceleration', 'body_rates',
                     'angular_acceleration', 'torque_n_m'):
            np.testing.assert_allclose(getattr(row, name), getattr(single, name), atol=1e-12)
        assert abs(np.dot(row.rotation, single.rotation)) == pytest.approx(1.0)
        assert row.thrust_n == pytest.approx(single.thrust_n)
        assert row.time_s == times[index]


def test_interpolation_is_exact_at_samples_and_holds_the_ends():
    source = paper_trajectory('lissajous')
    times = np.linspace(1.0, 4.0, 31)
    samples = sample_reference(source, times, VEHICLE)
    again = samples.interpolate(times)  # bit for bit: same process, at the sample times
    for name in ('time_s', 'position', 'velocity', 'acceleration', 'rotation', 'body_rates',
                 'angular_acceleration', 'thrust_n', 'torque_n_m'):
        np.testing.assert_array_equal(getattr(again, name), getattr(samples, name))
    ends = samples.interpolate([0.0, 0.5, 10.0, 20.0])
    for row, index in ((0, 0), (1, 0), (2, -1), (3, -1)):
        np.testing.assert_array_equal(ends.position[row], samples.position[index])
        np.testing.assert_array_equal(ends.rotation[row], samples.rotation[index])
        assert ends.thrust_n[row] == samples.thrust_n[index]
    np.testing.assert_array_equal(ends.time_s, [0.0, 0.5, 10.0, 20.0])


def test_interpolation_between_samples():
    source = paper_trajectory('circle')
    times = np.linspace(2.0, 3.5, 16)
    samples = sample_reference(source, times, VEHICLE)
    mids = 0.5 * (times[:-1] + times[1:])
    inter = samples.interpolate(mids)
    np.testing.assert_allclose(inter.position,
                               0.5 * (samples.position[:-1] + samples.position[1:]))
    np.testing.assert_allclose(inter.thrust_n,
                               0.5 * (samples.thrust_n[:-1] + samples.thrust_n[1:]))
    for i in range(mids.size):
        slerped = quat_slerp(samples.rotation[i], samples.rotation[i + 1], 0.5)
        assert abs(np.dot(inter.rotation[i], slerped)) == pytest.approx(1.0)
    # Dense enough samples interpolate the true reference closely.
    truth = sample_reference(source, mids, VEHICLE)
    np.testing.assert_allclose(inter.position, truth.position, atol=0.02)
    assert np.all(np.abs(np.einsum('ki,ki->k', inter.rotation, truth.rotation)) > 0.9999)
    dots = np.einsum('ki,ki->k', inter.rotation[:-1], inter.rotation[1:])
    assert np.all(dots > 0.0)


def test_single_sample_interpolates_to_itself():
    samples = sample_reference(Hover((0, 0, 1)), [2.0], VEHICLE)
    held = samples.interpolate([0.0, 2.0, 5.0])
    np.testing.assert_array_equal(held.position, np.tile(samples.position, (3, 1)))


def test_reference_samples_validation():
    samples = sample_reference(Hover((0, 0, 1)), [0.0, 1.0], VEHICLE)
    fields = {name: getattr(samples, name) for name in (
        'time_s', 'position', 'velocity', 'acceleration', 'rotation', 'body_rates',
        'angular_acceleration', 'thrust_n', 'torque_n_m')}
    with pytest.raises(ValueError, match='time_s must be strictly increasing'):
        ReferenceSamples(**{**fields, 'time_s': [1.0, 0.0]})
    with pytest.raises(ValueError, match='body_rates'):
        ReferenceSamples(**{**fields, 'body_rates': np.zeros((2, 2))})
    with pytest.raises(ValueError, match='rotation'):
        ReferenceSamples(**{**fields, 'rotation': np.zeros((2, 4))})
    with pytest.raises(ValueError, match='strictly increasing'):
        samples.interpolate([1.0, 0.5])
    with pytest.raises(ValueError, match='nan'):
        samples.interpolate([math.nan])


@pytest.mark.parametrize('source', [Circle(1.5, 2.0), Circle(1.5, 2.0, ramp_s=0.6, yaw=0.5)])
def test_open_loop_round_trip_through_newton_euler_dynamics(source):
    """Feeding the flatness inputs to the plant for 1 s reproduces the trajectory."""
    mass, inertia, gravity = VEHICLE.mass_kg, VEHICLE.inertia_matrix, VEHICLE.gravity_m_s2

    def dynamics(x, u):
        return newton_euler_dynamics(x, u, mass, inertia, gravity)

    dt = 1e-3
    x = reference_at(source, 0.0, VEHICLE).ne_state()
    for k in range(1000):
        # Input held over the step at its mid-point value.
        u = reference_at(source, (k + 0.5) * dt, VEHICLE).input()
        x = rk4_step(dynamics, x, u, dt)
    end = reference_at(source, 1.0, VEHICLE)
    assert np.linalg.norm(end.velocity) > 0.5  # it really moved
    assert np.linalg.norm(x[0:3] - end.position) < 1e-3
    assert np.linalg.norm(x[3:6] - end.velocity) < 1e-3
    assert abs(np.dot(x[6:10], end.rotation)) > 1.0 - 1e-9
