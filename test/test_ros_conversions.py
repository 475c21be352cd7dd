"""dq_nmpc_ros.ros.conversions: ROS messages <-> core arrays (REP 103/105, bad-input policy)."""

import math

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Transform, Twist
from hypothesis import given
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from dq_nmpc_ros.algebra import quat_from_axis_angle, quat_multiply, rotate, yaw_of
from dq_nmpc_ros.controllers.nmpc import ControlCommand
from dq_nmpc_ros.controllers.sqp import SolveStats
from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import diagnostic_messages as diag_msgs
from dq_nmpc_ros.trajectories import ReferenceConfig, make_trajectory, sample_reference
from dq_nmpc_ros.vehicles import VehicleConfig

VEHICLE = VehicleConfig()
YAW_90 = quat_from_axis_angle([0.0, 0.0, 1.0], math.pi / 2)


def _state(position=(1.0, 2.0, 3.0), velocity=(0.5, -0.2, 0.1), rotation=YAW_90,
           rates=(0.1, 0.2, 0.3)):
    return np.concatenate([position, velocity, rotation, rates]).astype(float)


# --- odometry ----------------------------------------------------------------------------------
def test_odometry_round_trip_with_rep105_body_twist():
    x = _state()
    msg = conv.state_to_odometry(12.25, x, 'world', 'base_link')
    assert msg.header.frame_id == 'world' and msg.child_frame_id == 'base_link'
    # ROS order (x, y, z, w) in the message.
    q = msg.pose.pose.orientation
    assert (q.x, q.y, q.z, q.w) == pytest.approx((YAW_90[1], YAW_90[2], YAW_90[3], YAW_90[0]))
    # Yawed +90 deg: world velocity +x is body -y.
    body = conv.vector_from_ros(msg.twist.twist.linear)
    assert body == pytest.approx([-0.2, -0.5, 0.1])
    time_s, back, reason = conv.odometry_to_state(msg)
    assert reason == '' and time_s == pytest.approx(12.25)
    assert back == pytest.approx(x)
    # Four distinct components (YAW_90 has x = y = 0, so it cannot tell x from y).
    r = quat_from_axis_angle(np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0), 0.7)
    msg = conv.state_to_odometry(0.0, _state(rotation=r))
    q = msg.pose.pose.orientation
    assert (q.x, q.y, q.z, q.w) == pytest.approx((r[1], r[2], r[3], r[0]))
    assert conv.odometry_to_state(msg)[1][6:10] == pytest.approx(r)


def test_odometry_twist_is_rotated_to_world():
    msg = Odometry()
    msg.pose.pose.orientation.w = YAW_90[0]
    msg.pose.pose.orientation.z = YAW_90[3]
    msg.twist.twist.linear.x = 1.0  # forward, in the body frame
    _, x, _ = conv.odometry_to_state(msg)
    assert x[3:6] == pytest.approx([0.0, 1.0, 0.0])  # facing +y in the world


@pytest.mark.parametrize('field', ['position', 'orientation', 'linear', 'angular'])
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_odometry_with_non_finite_values_is_refused(field, bad):
    msg = conv.state_to_odometry(1.0, _state())
    target = {'position': msg.pose.pose.position, 'orientation': msg.pose.pose.orientation,
              'linear': msg.twist.twist.linear, 'angular': msg.twist.twist.angular}[field]
    target.x = bad
    _, x, reason = conv.odometry_to_state(msg)
    assert x is None and 'not finite' in reason


def test_quaternion_norm_policy():
    msg = conv.state_to_odometry(1.0, _state(rotation=[1.0, 0.0, 0.0, 0.0]))
    msg.pose.pose.orientation.w = 1.04  # within 0.05: normalized
    _, x, reason = conv.odometry_to_state(msg, quaternion_tolerance=0.05)
    assert reason == '' and np.linalg.norm(x[6:10]) == pytest.approx(1.0)
    msg.pose.pose.orientation.w = 1.2  # beyond: refused
    _, x, reason = conv.odometry_to_state(msg, quaternion_tolerance=0.05)
    assert x is None and 'norm 1.2' in reason and 'tolerance 0.05' in reason
    msg.pose.pose.orientation.w = 0.0  # zero quaternion
    _, x, reason = conv.odometry_to_state(msg)
    assert x is None and 'norm 0' in reason


def test_sign_flipped_quaternion_is_the_same_state():
    x = _state()
    msg = conv.state_to_odometry(1.0, x)
    flipped = conv.state_to_odometry(1.0, np.concatenate([x[0:6], -x[6:10], x[10:13]]))
    _, a, _ = conv.odometry_to_state(msg)
    _, b, _ = conv.odometry_to_state(flipped)
    assert a[6:10] == pytest.approx(-b[6:10])
    assert np.concatenate([a[0:6], a[10:]]) == pytest.approx(np.concatenate([b[0:6], b[10:]]))
    assert rotate(a[6:10], [1.0, 2.0, 3.0]) == pytest.approx(rotate(b[6:10], [1.0, 2.0, 3.0]))


def test_stamp_conversions():
    stamp = conv.seconds_to_stamp(3.000000001)
    assert (stamp.sec, stamp.nanosec) == (3, 1)
    assert conv.stamp_to_seconds(stamp) == pytest.approx(3.000000001)
    duration = conv.seconds_to_duration(-0.25)
    assert conv.stamp_to_seconds(duration) == pytest.approx(-0.25)
    with pytest.raises(ValueError, match='nan'):
        conv.seconds_to_stamp(math.nan)
    with pytest.raises(ValueError, match='-1'):
        conv.seconds_to_stamp(-1.0)


def test_pose_stamped():
    msg = conv.pose_to_pose_stamped(2.5, [1.0, 2.0, 3.0], YAW_90, 'map')
    t, p, r, reason = conv.pose_stamped_to_pose(msg)
    assert reason == '' and t == 2.5 and p == pytest.approx([1, 2, 3]) and r == pytest.approx(
        YAW_90)
    assert yaw_of(r) == pytest.approx(math.pi / 2)
    msg.pose.position.y = math.nan
    assert conv.pose_stamped_to_pose(msg)[1] is None


# --- reference trajectories --------------------------------------------------------------------
def _circle_samples(stamp_s=100.0, points=31):
    config = ReferenceConfig(trajectory='circle', v_max_m_s=2.0, ramp_s=0.0,
                             circle={'radius_m': 1.0, 'yaw_mode': 'tangent'})
    source = make_trajectory(config)
    times = 0.7 + 0.06 * np.arange(points)
    samples = sample_reference(source, times, VEHICLE)
    return samples, stamp_s - 0.7


def test_trajectory_round_trip_recomputes_thrust_and_torque():
    samples, offset = _circle_samples()
    msg = conv.samples_to_trajectory(samples, 0.7, 'world', 'base_link')
    msg.header.stamp = conv.seconds_to_stamp(0.7 + offset)
    assert msg.joint_names == ['base_link'] and len(msg.points) == 31
    assert conv.stamp_to_seconds(msg.points[1].time_from_start) == pytest.approx(0.06)
    back, note = conv.trajectory_to_samples(msg, VEHICLE)
    assert note == ''
    assert back.time_s == pytest.approx(samples.time_s + offset)
    for name in ('position', 'velocity', 'acceleration', 'rotation', 'body_rates',
                 'angular_acceleration'):
        assert getattr(back, name) == pytest.approx(getattr(samples, name), abs=1e-9), name
    # Not in the message: recomputed from the accelerations with the vehicle.
    assert back.thrust_n == pytest.approx(samples.thrust_n, rel=1e-9)
    assert back.torque_n_m == pytest.approx(samples.torque_n_m, abs=1e-9)
    # With the receiving vehicle's own mass and g (f = m |a + g e_z|), not the sender's.
    other = VEHICLE.replace(mass_kg=1.3, gravity_m_s2=9.80665)
    thrust = conv.trajectory_to_samples(msg, other)[0].thrust_n
    assert thrust == pytest.approx(1.3 * np.linalg.norm(
        samples.acceleration + [0.0, 0.0, 9.80665], axis=1), rel=1e-9)


def _point(t, position=(0.0, 0.0, 1.0), rotation=(1.0, 0.0, 0.0, 0.0), velocities=1,
           accelerations=1):
    point = MultiDOFJointTrajectoryPoint()
    transform = Transform()
    conv.vector_to_ros(position, transform.translation)
    conv.quaternion_to_ros(rotation, transform.rotation)
    point.transforms = [transform]
    point.velocities = [Twist() for _ in range(velocities)]
    point.accelerations = [Twist() for _ in range(accelerations)]
    point.time_from_start = conv.seconds_to_duration(t)
    return point


def _trajectory(points, joint_names=('base_link',)):
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = conv.seconds_to_stamp(10.0)
    msg.joint_names = list(joint_names)
    msg.points = points
    return msg


def test_single_point_reference_is_held():
    samples, note = conv.trajectory_to_samples(_trajectory([_point(0.0)]), VEHICLE)
    assert note == '' and len(samples) == 1
    held = samples.interpolate([9.0, 10.0, 50.0])
    assert held.position == pytest.approx(np.tile([0.0, 0.0, 1.0], (3, 1)))
    assert held.thrust_n == pytest.approx(VEHICLE.hover_thrust_n)


def test_missing_velocities_and_accelerations_are_filled_with_zeros():
    msg = _trajectory([_point(0.0, velocities=0), _point(0.1, accelerations=0)])
    samples, note = conv.trajectory_to_samples(msg, VEHICLE)
    assert samples is not None
    assert 'missing velocities filled with zeros' in note
    assert 'missing accelerations filled with zeros' in note
    assert samples.velocity == pytest.approx(np.zeros((2, 3)))
    assert samples.thrust_n == pytest.approx([VEHICLE.hover_thrust_n] * 2)


@pytest.mark.parametrize('case, match', [
    ('empty', 'no points'),
    ('wrong_joint', 'joint_names'),
    ('two_joints', 'joint_names'),
    ('unordered', 'strictly increasing'),
    ('duplicate_time', 'strictly increasing'),
    ('no_transform', 'transforms'),
    ('two_velocities', 'velocities'),
    ('nan_position', 'not finite'),
    ('inf_acceleration', 'not finite'),
    ('non_unit', 'norm'),
    ('nan_quaternion', 'not finite'),
])
def test_bad_references_are_refused_with_a_reason(case, match):
    points = [_point(0.0), _point(0.1), _point(0.2)]
    names = ['base_link']
    if case == 'empty':
        points = []
    elif case == 'wrong_joint':
        names = ['body']
    elif case == 'two_joints':
        names = ['base_link', 'base_link']
    elif case == 'unordered':
        points[1].time_from_start = Duration(sec=0, nanosec=300_000_000)
    elif case == 'duplicate_time':
        points[2].time_from_start = points[1].time_from_start
    elif case == 'no_transform':
        points[1].transforms = []
    elif case == 'two_velocities':
        points[1].velocities = [Twist(), Twist()]
    elif case == 'nan_position':
        points[2].transforms[0].translation.x = math.nan
    elif case == 'inf_acceleration':
        points[0].accelerations[0].angular.y = math.inf
    elif case == 'non_unit':
        points[1].transforms[0].rotation.w = 1.5
    elif case == 'nan_quaternion':
        points[1].transforms[0].rotation.z = math.nan
    samples, reason = conv.trajectory_to_samples(_trajectory(points, names), VEHICLE)
    assert samples is None
    assert match in reason


def test_reference_sign_flips_between_points_are_made_continuous():
    q = quat_from_axis_angle([0.0, 0.0, 1.0], 0.3)
    msg = _trajectory([_point(0.0, rotation=q), _point(0.1, rotation=-q)])
    samples, _ = conv.trajectory_to_samples(msg, VEHICLE)
    assert samples.rotation[0] == pytest.approx(samples.rotation[1])


# --- commands, paths, diagnostics ---------------------------------------------------------
def _command():
    return ControlCommand(status='ok', thrust_n=12.0, torque_n_m=np.array([0.01, -0.02, 0.03]),
                          body_rates_rad_s=np.array([0.1, -0.2, 0.3]),
                          collective_acceleration_m_s2=12.0, safe=False, stats=SolveStats(),
                          predicted_states=np.tile(_state(), (4, 1)))


def test_command_messages():
    twist = conv.command_to_twist(_command(), 5.5, 'base_link')
    assert twist.header.frame_id == 'base_link'
    assert conv.vector_from_ros(twist.twist.angular) == pytest.approx([0.1, -0.2, 0.3])
    assert (twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z) == (0, 0, 12.0)
    rates, thrust, reason = conv.twist_to_rates_thrust(twist, mass_kg=0.5)
    assert reason == '' and thrust == pytest.approx(6.0) and rates == pytest.approx(
        [0.1, -0.2, 0.3])
    wrench = conv.command_to_wrench(_command(), 5.5)
    assert wrench.wrench.force.z == 12.0 and wrench.wrench.force.x == 0.0
    thrust, torque, reason = conv.wrench_to_thrust_torque(wrench)
    assert thrust == 12.0 and torque == pytest.approx([0.01, -0.02, 0.03])
    twist.twist.angular.y = math.nan
    assert conv.twist_to_rates_thrust(twist, 1.0)[0] is None
    wrench.wrench.force.z = math.inf
    assert conv.wrench_to_thrust_torque(wrench)[0] is None


def test_predicted_path_and_diagnostics():
    path = conv.predicted_path(_command().predicted_states, 2.0, 0.075, 'world')
    assert len(path.poses) == 4 and path.header.frame_id == 'world'
    assert conv.stamp_to_seconds(path.poses[3].header.stamp) == pytest.approx(2.225)
    assert conv.vector_from_ros(path.poses[0].pose.position) == pytest.approx([1, 2, 3])
    msg = diag_msgs.diagnostic_array(1.0, 'controller', 'quad', 'warn', 'odometry timeout',
                                {'rate_hz': 199.51234567, 'count': 3, 'ok': True})
    assert msg.status[0].level == diag_msgs.LEVELS['warn']
    assert diag_msgs.diagnostic_values(msg) == {'rate_hz': '199.512', 'count': '3', 'ok': 'True'}
    with pytest.raises(ValueError, match='bogus'):
        diag_msgs.diagnostic_array(1.0, 'c', 'q', 'bogus', '', {})
    both = diag_msgs.diagnostic_statuses(2.0, [
        diag_msgs.diagnostic_status('/uav1/controller: solver', '/uav1', 'ok', 'fine', {'a': 1}),
        diag_msgs.diagnostic_status('/uav1/controller: odometry', '/uav1', 'error', 'lost',
                                    {'b': 2})])
    assert [s.hardware_id for s in both.status] == ['/uav1', '/uav1']
    assert diag_msgs.diagnostic_values(both) == {'a': '1', 'b': '2'}
    assert diag_msgs.diagnostic_values(both, ': odometry') == {'b': '2'}
    assert diag_msgs.find_status(both, ': odometry').level == diag_msgs.LEVELS['error']
    assert diag_msgs.find_status(both, ': reference') is None


# --- fuzz: never raise, refuse with a reason ----------------------------------------------
_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                    st.sampled_from([0.0, -0.0, 1.0, -1.0, 1e308, -1e308, 5e-324]))


@given(values=st.lists(_floats, min_size=13, max_size=13),
       sec=st.integers(-2**31, 2**31 - 1), nanosec=st.integers(0, 2**32 - 1))
def test_fuzz_odometry_never_raises(values, sec, nanosec):
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    (p.x, p.y, p.z, o.x, o.y, o.z, o.w, lin.x, lin.y, lin.z, ang.x, ang.y, ang.z) = values
    _, x, reason = conv.odometry_to_state(msg)
    if x is None:
        assert reason
    else:
        assert reason == '' and np.all(np.isfinite(x))
        assert np.linalg.norm(x[6:10]) == pytest.approx(1.0)


@given(data=st.data())
def test_fuzz_reference_never_raises(data):
    count = data.draw(st.integers(0, 4))
    points = []
    for _ in range(count):
        values = data.draw(st.lists(_floats, min_size=7, max_size=7))
        rotation = values[3:7]
        point = _point(data.draw(st.floats(-1e9, 1e9)), position=values[0:3],
                       rotation=rotation, velocities=data.draw(st.integers(0, 2)),
                       accelerations=data.draw(st.integers(0, 2)))
        for twist in point.velocities + point.accelerations:
            twist.linear.x = data.draw(_floats)
            twist.angular.z = data.draw(_floats)
        points.append(point)
    names = data.draw(st.sampled_from([['base_link'], [], ['a'], ['base_link', 'x']]))
    samples, reason = conv.trajectory_to_samples(_trajectory(points, names), VEHICLE)
    if samples is None:
        assert reason
    else:
        assert np.all(np.isfinite(samples.position)) and np.all(np.isfinite(samples.thrust_n))
        assert np.allclose(np.linalg.norm(samples.rotation, axis=1), 1.0)


def test_odometry_conversion_matches_core_rotation_convention():
    # Yaw +90 deg, then roll +90 deg about the body x: body z ends up along world +x.
    r = quat_multiply(YAW_90, quat_from_axis_angle([1.0, 0.0, 0.0], math.pi / 2))
    msg = conv.state_to_odometry(0.0, _state(rotation=r))
    _, x, _ = conv.odometry_to_state(msg)
    assert rotate(x[6:10], [0.0, 0.0, 1.0]) == pytest.approx([1.0, 0.0, 0.0], abs=1e-12)
