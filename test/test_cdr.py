"""dq_nmpc_ros.ros.cdr: a reference window and odometry read from rclpy's own CDR bytes."""

import math

import numpy as np
import pytest
from geometry_msgs.msg import Transform, Twist
from nav_msgs.msg import Odometry
from hypothesis import given
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros.cdr import CDR_LE_HEADER, odometry_from_cdr, trajectory_arrays_from_cdr
from dq_nmpc_ros.vehicles import VehicleConfig

VEHICLE = VehicleConfig()
_floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


def _message(rows, frame_id='world', joint_names=('base_link',), counts=(1, 1, 1),
             stamp=(1797000000, 123456789)):
    """A window whose point k holds ``rows[k]``: 7 transform, 6 velocity, 6 acceleration, t."""
    msg = MultiDOFJointTrajectory()
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    msg.header.frame_id = frame_id
    msg.joint_names = list(joint_names)
    for k, row in enumerate(rows):
        point = MultiDOFJointTrajectoryPoint()
        transform = Transform()
        t, r = transform.translation, transform.rotation
        t.x, t.y, t.z, r.x, r.y, r.z, r.w = row[:7]
        twists = []
        for values in (row[7:13], row[13:19]):
            twist = Twist()
            (twist.linear.x, twist.linear.y, twist.linear.z, twist.angular.x, twist.angular.y,
             twist.angular.z) = values
            twists.append(twist)
        point.transforms = [transform] * counts[0]
        point.velocities = [twists[0]] * counts[1]
        point.accelerations = [twists[1]] * counts[2]
        point.time_from_start.sec, point.time_from_start.nanosec = divmod(
            int(row[19] * 1e9), 1_000_000_000)
        msg.points.append(point)
    return msg


def _rows(count, seed=0):
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(count, 20))
    rows[:, 3:7] /= np.linalg.norm(rows[:, 3:7], axis=1, keepdims=True)
    rows[:, 19] = 0.06 * np.arange(count)
    return rows


@given(count=st.integers(0, 40), frame_id=st.text(max_size=9),
       joint=st.text(st.characters(codec='utf-8'), max_size=12), data=st.data())
def test_arrays_equal_the_message_rclpy_serialized(count, frame_id, joint, data):
    # Every string length shifts the doubles' alignment; any double (NaN too) comes back.
    rows = _rows(count)
    if count:
        rows[data.draw(st.integers(0, count - 1)), data.draw(st.integers(0, 18))] = \
            data.draw(_floats)
    msg = _message(rows, frame_id.replace('\0', ''), [joint.replace('\0', '')])
    arrays = trajectory_arrays_from_cdr(serialize_message(msg))
    assert arrays is not None
    assert arrays.frame_id == msg.header.frame_id and arrays.joint_names == msg.joint_names
    assert arrays.stamp_s == conv.stamp_to_seconds(msg.header.stamp)
    np.testing.assert_array_equal(arrays.transforms, rows[:, :7].reshape(count, 7))
    np.testing.assert_array_equal(arrays.velocities, rows[:, 7:13].reshape(count, 6))
    np.testing.assert_array_equal(arrays.accelerations, rows[:, 13:19].reshape(count, 6))
    assert arrays.time_from_start_s.tolist() == [conv.stamp_to_seconds(p.time_from_start)
                                                 for p in msg.points]


def test_samples_from_bytes_equal_samples_from_the_message():
    msg = _message(_rows(31, seed=3))
    data = serialize_message(msg)
    from_bytes, note = conv.trajectory_to_samples(trajectory_arrays_from_cdr(data), VEHICLE)
    from_message, _ = conv.trajectory_to_samples(deserialize_message(data,
                                                                     MultiDOFJointTrajectory),
                                                 VEHICLE)
    assert note == ''
    for name in ('time_s', 'position', 'rotation', 'velocity', 'body_rates', 'acceleration',
                 'angular_acceleration', 'thrust_n', 'torque_n_m'):
        np.testing.assert_array_equal(getattr(from_bytes, name), getattr(from_message, name))


@pytest.mark.parametrize('counts', [(0, 1, 1), (2, 1, 1), (1, 0, 1), (1, 1, 2)])
def test_other_layouts_are_left_to_rclpy(counts):
    assert trajectory_arrays_from_cdr(serialize_message(_message(_rows(3),
                                                                 counts=counts))) is None


def test_bad_bytes_return_none_and_never_raise():
    data = serialize_message(_message(_rows(5)))
    for end in range(len(data)):  # every truncation
        assert trajectory_arrays_from_cdr(data[:end]) is None
    assert trajectory_arrays_from_cdr(b'\x00\x00' + data[2:]) is None  # big-endian CDR
    huge = bytearray(data)
    offset = len(CDR_LE_HEADER) + 8  # the frame_id length
    huge[offset:offset + 4] = (2**31).to_bytes(4, 'little')
    assert trajectory_arrays_from_cdr(bytes(huge)) is None


def test_refusals_read_from_bytes_name_the_point():
    rows = _rows(4)
    rows[2, 6] = 1.5  # w: not a unit quaternion
    arrays = trajectory_arrays_from_cdr(serialize_message(_message(rows)))
    samples, reason = conv.trajectory_to_samples(arrays, VEHICLE)
    assert samples is None and 'reference point 2 rotation' in reason and 'norm' in reason
    rows = _rows(4)
    rows[1, 0] = math.nan
    samples, reason = conv.trajectory_to_samples(
        trajectory_arrays_from_cdr(serialize_message(_message(rows))), VEHICLE)
    assert samples is None and 'position is not finite' in reason
    samples, reason = conv.trajectory_to_samples(
        trajectory_arrays_from_cdr(serialize_message(_message(_rows(2), joint_names=['x']))),
        VEHICLE)
    assert samples is None and 'joint_names' in reason


# --- odometry ------------------------------------------------------------------------------
def _odometry(values, frame_id='world', child_frame_id='base_link',
              stamp=(1797000000, 987654321)):
    """An Odometry holding ``values`` (13,): position, orientation (x, y, z, w), twist."""
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    msg.header.frame_id, msg.child_frame_id = frame_id, child_frame_id
    pose, twist = msg.pose.pose, msg.twist.twist
    (pose.position.x, pose.position.y, pose.position.z, pose.orientation.x, pose.orientation.y,
     pose.orientation.z, pose.orientation.w, twist.linear.x, twist.linear.y, twist.linear.z,
     twist.angular.x, twist.angular.y, twist.angular.z) = (float(v) for v in values)
    msg.pose.covariance = np.arange(36.0)  # read past, never returned
    msg.twist.covariance = -np.arange(36.0)
    return msg


@given(frame_id=st.text(max_size=9), child=st.text(st.characters(codec='utf-8'), max_size=12),
       index=st.integers(0, 12), value=_floats)
def test_odometry_equals_the_message_rclpy_serialized(frame_id, child, index, value):
    # Both strings shift the doubles' alignment; any double (NaN too) comes back as it was.
    values = np.random.default_rng(1).normal(size=13)
    values[index] = value
    msg = _odometry(values, frame_id.replace('\0', ''), child.replace('\0', ''))
    odometry = odometry_from_cdr(serialize_message(msg))
    assert odometry is not None
    assert (odometry.frame_id, odometry.child_frame_id) == (msg.header.frame_id,
                                                            msg.child_frame_id)
    assert odometry.stamp_s == conv.stamp_to_seconds(msg.header.stamp)
    np.testing.assert_array_equal(np.concatenate([odometry.pose, odometry.twist]), values)


@pytest.mark.parametrize('case', ['unit', 'not_unit', 'nan_velocity'])
def test_odometry_from_bytes_converts_and_refuses_as_the_message(case):
    values = np.random.default_rng(2).normal(size=13)
    values[3:7] /= np.linalg.norm(values[3:7])
    if case == 'not_unit':
        values[6] += 0.5
    if case == 'nan_velocity':
        values[8] = math.nan
    data = serialize_message(_odometry(values))
    from_bytes = conv.odometry_to_state(odometry_from_cdr(data))
    from_message = conv.odometry_to_state(deserialize_message(data, Odometry))
    assert from_bytes[0] == from_message[0] and from_bytes[2] == from_message[2]
    if case == 'unit':
        assert from_bytes[2] == ''
        np.testing.assert_array_equal(from_bytes[1], from_message[1])
    else:
        assert from_bytes[1] is None and from_message[1] is None and from_bytes[2]


def test_bad_odometry_bytes_return_none_and_never_raise():
    data = serialize_message(_odometry(np.r_[np.zeros(6), 1.0, np.zeros(6)]))
    for end in range(len(data)):  # every truncation, the covariances' included
        assert odometry_from_cdr(data[:end]) is None
    assert odometry_from_cdr(data) is not None
    assert odometry_from_cdr(b'\x00\x00' + data[2:]) is None  # big-endian CDR
